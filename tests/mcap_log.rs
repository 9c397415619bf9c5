//! The run's MCAP file reads back with the mcap crate: one full-rate
//! message per tick with strictly increasing timestamps and no sequence gap,
//! every channel with a schema, the CDR samples decodable against their
//! ros2msg schema, and the run's files recorded with their checksums. If
//! Python with the official `mcap` and `mcap-ros2-support` packages is
//! present, it must decode the samples too.

mod common;

use std::collections::BTreeMap;

use maglevd::logger::{SAMPLE_TOPIC, STAGE_TOPIC, SUMMARY_TOPIC};
use maglevd::sample::decode_cdr;

#[test]
fn the_log_has_one_sample_per_tick_in_order_with_schemas_and_the_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), "six-centralized", |_| {});
    assert!(r.succeeded);
    let name = r
        .log_path
        .file_name()
        .expect("name")
        .to_string_lossy()
        .into_owned();
    assert!(name.ends_with("Z_six-centralized.mcap"), "{name}");
    let bytes = std::fs::read(&r.log_path).expect("log");

    let mut last_log_time = 0u64;
    let mut sequences: BTreeMap<u16, u32> = BTreeMap::new();
    let mut samples = 0u64;
    let mut stage_changes = 0;
    let mut summary = None;
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        assert!(
            m.log_time > last_log_time,
            "log_time not strictly increasing on {}",
            m.channel.topic
        );
        last_log_time = m.log_time;
        let schema = m
            .channel
            .schema
            .as_ref()
            .unwrap_or_else(|| panic!("{} has no schema", m.channel.topic));
        assert!(!schema.data.is_empty());
        let seq = sequences.entry(m.channel.id).or_insert(0);
        assert_eq!(m.sequence, *seq + 1, "sequence gap on {}", m.channel.topic);
        *seq = m.sequence;
        match m.channel.topic.as_str() {
            SAMPLE_TOPIC => {
                assert_eq!(m.channel.message_encoding, "cdr");
                assert_eq!(schema.encoding, "ros2msg");
                let s = decode_cdr(&m.data).expect("a whole CDR sample");
                assert_eq!(s.tick, samples, "one sample per tick, in order");
                assert_eq!(s.dropped_samples, 0);
                samples += 1;
            }
            STAGE_TOPIC => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
                assert!(v["stage"].is_string());
                stage_changes += 1;
            }
            SUMMARY_TOPIC => {
                summary = Some(serde_json::from_slice::<serde_json::Value>(&m.data).expect("json"))
            }
            _ => {}
        }
    }
    assert_eq!(samples, r.loop_report.ticks);
    assert_eq!(stage_changes, 12, "six stages entered and completed");
    let summary = summary.expect("a summary message");
    assert_eq!(summary["succeeded"], true);

    let s = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("finalized");
    for c in s.channels.values() {
        assert!(c.schema.is_some(), "{} has no schema", c.topic);
    }
    let mut attached = BTreeMap::new();
    for a in &s.attachment_indexes {
        let a = mcap::read::attachment(&bytes, a).expect("attachment");
        attached.insert(
            a.name.split(':').next().expect("role").to_string(),
            maglev_calibration::sha256_hex(&a.data),
        );
    }
    let mut recorded = BTreeMap::new();
    for m in &s.metadata_indexes {
        let m = mcap::read::metadata(&bytes, m).expect("metadata");
        if m.name == "maglevd.files" {
            recorded = m.metadata.clone();
        }
    }
    for role in ["config", "params", "channel_map", "procedure", "gains"] {
        let sha = attached
            .get(role)
            .unwrap_or_else(|| panic!("{role} not attached"));
        assert!(
            recorded[role].ends_with(&format!("sha256:{sha}")),
            "{role}: {}",
            recorded[role]
        );
    }
}

#[test]
fn an_estop_in_the_hold_is_logged_through_the_drop_and_the_coils_decay_to_rest() {
    // The software e-stop 1.65 s into six-decentralized's hold: a safe-off at
    // 10 mm with ~12 A in the coils. The log goes on past the trip tick
    // until the bogie is on its skids with the currents decayed.
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), "six-decentralized", |o| {
        o.software_estop_after_s = Some(4.0);
    });
    let trip = r.loop_report.interlocks.first_fault_tick;
    assert_eq!(r.first_fault(), maglevd::Fault::SoftwareEStop);
    assert!(r.loop_report.rest.reached, "{:?}", r.loop_report.rest);
    let bytes = std::fs::read(&r.log_path).expect("log");
    let samples: Vec<_> = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == SAMPLE_TOPIC)
        .map(|m| decode_cdr(&m.data).expect("a sample"))
        .collect();
    assert_eq!(
        samples.len() as u64,
        r.loop_report.ticks,
        "every tick logged"
    );
    let at_trip = &samples[trip as usize];
    let last = samples.last().expect("samples");
    let after_s = (last.tick - trip) as f64 * r.period_s;
    println!(
        "e-stop at {:.4} s: gaps {:.2}-{:.2} mm, currents {:.1}-{:.1} A; the log ends {after_s:.3} s \
         later at gaps {:.2}-{:.2} mm, currents below {:.2} A",
        trip as f64 * r.period_s,
        at_trip.gap_m.iter().fold(f64::INFINITY, |a, &b| a.min(b)) * 1e3,
        at_trip.gap_m.iter().fold(0.0, |a: f64, &b| a.max(b)) * 1e3,
        at_trip.current_a.iter().fold(f64::INFINITY, |a, &b| a.min(b)),
        at_trip.current_a.iter().fold(0.0, |a: f64, &b| a.max(b)),
        last.gap_m.iter().fold(f64::INFINITY, |a, &b| a.min(b)) * 1e3,
        last.gap_m.iter().fold(0.0, |a: f64, &b| a.max(b)) * 1e3,
        last.current_a.iter().fold(0.0, |a: f64, &b| a.max(b.abs())),
    );
    assert!(
        at_trip.gap_m.iter().all(|g| (g - 0.010).abs() < 0.001),
        "levitating at the trip"
    );
    assert!(
        at_trip.current_a.iter().all(|c| *c > 8.0),
        "coils carrying at the trip"
    );
    // The drop and the decay are in the log: every gap passes from the hold
    // to the skids, every current from the hold's to zero, after the trip.
    let after: Vec<_> = samples.iter().filter(|s| s.tick > trip).collect();
    for i in 0..6 {
        let first_on_skid = after.iter().position(|s| s.gap_m[i] > 0.0185);
        let first_decayed = after.iter().position(|s| s.current_a[i].abs() < 0.5);
        let (Some(k), Some(d)) = (first_on_skid, first_decayed) else {
            panic!("magnet {}: the drop or the decay is not in the log", i + 1);
        };
        assert!(
            k > 50 && d > 10,
            "magnet {}: on the skid {k}, decayed {d} ticks after",
            i + 1
        );
    }
    assert!(
        last.gap_m.iter().all(|g| (g - 0.019).abs() < 0.001),
        "ends on the skids"
    );
    assert!(
        last.current_a.iter().all(|c| c.abs() < 0.5),
        "ends with the currents decayed"
    );
    assert!(last.stage == maglevd::StageKind::Done);
}

#[test]
fn the_official_python_reader_decodes_the_samples() {
    let probe = std::process::Command::new("python3")
        .args(["-c", "import mcap, mcap_ros2"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        _ => {
            println!("skipped: python3 with the `mcap` and `mcap-ros2-support` packages is not installed");
            return;
        }
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), "four-decentralized", |o| {
        o.abort_after_s = Some(0.5)
    });
    let script = r#"
import sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    n = 0
    for _, _, _, m in reader.iter_decoded_messages(topics=["/maglevd/sample"]):
        assert m.tick == n, (m.tick, n)
        assert len(m.gap_m) == 6 and len(m.ai_v) == 32
        n += 1
print(n)
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script, r.log_path.to_str().expect("utf-8")])
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let n: u64 = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("count");
    assert_eq!(n, r.loop_report.ticks);
}
