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
