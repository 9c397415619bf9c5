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

/// A shipped fault schedule under `calibration/faults/`.
fn shipped_faults(name: &str) -> String {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../calibration/faults")
        .join(name);
    p.to_str().expect("utf-8").to_string()
}

#[test]
fn run_with_a_shipped_fault_file_trips_its_interlock_and_lands() {
    // gap-sensor-open.toml: gap sensor 3 opens 1.65 s into the hold.
    let dir = tempfile::tempdir().expect("tempdir");
    let faults = shipped_faults("gap-sensor-open.toml");
    let (code, out, err) = maglevd(&[
        "run",
        "six-decentralized",
        "--log-dir",
        dir.path().to_str().expect("utf-8"),
        "--faults",
        &faults,
    ]);
    // (The summary says "NOT landed": gap sensor 3 cannot tell where its
    // magnet is; tests/interlocks.rs checks the bench's true gaps.)
    assert_eq!(code, 1, "{err}");
    assert!(out.contains("FAILED"), "{out}");
    assert!(
        out.contains("first fault: sensor_invalid (reaction land) at 4.0"),
        "{out}"
    );
}

#[test]
fn a_bad_fault_file_is_refused_naming_file_field_and_value() {
    let dir = tempfile::tempdir().expect("tempdir");
    let f = dir.path().join("bad.toml");
    std::fs::write(
        &f,
        "[[faults]]\nat_s = 1.0\nkind = \"coil_open\"\nmagnet = 7\n",
    )
    .expect("write");
    let (code, _, err) = maglevd(&[
        "run",
        "six-decentralized",
        "--log-dir",
        dir.path().to_str().expect("utf-8"),
        "--faults",
        f.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bad.toml") && err.contains("faults[0].magnet") && err.contains('7'),
        "{err}"
    );
}

/// A config file in `dir`: the shipped one with `edit` applied to its text
/// (its relative paths made absolute, so it works from there).
fn config_with(dir: &std::path::Path, edit: impl FnOnce(String) -> String) -> String {
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("maglevd.toml");
    let text = std::fs::read_to_string(&shipped).expect("the shipped config");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = text.replace("\"../", &format!("\"{}/", root.display()));
    let path = dir.join("maglevd.toml");
    std::fs::write(&path, edit(text)).expect("write");
    path.display().to_string()
}

#[test]
fn the_comedi_backend_refuses_to_run_without_a_sensor_calibration_and_names_the_field() {
    let (code, _, err) = maglevd(&["check", "six-decentralized", "--backend", "comedi"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("require_sensor_calibration.comedi"), "{err}");
    assert!(err.contains("--sensor-calibration"), "{err}");
    // With one (written by the in-situ procedures), preflight accepts it.
    let dir = tempfile::tempdir().expect("tempdir");
    let cal = dir.path().join("zeroed.toml");
    let cal = cal.to_str().expect("utf-8");
    let (code, out, err) = maglevd(&["calibrate", "zero-offsets", "--out", cal]);
    assert_eq!(code, 0, "{err}");
    let report: serde_json::Value = serde_json::from_str(&out).expect("a JSON report");
    assert_eq!(report["passed"], true, "{out}");
    assert_eq!(report["written"], cal, "{out}");
    let (code, out, err) = maglevd(&[
        "check",
        "six-decentralized",
        "--backend",
        "comedi",
        "--sensor-calibration",
        cal,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("sensor_calibration"), "{out}");
    // The same file again is refused: a calibration is never written over.
    let (code, _, err) = maglevd(&["calibrate", "zero-offsets", "--out", cal]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("already exists"), "{err}");
}

#[test]
fn a_config_may_require_a_calibration_for_the_simulator_too_but_never_waive_it_for_comedi() {
    let dir = tempfile::tempdir().expect("tempdir");
    let strict = config_with(dir.path(), |t| t.replace("sim = false", "sim = true"));
    let (code, _, err) = maglevd(&["check", "six-decentralized", "--config", &strict]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("require_sensor_calibration.sim"), "{err}");
    let lax = config_with(dir.path(), |t| t.replace("comedi = true", "comedi = false"));
    let (code, _, err) = maglevd(&["check", "six-decentralized", "--config", &lax]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("require_sensor_calibration.comedi") && err.contains("false"),
        "{err}"
    );
}

/// A copy of a shipped file of `calibration/` with `edit` applied, in `dir`.
fn edited_copy(dir: &std::path::Path, shipped: &str, edit: impl Fn(String) -> String) -> String {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../calibration")
        .join(shipped);
    let text = std::fs::read_to_string(&src).expect("shipped file");
    let out = dir.join(src.file_name().expect("a file name"));
    std::fs::write(&out, edit(text)).expect("written");
    out.to_str().expect("utf-8").to_string()
}

#[test]
fn check_and_run_refuse_the_unstable_kp_67_gain_file_naming_the_pole_the_gap_and_the_loop() {
    // Issue 25: kp_per_s2 = 67 (for 6700) passed validation; its loop cannot
    // beat the negative spring (1852 s^-2) and the run failed in the lift.
    let dir = tempfile::tempdir().expect("tempdir");
    let gains_dir = dir.path().join("gains");
    std::fs::create_dir(&gains_dir).expect("mkdir");
    let gains = edited_copy(&gains_dir, "gains/six-decentralized.toml", |t| {
        let kp = t.find("kp_per_s2 = ").expect("the gap loop's kp");
        let end = kp + t[kp..].find('\n').expect("a line end");
        format!("{}kp_per_s2 = 67.0{}", &t[..kp], &t[end..])
    });
    let procedure = edited_copy(dir.path(), "procedures/six-decentralized.toml", |t| {
        t.replace("../gains/six-decentralized.toml", &gains)
    });
    let (code, _, err) = maglevd(&["check", &procedure]);
    assert_eq!(code, 2, "{err}");
    for part in [
        "six-decentralized.toml: field `gap_loop` = kp_per_s2 = 67",
        "unstable at a gap of 8.0 mm",
        "|z| = 1.001",
        "gap loops of magnets 1, 2, 3, 4, 5, 6",
        "mostly heave",
    ] {
        assert!(err.contains(part), "{part:?} not in {err}");
    }
    let log_dir = dir.path().join("runs");
    let (code, out, run_err) = maglevd(&[
        "run",
        &procedure,
        "--log-dir",
        log_dir.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, 2, "{run_err}");
    assert_eq!(run_err, err, "run refuses as check does");
    assert!(out.is_empty() && !log_dir.exists(), "nothing ran: {out}");
}

#[test]
fn check_reports_the_stability_and_what_each_lost_magnet_does() {
    let (code, out, err) = maglevd(&["check", "six-centralized"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(out.matches("stability of ").count(), 1, "{out}");
    assert!(out.contains("smallest phase margin"), "{out}");
    assert_eq!(out.matches(": lands on the others").count(), 6, "{out}");
    let (code, out, err) = maglevd(&["check", "four-centralized-flux"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        out.matches(": safe-off (unlandable_loss)").count(),
        4,
        "{out}"
    );
    // Floors above what the file gives: refused, naming the loop.
    let dir = tempfile::tempdir().expect("tempdir");
    let strict = config_with(dir.path(), |t| {
        t.replace("min_phase_margin_deg = 15.0", "min_phase_margin_deg = 40.0")
    });
    let (code, _, err) = maglevd(&["check", "six-centralized", "--config", &strict]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("field `modes.pitch`") && err.contains("phase margin"),
        "{err}"
    );
}

#[test]
fn impossible_arguments_are_refused_before_anything_runs() {
    for (args, needle) in [
        (
            &["run", "six-decentralized", "--abort-after", "NaN"][..],
            "not a time",
        ),
        (
            &["run", "six-decentralized", "--abort-after=-1"][..],
            "not a time",
        ),
        (&["ctl", "--timeout", "NaN", "status"][..], "not a time"),
        (&["hw-check", "--ticks", "0"][..], "--ticks"),
    ] {
        let (code, _, err) = maglevd(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    // A directory named as a procedure is a directory, not a missing file.
    let dir = tempfile::tempdir().unwrap();
    let (code, _, err) = maglevd(&["check", dir.path().to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("is a directory, not a procedure file"),
        "{err}"
    );
    // `log recover` of what is not a log.
    let notes = dir.path().join("notes.mcap");
    std::fs::write(&notes, "not a log").unwrap();
    let (code, _, err) = maglevd(&["log", "recover", notes.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not an MCAP log"), "{err}");
}

#[test]
fn a_config_that_weakens_a_safety_reaction_warns_at_every_start_and_is_in_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = std::fs::read_to_string(manifest.join("maglevd.toml"))
        .unwrap()
        .replace(
            "\"../calibration",
            &format!("\"{}", manifest.join("../calibration").display()),
        )
        .replace(
            "\nestop = { reaction = \"safe_off\", deadline_s = 0.0002 }",
            "\nestop = { reaction = \"warn\", deadline_s = 0.0002 }",
        );
    let path = dir.path().join("weak.toml");
    std::fs::write(&path, config).unwrap();
    let warning = "interlocks.estop.reaction = warn, weaker than the built-in safe_off";
    let (code, out, err) = maglevd(&[
        "check",
        "six-decentralized",
        "--config",
        path.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains(warning) && err.contains(warning),
        "{out}\n{err}"
    );
    let (code, _, err) = maglevd(&[
        "run",
        "six-decentralized",
        "--config",
        path.to_str().unwrap(),
        "--log-dir",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains(warning), "{err}");
    let log = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("the log");
    let bytes = std::fs::read(&log).unwrap();
    let l = maglevd::logread::Log::new(&bytes).unwrap();
    let run = l
        .metadata()
        .into_iter()
        .find(|m| m.name == "maglevd.run")
        .expect("maglevd.run");
    assert_eq!(run.metadata["weakened_safety"], warning);
}
