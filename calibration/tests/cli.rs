//! `maglev-cal` on impossible input: a sweep in millimetres (by its header
//! or by its values), a date that is not a date, a signal the channel map
//! does not carry, a serial that is not the map's; each refused with exit
//! 2 before a record is sealed. A good sweep prints a record `check` accepts.

use std::path::Path;
use std::process::Command;

fn cal(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_maglev-cal"))
        .args(args)
        .output()
        .expect("maglev-cal runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A gauge-block sweep of an eddy-current probe, 1 to 24 mm, in `scale`
/// of metres (1: SI, 1000: millimetres), under the header `column`.
fn sweep(dir: &Path, name: &str, column: &str, scale: f64) -> String {
    let mut text = format!("{column},volts\n");
    for k in 1..=24 {
        let gap_m = k as f64 * 1e-3;
        let v = 0.4 * gap_m * 1e3 + 0.002 * (gap_m * 1e3 - 12.0).powi(2) / 12.0;
        text += &format!("{},{v:.6}\n", gap_m * scale);
    }
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

/// `maglev-cal fit` of `file` with the usual arguments, `extra` replacing
/// the flags it names.
fn fit(extra: &[&str], file: &str) -> (i32, String, String) {
    let mut flags = vec![
        ("--kind", "gap"),
        ("--signal", "gap_1"),
        ("--serial", "EC-001"),
        ("--method", "gauge blocks 1 to 24 mm"),
    ];
    for pair in extra.chunks(2) {
        match flags.iter_mut().find(|(f, _)| *f == pair[0]) {
            Some(slot) => slot.1 = pair[1],
            None => flags.push((pair[0], pair[1])),
        }
    }
    let mut args = vec!["fit"];
    for (f, v) in flags {
        args.push(f);
        args.push(v);
    }
    args.push(file);
    cal(&args)
}

#[test]
fn a_sweep_in_the_wrong_units_a_non_date_or_an_unmapped_signal_is_refused_before_sealing() {
    let dir = tempfile::tempdir().unwrap();
    let good = sweep(dir.path(), "good.csv", "reference_m", 1.0);
    let (code, out, err) = fit(&["--date", "2024-02-29"], &good);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("[[gap]]") && out.contains("checksum = \"sha256:"),
        "{out}"
    );
    // The printed record is one `check` accepts.
    let file = dir.path().join("cal.toml");
    std::fs::write(
        &file,
        format!(
            "[limits]\ngap_residual_max_m = 2e-5\nlinear_residual_max_fraction = 0.01\nadc_range_v = [-10.0, 10.0]\n\n{out}"
        ),
    )
    .unwrap();
    let (code, _, err) = cal(&["check", file.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");

    let mm_header = sweep(dir.path(), "mm-header.csv", "reference_mm", 1000.0);
    let mm_values = sweep(dir.path(), "mm-values.csv", "reference_m", 1000.0);
    for (extra, file, needle) in [
        (
            vec![],
            mm_header.as_str(),
            "`reference_mm`: the sweep must be in SI",
        ),
        (vec![], mm_values.as_str(), "outside"),
        (
            vec!["--date", "yesterday"],
            good.as_str(),
            "`yesterday` is not a date",
        ),
        (vec!["--date", "2023-02-29"], good.as_str(), "is not a date"),
        (
            vec!["--signal", "gap_9"],
            good.as_str(),
            "has no such signal",
        ),
        (
            vec!["--signal", "hall_1"],
            good.as_str(),
            "a gap record is for a gap_N signal",
        ),
        (
            vec!["--serial", "EC-999"],
            good.as_str(),
            "has serial EC-001 on gap_1",
        ),
        (
            vec!["--residual-max", "NaN"],
            good.as_str(),
            "not a finite number",
        ),
    ] {
        let (code, out, err) = fit(&extra, file);
        assert_eq!(code, 2, "{extra:?} {file}: {out}{err}");
        assert!(out.is_empty(), "nothing sealed: {out}");
        assert!(err.contains(needle), "{extra:?} {file}: {err}");
    }
    let (code, _, err) = cal(&["check", dir.path().join("none.toml").to_str().unwrap()]);
    assert_eq!(code, 2, "a refused file exits 2, as in every binary: {err}");
}
