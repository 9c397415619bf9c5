//! SIGINT and SIGTERM during a run: the procedure aborts into a controlled
//! landing, the process exits 1 on its own (not killed by the signal), and
//! the MCAP log is finalized: it reads back to its end with a summary section.
//! The runs are paced (wall-clock), and a test machine is no real-time host:
//! their config tolerates overruns, so what is tested is the signal path.

use std::process::{Command, Stdio};
use std::time::Duration;

fn run_and_signal(signal: i32) {
    let dir = tempfile::tempdir().expect("tempdir");
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("maglevd.toml");
    let calibration = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration");
    let config = std::fs::read_to_string(&shipped)
        .expect("shipped config")
        .replace("\"../calibration", &format!("\"{}", calibration.display()))
        .replace(
            "max_consecutive_overruns = 10",
            "max_consecutive_overruns = 1000000000",
        );
    let config_path = dir.path().join("maglevd.toml");
    std::fs::write(&config_path, config).expect("config");
    let child = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(["run", "six-decentralized", "--paced", "--config"])
        .arg(&config_path)
        .arg("--log-dir")
        .arg(dir.path())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("maglevd starts");
    // Paced, the procedure takes about 9 s: 1.5 s in it is arming or lifting.
    std::thread::sleep(Duration::from_millis(1500));
    let pid = i32::try_from(child.id()).expect("pid");
    // SAFETY: kill(2) with a pid of our own child and a valid signal number.
    assert_eq!(unsafe { libc::kill(pid, signal) }, 0);
    let out = child.wait_with_output().expect("maglevd exits");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "signal {signal}: {stdout}\n{stderr}"
    );
    assert!(
        stdout.contains("failed") || stdout.contains("aborted"),
        "{stdout}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    let log = std::fs::read_dir(dir.path())
        .expect("log dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("an MCAP file");
    let bytes = std::fs::read(&log).expect("log");
    let mut messages = 0u64;
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        m.expect("every message reads back");
        messages += 1;
    }
    assert!(messages > 1000, "only {messages} messages");
    let summary = mcap::Summary::read(&bytes).expect("summary section reads");
    assert!(
        summary.is_some(),
        "the log was not finalized (no summary section)"
    );
}

#[test]
fn sigint_lands_the_bogie_and_finalizes_the_log() {
    run_and_signal(libc::SIGINT);
}

#[test]
fn sigterm_lands_the_bogie_and_finalizes_the_log() {
    run_and_signal(libc::SIGTERM);
}
