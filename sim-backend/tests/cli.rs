//! `maglev-sim open-loop` on impossible scenarios: a gap in millimetres
//! typed as metres is refused (exit 2, naming file, field and value),
//! not simulated into a diverging CSV.

use std::process::Command;

#[test]
fn a_levitated_gap_the_bogie_cannot_be_at_is_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/free-fall.toml");
    let text = std::fs::read_to_string(&shipped).unwrap();
    for (gap, ok) in [
        ("0.010", true),
        ("10", false),
        ("0.0", false),
        ("0.05", false),
    ] {
        let scenario = dir.path().join(format!("gap-{gap}.toml"));
        std::fs::write(
            &scenario,
            text.replace("gap_m = 0.010", &format!("gap_m = {gap}")),
        )
        .unwrap();
        let csv = dir.path().join("out.csv");
        let out = Command::new(env!("CARGO_BIN_EXE_maglev-sim"))
            .arg("open-loop")
            .arg(&scenario)
            .arg("--out")
            .arg(&csv)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        if ok {
            assert_eq!(out.status.code(), Some(0), "{err}");
        } else {
            assert_eq!(out.status.code(), Some(2), "gap {gap}: {err}");
            assert!(err.contains("initial.gap_m"), "{err}");
            if gap != "0.0" {
                assert!(err.contains(gap) && err.contains("gap.resting_m"), "{err}");
            }
        }
        let _ = std::fs::remove_file(&csv);
    }
}
