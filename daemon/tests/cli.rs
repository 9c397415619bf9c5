//! The command line: exit codes and messages of `run`, `check` and `procedures`.

use std::process::Command;

fn maglevd(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("maglevd runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn procedures_lists_the_eight_standard_ones_one_line_each() {
    let (code, out, _) = maglevd(&["procedures"]);
    assert_eq!(code, 0);
    for name in maglev_controllers_names() {
        assert_eq!(
            out.lines()
                .filter(|l| l.split_whitespace().next() == Some(name))
                .count(),
            1,
            "{name} in\n{out}"
        );
    }
}

fn maglev_controllers_names() -> [&'static str; 8] {
    [
        "six-decentralized",
        "six-decentralized-flux",
        "six-centralized",
        "six-centralized-flux",
        "four-decentralized",
        "four-decentralized-flux",
        "four-centralized",
        "four-centralized-flux",
    ]
}

#[test]
fn check_prints_every_file_with_its_checksum() {
    let (code, out, err) = maglevd(&["check", "six-decentralized"]);
    assert_eq!(code, 0, "{err}");
    for role in ["config", "params", "channel_map", "procedure", "gains"] {
        assert!(out.contains(role), "{out}");
    }
    assert_eq!(out.matches("sha256:").count(), 5);
}

/// Without the lab's boards (no libcomedi, or no /dev/comedi0 here) the comedi
/// backend and hw-check stop before anything moves, with one sentence that
/// names the package to install or the device node that is missing.
fn assert_one_clear_comedi_sentence(code: i32, out: &str, err: &str) {
    assert_ne!(code, 0);
    assert!(!err.contains("panicked"), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("maglevd: ")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    let names_the_fix =
        lines[0].contains("apt-get install libcomedi0") || lines[0].contains("/dev/comedi0");
    assert!(names_the_fix, "{err}");
    assert!(!out.contains("succeeded"), "{out}");
}

#[test]
fn the_comedi_backend_without_boards_exits_non_zero_with_one_sentence() {
    let (code, out, err) = maglevd(&["run", "six-decentralized", "--backend", "comedi"]);
    assert_one_clear_comedi_sentence(code, &out, &err);
}

#[test]
fn hw_check_without_boards_exits_non_zero_with_one_sentence() {
    let (code, out, err) = maglevd(&["hw-check", "--ticks", "10"]);
    assert_one_clear_comedi_sentence(code, &out, &err);
}

#[test]
fn an_unknown_procedure_is_refused() {
    let (code, _, err) = maglevd(&["check", "no-such-procedure"]);
    assert_eq!(code, 2);
    assert!(err.contains("no-such-procedure.toml"), "{err}");
}

#[test]
fn an_aborted_run_exits_non_zero_and_prints_its_summary() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (code, out, err) = maglevd(&[
        "run",
        "four-decentralized",
        "--log-dir",
        dir.path().to_str().expect("utf-8"),
        "--abort-after",
        "0.3",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(out.contains("aborted, landed"), "{out}");
    assert!(out.contains("log: "), "{out}");
}
