//! Logs left by `kill -9` at random moments and by a full disk (a tiny
//! tmpfs; root only, skipped with a reason otherwise): read up to their last
//! whole chunk (every sample from tick 0 on, none missing, none twice),
//! recovered by `maglevd log recover` into finalized copies (summary,
//! chunk indexes, statistics) holding the same messages, and read by the
//! official Python reader (`mcap`, `mcap-ros2-support`; skipped with a
//! reason where it is not installed, required where
//! `MAGLEV_REQUIRE_PYTHON_MCAP` is set, as in CI).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use maglevd::logger::SAMPLE_TOPIC;
use maglevd::logread::Log;

/// The shipped config with absolute paths and small, frequent chunks (a
/// lockstep run lasts a second: many chunks to cut between).
fn config(dir: &Path, extra: &str) -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(manifest.join("maglevd.toml"))
        .unwrap()
        .replace(
            "\"../calibration",
            &format!("\"{}", manifest.join("../calibration").display()),
        )
        .replace("flush_interval_s = 1.0", "flush_interval_s = 0.05")
        .replace("chunk_size_bytes = 4194304", "chunk_size_bytes = 262144")
        + extra;
    let p = dir.join("maglevd.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// The sample ticks of a log, in file order, and the messages per topic.
fn read(path: &Path) -> (Vec<u64>, BTreeMap<String, u64>, Log<'static>) {
    let bytes: &'static [u8] = Box::leak(std::fs::read(path).unwrap().into_boxed_slice());
    let log = Log::new(bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut ticks = Vec::new();
    let mut topics = BTreeMap::new();
    let end = log.for_each_message(|m| {
        *topics.entry(m.topic.to_string()).or_insert(0u64) += 1;
        if m.topic == SAMPLE_TOPIC {
            ticks.push(maglevd::sample::decode_cdr(m.data).expect("a sample").tick);
        }
    });
    assert!(
        end.stopped.is_none(),
        "{}: {:?}",
        path.display(),
        end.stopped
    );
    (ticks, topics, log)
}

fn recover(file: &Path, out: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(["log", "recover"])
        .arg(file)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{o:?}");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// What the official Python reader finds in `file`: messages per topic
/// (`make_reader`) and how many of the first thousand samples it decodes
/// with the right tick (`mcap_ros2`), or why it cannot be asked.
fn python_reads(file: &Path) -> Result<(BTreeMap<String, u64>, u64), String> {
    let python = std::env::var("MAGLEV_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
topics, decoded = {}, 0
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        topics[channel.topic] = topics.get(channel.topic, 0) + 1
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    # The first thousand samples decoded through the ros2msg schema (all of
    # them would take the reader most of a minute).
    for k, (schema, channel, message, msg) in enumerate(r.iter_decoded_messages(topics=["/maglevd/sample"])):
        if k == 1000:
            break
        decoded += int(msg.tick == k)
print(json.dumps({"topics": topics, "decoded": decoded}))
"#;
    let probe = Command::new(&python)
        .args(["-c", "import mcap, mcap_ros2"])
        .stderr(Stdio::null())
        .status();
    if !probe.is_ok_and(|s| s.success()) {
        let why = format!(
            "{python} cannot import mcap and mcap_ros2 (pip install mcap mcap-ros2-support)"
        );
        assert!(
            std::env::var_os("MAGLEV_REQUIRE_PYTHON_MCAP").is_none(),
            "{why}, and MAGLEV_REQUIRE_PYTHON_MCAP is set"
        );
        return Err(why);
    }
    let o = Command::new(&python)
        .arg("-c")
        .arg(script)
        .arg(file)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "the Python reader fails on {}: {}",
        file.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let topics = v["topics"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, n)| (k.clone(), n.as_u64().unwrap()))
        .collect();
    Ok((topics, v["decoded"].as_u64().unwrap()))
}

/// Every sample from tick 0, each once, in order.
fn contiguous(ticks: &[u64]) -> bool {
    ticks.iter().enumerate().all(|(k, t)| *t == k as u64)
}

/// A seeded sequence of sizes (MB), so a failure can be repeated.
fn sizes(seed: u64, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((x >> 11) as f64 / (1u64 << 53) as f64)
        })
        .collect()
}

#[test]
fn a_log_left_by_kill_9_at_random_moments_reads_to_its_last_whole_chunk_and_recovers() {
    let seed = std::env::var("MAGLEV_KILL_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(24);
    println!("kill -9 points from seed {seed} (MAGLEV_KILL_SEED repeats them)");
    // At random points of the run: when its log has grown to a random
    // size (a whole run's is about 20 MB), whatever the machine's speed.
    for (k, mb) in sizes(seed, 3, 0.3, 15.0).into_iter().enumerate() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = config(dir.path(), "");
        let mut child = Command::new(env!("CARGO_BIN_EXE_maglevd"))
            .args(["run", "six-decentralized", "--config"])
            .arg(&cfg)
            .arg("--log-dir")
            .arg(dir.path())
            .env("RUST_LOG", "off")
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let grown = |d: &Path| {
            std::fs::read_dir(d)
                .ok()?
                .filter_map(|e| e.ok())
                .find(|e| e.path().extension().is_some_and(|x| x == "mcap"))
                .and_then(|e| e.metadata().ok())
                .map(|m| m.len())
        };
        while child.try_wait().unwrap().is_none()
            && grown(dir.path()).unwrap_or(0) < (mb * 1e6) as u64
        {
            std::thread::sleep(Duration::from_micros(500));
        }
        let _ = child.kill(); // SIGKILL
        let status = child.wait().unwrap();
        let log = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("the log was created");
        let (ticks, topics, l) = read(&log);
        println!(
            "kill {k} at {mb:.1} MB ({status}): {} of {} bytes whole, finalized {}, samples through tick {:?}, {topics:?}",
            l.extent.complete_bytes,
            l.extent.file_bytes,
            l.extent.finalized,
            ticks.last()
        );
        assert!(contiguous(&ticks), "kill {k}: samples missing or repeated");
        assert!(
            !l.extent.finalized,
            "kill {k}: the run ended before the kill"
        );
        // The replay's files are there whatever was cut: written first.
        assert!(l
            .attachments()
            .iter()
            .any(|(n, _)| n.starts_with("params:")));
        let out = dir.path().join("recovered.mcap");
        println!("  {}", recover(&log, &out).trim());
        let (rticks, rtopics, r) = read(&out);
        assert!(r.extent.finalized);
        assert_eq!(rticks, ticks, "kill {k}: the copy holds the same samples");
        assert_eq!(rtopics, topics);
        let copy = std::fs::read(&out).unwrap();
        let summary = mcap::Summary::read(&copy).unwrap().expect("a summary");
        let total: u64 = topics.values().sum();
        assert_eq!(summary.stats.expect("statistics").message_count, total);
        assert!(!summary.chunk_indexes.is_empty() || total == 0);
        assert!(r.metadata().iter().any(|m| m.name == "maglevd.recovered"));
        assert!(r.metadata().iter().any(|m| m.name == "maglevd.run"));
        match python_reads(&out) {
            Ok((ptopics, decoded)) => {
                assert_eq!(ptopics, topics);
                assert_eq!(decoded, ticks.len().min(1000) as u64);
            }
            Err(why) => println!("  the Python reader: skipped: {why}"),
        }
    }
}

/// Unmounts the tmpfs even when the test fails.
struct Mount(PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_log_on_a_full_disk_is_cut_back_to_its_last_whole_record_and_recovers() {
    // SAFETY: getuid has no preconditions.
    if unsafe { libc::getuid() } != 0 {
        println!("skipped: mounting a tiny tmpfs needs root; run as root, as CI does");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("tiny");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=3m", "tmpfs"])
        .arg(&mnt)
        .status();
    if !mounted.is_ok_and(|s| s.success()) {
        println!(
            "skipped: this machine refuses to mount a tmpfs (a container without CAP_SYS_ADMIN?)"
        );
        return;
    }
    let _mount = Mount(mnt.clone());
    // A warn reaction, so the run goes on to its end with its log failed.
    let cfg = config(dir.path(), "");
    let o = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(["run", "six-decentralized", "--config"])
        .arg(&cfg)
        .arg("--log-dir")
        .arg(&mnt)
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    let summary = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(1),
        "the full disk lands the run: {summary}"
    );
    assert!(summary.contains("logger_failure"), "{summary}");
    let log = std::fs::read_dir(&mnt)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("the log");
    let (ticks, topics, l) = read(&log);
    println!(
        "full disk: {} bytes, whole to the end with an end marker: {}; samples through tick {:?}; {topics:?}",
        l.extent.file_bytes,
        l.extent.finalized,
        ticks.last()
    );
    assert!(contiguous(&ticks) && !ticks.is_empty());
    assert_eq!(
        l.extent.complete_bytes, l.extent.file_bytes,
        "cut back to a whole record"
    );
    // The official reader reads it in place (the end marker), and the copy.
    match python_reads(&log) {
        Ok((ptopics, decoded)) => {
            assert_eq!(ptopics, topics);
            assert_eq!(decoded, ticks.len().min(1000) as u64);
        }
        Err(why) => println!("the Python reader: skipped: {why}"),
    }
    let out = dir.path().join("recovered.mcap");
    println!("{}", recover(&log, &out).trim());
    let (rticks, rtopics, r) = read(&out);
    assert!(r.extent.finalized);
    assert_eq!((rticks, rtopics), (ticks.clone(), topics));
    if let Ok((_, decoded)) = python_reads(&out) {
        assert_eq!(decoded, ticks.len().min(1000) as u64);
    }
}
