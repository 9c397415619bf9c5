//! A procedure file with a bad field is refused before anything runs, with
//! a message that names the file, the field and the value; `check`
//! validates every shipped procedure.

use std::path::Path;

use maglevd::RunOptions;

fn shipped(name: &str) -> String {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/procedures");
    std::fs::read_to_string(dir.join(format!("{name}.toml"))).expect("shipped procedure")
}

/// Writes the six-decentralized procedure with `edit` applied, pointing at
/// the shipped gain file, and returns the error of a run of it.
fn refused(edit: impl Fn(String) -> String) -> (String, std::path::PathBuf) {
    let dir = tempfile::tempdir().expect("tempdir");
    let gains =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/gains/six-decentralized.toml");
    let text = shipped("six-decentralized").replace(
        "gains = \"../gains/six-decentralized.toml\"",
        &format!("gains = {:?}", gains.display().to_string()),
    );
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, edit(text)).expect("write");
    let mut opts = RunOptions::new(path.to_str().expect("utf-8"));
    opts.log_dir = Some(dir.path().join("logs"));
    let err = match maglevd::run(&opts, None) {
        Ok(_) => panic!("a bad procedure file was run"),
        Err(e) => e.to_string(),
    };
    println!("{err}");
    assert!(
        !dir.path().join("logs").exists(),
        "a refused run must not start a log"
    );
    (err, path)
}

#[test]
fn a_negative_lift_duration_is_refused_naming_file_field_and_value() {
    let (err, path) = refused(|t| {
        t.replace(
            "duration_s = 2.0            # peak rate",
            "duration_s = -2.0  # peak rate",
        )
    });
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains("lift.duration_s"), "{err}");
    assert!(err.contains("-2"), "{err}");
}

#[test]
fn an_unknown_field_is_refused_by_name() {
    let (err, _) = refused(|t| t.replace("max_gap_error_m = 0.0015", "max_gap_eror_m = 0.0015"));
    assert!(err.contains("bad.toml"), "{err}");
    assert!(err.contains("max_gap_eror_m"), "{err}");
}

#[test]
fn a_lift_too_fast_for_the_jerk_limit_is_refused() {
    let (err, _) = refused(|t| {
        t.replace(
            "duration_s = 2.0            # peak rate 9.8 mm/s, peak jerk 0.059 m/s^3",
            "duration_s = 0.5",
        )
    });
    assert!(
        err.contains("lift.duration_s") && err.contains("jerk"),
        "{err}"
    );
}

#[test]
fn a_test_input_that_outlasts_the_hold_is_refused() {
    let (err, _) = refused(|t| {
        t.replace(
            "max_gap_error_m = 0.0015    # throughout, or a controlled landing\n",
            "max_gap_error_m = 0.0015\ntest_input = { kind = \"sinusoid\", amplitude_m = 0.0005, freq_hz = 2.0, start_s = 1.0, duration_s = 10.0 }\n",
        )
    });
    assert!(err.contains("hold.test_input.duration_s"), "{err}");
}

#[test]
fn a_missing_gain_file_is_refused_naming_the_gains_field() {
    let (err, _) = refused(|t| {
        let start = t.find("gains = ").expect("gains line");
        let end = start + t[start..].find('\n').expect("eol");
        format!("{}gains = \"nowhere.toml\"{}", &t[..start], &t[end..])
    });
    assert!(
        err.contains("`gains`") && err.contains("nowhere.toml"),
        "{err}"
    );
}

#[test]
fn every_shipped_procedure_passes_check() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/procedures");
    let files = maglevd::procedure::list(&dir).expect("list");
    assert!(files.len() >= 8 + 3);
    for f in files {
        let opts = RunOptions::new(f.to_str().expect("utf-8"));
        let text = maglevd::check(&opts).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(text.contains("sha256:"));
    }
}

#[test]
fn the_comedi_backend_without_boards_is_refused_with_one_clear_sentence() {
    // No lab boards here: no libcomedi, or no /dev/comedi0.
    let mut opts = RunOptions::new("six-decentralized");
    opts.backend = maglevd::Backend::Comedi;
    let err = maglevd::run(&opts, None)
        .err()
        .expect("refused")
        .to_string();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("apt-get install libcomedi0") || err.contains("/dev/comedi0"),
        "{err}"
    );
}
