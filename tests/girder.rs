//! The bogie on the girder (chapter 5) through maglevd: at 30 m/s its heave
//! acceleration spectrum has its lines where the span crossing puts them,
//! and decentralized and centralized control both ride below 0.315 m/s^2
//! (Sec. 5.8), printed beside the dissertation's figures; and the girder
//! procedures' files are what they claim, refused where they cannot run.

mod common;

use std::path::Path;

use maglev_calibration::BogieParams;
use maglev_sim::ride_quality::RideQuality;
use maglevd::procedure::{Procedure, ProcedureFile};

/// Sec. 5.8's maximum heave accelerations at 30 m/s, both at 3 Hz (m/s^2):
/// (configuration, decentralized, centralized). Configuration 1 minimizes
/// J(I_c, z_i), configuration 2 J(I_c, theta_i).
const SEC_5_8: [(&str, f64, f64); 2] = [
    ("configuration 1", 0.0447, 0.0497),
    ("configuration 2", 0.0447, 0.0522),
];

fn ride_quality_of(procedure: &str) -> RideQuality {
    let dir = tempfile::tempdir().expect("tempdir");
    let report = common::run_in(dir.path(), procedure, |_| {});
    assert!(report.succeeded, "{procedure} did not succeed");
    report
        .logger
        .ride_quality
        .clone()
        .unwrap_or_else(|| panic!("{procedure}: no ride quality in the summary"))
}

#[test]
fn at_30_m_s_the_heave_spectrum_has_its_lines_at_the_span_crossing_harmonics_and_both_schemes_ride_below_0_315(
) {
    let p = BogieParams::odu_bogie().expect("parameters");
    let crossing_hz = 30.0 / (p.girder.span_m + p.girder.column_rigid_length_m);
    let decentralized = ride_quality_of("girder-30-six-decentralized");
    let centralized = ride_quality_of("girder-30-six-centralized");
    println!("heave acceleration, largest spectral line at 30 m/s (m/s^2), span crossing {crossing_hz:.4} Hz:");
    println!("  {:<34} {:>14} {:>14}", "", "decentralized", "centralized");
    let line = |r: &RideQuality| {
        let l = r.heave_peaks[0];
        format!("{:.4} @ {:.2} Hz", l.amplitude_m_s2, l.freq_hz)
    };
    println!(
        "  {:<34} {:>14} {:>14}",
        "this simulator (six magnets)",
        line(&decentralized),
        line(&centralized)
    );
    for (name, d, c) in SEC_5_8 {
        println!(
            "  {:<34} {:>14} {:>14}",
            format!("dissertation, {name}"),
            format!("{d:.4} @ 3 Hz"),
            format!("{c:.4} @ 3 Hz")
        );
    }
    println!(
        "  ISO 2631-1 a_wz (W_k): {:.4} and {:.4} m/s^2; threshold (Table 5.1) {} m/s^2",
        decentralized.vertical_wk_rms_m_s2,
        centralized.vertical_wk_rms_m_s2,
        decentralized.threshold_m_s2
    );
    for (name, r) in [
        ("decentralized", &decentralized),
        ("centralized", &centralized),
    ] {
        assert!(r.peak_m_s2() < 0.315, "{name}: {}", r.summary());
        assert!(r.vertical_wk_rms_m_s2 < 0.315, "{name}: {}", r.summary());
        // The window is a whole number of span crossings, so the harmonics
        // fall on bins: the largest lines are harmonics of the crossing.
        for l in &r.heave_peaks[..3] {
            let harmonic = l.freq_hz / crossing_hz;
            assert!(
                (harmonic - harmonic.round()).abs() < 1e-6,
                "{name}: a line at {:.4} Hz is not a harmonic of {crossing_hz:.4} Hz",
                l.freq_hz
            );
        }
        // And off the harmonics there is little: the largest peak that is
        // not one is a small part of the largest line.
        let off = r
            .heave_peaks
            .iter()
            .filter(|l| {
                let h = l.freq_hz / crossing_hz;
                (h - h.round()).abs() > 1e-6
            })
            .map(|l| l.amplitude_m_s2)
            .fold(0.0, f64::max);
        assert!(off < 0.1 * r.peak_m_s2(), "{name}: {off} off the harmonics");
    }
    // Sec. 5.8: the centralized scheme's heave acceleration is a little higher.
    assert!(centralized.peak_m_s2() > decentralized.peak_m_s2());
}

fn procedures_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/procedures")
}

/// Every configuration at 10, 20 and 30 m/s, each its standard procedure's
/// stages with a hold long enough for the run and a [track].
#[test]
fn every_configuration_has_its_girder_procedures_at_10_20_and_30_m_s() {
    let p = BogieParams::odu_bogie().expect("parameters");
    let dir = procedures_dir();
    let configs = [
        "six-decentralized",
        "six-centralized",
        "four-decentralized",
        "four-centralized",
        "six-decentralized-flux",
        "six-centralized-flux",
        "four-decentralized-flux",
        "four-centralized-flux",
    ];
    for config in configs {
        let standard: ProcedureFile =
            toml::from_str(&std::fs::read_to_string(dir.join(format!("{config}.toml"))).unwrap())
                .unwrap();
        for speed in [10.0, 20.0, 30.0] {
            let path = dir.join(format!("girder-{speed}-{config}.toml"));
            let loaded = Procedure::load(&path, &p, true)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let f = &loaded.file.value;
            let track = f.track.expect("a track");
            assert_eq!(track.speed_m_s, speed, "{}", path.display());
            assert_eq!(f.gains, standard.gains);
            assert_eq!(
                (f.preflight, f.arm, f.lift, f.land, f.disarm),
                (
                    standard.preflight,
                    standard.arm,
                    standard.lift,
                    standard.land,
                    standard.disarm
                )
            );
            assert!(track.start_s + track.run_s(&p.girder) <= f.hold.duration_s);
        }
    }
}

#[test]
fn a_girder_procedure_refuses_a_hold_shorter_than_its_run_and_a_backend_without_the_girder() {
    let p = BogieParams::odu_bogie().expect("parameters");
    let dir = tempfile::tempdir().expect("tempdir");
    let text = std::fs::read_to_string(procedures_dir().join("girder-30-six-decentralized.toml"))
        .unwrap()
        .replace(
            "gains = \"../gains/",
            &format!("gains = \"{}/", procedures_dir().join("../gains").display()),
        );
    let short = dir.path().join("short.toml");
    std::fs::write(
        &short,
        text.replace("duration_s = 12.3", "duration_s = 5.0"),
    )
    .unwrap();
    let e = Procedure::load(&short, &p, true).expect_err("a hold too short");
    println!("{e}");
    assert_eq!(
        (e.field.as_str(), e.value.as_str()),
        ("hold.duration_s", "5")
    );
    let fine = dir.path().join("fine.toml");
    std::fs::write(&fine, &text).unwrap();
    let e = Procedure::load(&fine, &p, false).expect_err("not simulated");
    println!("{e}");
    assert_eq!(e.field, "track");
    let fast = dir.path().join("fast.toml");
    std::fs::write(
        &fast,
        text.replace("speed_m_s = 30.0", "speed_m_s = 3000.0"),
    )
    .unwrap();
    let e = Procedure::load(&fast, &p, true).expect_err("too fast");
    assert_eq!(
        (e.field.as_str(), e.value.as_str()),
        ("track.speed_m_s", "3000")
    );
}
