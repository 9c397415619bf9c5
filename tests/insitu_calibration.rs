//! The in-situ calibration procedures (`maglevd calibrate`, issue 9) on the
//! simulated bogie at rest, in lockstep: zero offsets recover the simulated
//! sensors' own offsets, the files they write pass preflight and levitate
//! the bogie, a file is never written over another, and each check refuses
//! what it exists to catch (a dead amplifier, a wrong command gain, a gap
//! sensor off the resting gap, a gap sensor off the flux's gap, a channel
//! that is not steady), naming the magnet or the sensor.

mod common;

use std::path::{Path, PathBuf};

use maglev_calibration::sensor_cal::{
    CalibrationLimits, GapRecord, LinearKind, LinearRecord, SensorCalibration,
};
use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, SensorModels};
use maglev_sim::{FaultSchedule, InjectedFault, SensorErrors, SensorKind, SensorSet};
use maglevd::insitu::{
    amplifier, calibrate, flux_cross_check, resting_gap, zero_offsets, CalibrateOptions,
    CalibrationRun, InsituProcedure,
};

const SENSOR_SEED: u64 = 11;

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("parameters")
}

fn lab_map() -> ChannelMap {
    ChannelMap::lab().expect("the lab's channel map")
}

/// `procedure` on the simulated bogie, its new file (if any) at `dir/out.toml`.
fn run_in(
    dir: &Path,
    procedure: InsituProcedure,
    tweak: impl FnOnce(&mut CalibrateOptions),
) -> CalibrationRun {
    let mut o = CalibrateOptions::new(procedure);
    o.out = Some(dir.join("out.toml"));
    tweak(&mut o);
    let run = calibrate(&o).unwrap_or_else(|e| panic!("{}: {e}", procedure.name()));
    println!(
        "{}",
        serde_json::to_string_pretty(&run.to_json()).expect("json")
    );
    run
}

/// The file passes what preflight checks: load (validation, checksums) and
/// the channel map's serial numbers.
fn preflight_accepts(path: &Path) -> SensorCalibration {
    let cal = SensorCalibration::load(path)
        .unwrap_or_else(|e| panic!("{e}"))
        .value;
    let map = lab_map();
    cal.check_serials(path, map.serials())
        .unwrap_or_else(|e| panic!("{e}"));
    cal
}

/// A calibration of nominal curves except gap sensor `n` (1-based), whose
/// curve reads `shift_m` more than the nominal one: a sensor whose mount
/// moved since its sweep.
fn shifted_gap_file(dir: &Path, n: usize, shift_m: f64) -> PathBuf {
    let p = params();
    let nominal = SensorModels::nominal(&p).gap[n - 1];
    let mut r = GapRecord {
        signal: format!("gap_{n}"),
        serial: format!("EC-{n:03}"),
        date: "2026-12-14".into(),
        method: format!("test: the nominal curve shifted by {shift_m} m"),
        valid_v: nominal.band_v,
        coefficients_m: vec![nominal.coeffs_m[0] + shift_m, nominal.coeffs_m[1]],
        residual_rms_m: 0.0,
        residual_max_m: 0.0,
        checksum: String::new(),
    };
    r.seal();
    write_calibration(dir, "shifted-gap.toml", vec![r], vec![])
}

fn write_calibration(
    dir: &Path,
    name: &str,
    gap: Vec<GapRecord>,
    linear: Vec<LinearRecord>,
) -> PathBuf {
    let cal = SensorCalibration {
        limits: CalibrationLimits::nominal([-10.0, 10.0]),
        gap,
        linear,
    };
    let path = dir.join(name);
    std::fs::write(&path, toml::to_string(&cal).expect("toml")).expect("write");
    path
}

/// The analog channel of a sensor in the simulator's order: gap 1-6,
/// lateral 1-2, Hall 1-6, accel 1-6, monitor 1-6 (`SensorChain::sample`).
fn sim_channel(kind: LinearKind, n: usize) -> usize {
    match kind {
        LinearKind::Laser => 6 + n - 1,
        LinearKind::Hall => 8 + n - 1,
        LinearKind::Accelerometer => 14 + n - 1,
        LinearKind::CurrentMonitor => 20 + n - 1,
        LinearKind::CurrentCommand => unreachable!("not an input"),
    }
}

#[test]
fn zero_offsets_recover_the_simulated_sensors_offsets_and_the_file_levitates_six_decentralized() {
    let dir = tempfile::tempdir().expect("tempdir");
    let errors = SensorErrors::typical(SENSOR_SEED);
    let run = run_in(dir.path(), InsituProcedure::ZeroOffsets, |o| {
        o.sim_sensor_errors = Some(errors);
    });
    assert!(run.passed, "{:?}", run.failures());
    let path = run.written.clone().expect("a new file");
    let cal = preflight_accepts(&path);
    assert_eq!(
        cal.linear.len(),
        20,
        "6 Hall, 6 accel, 6 monitors, 2 lasers"
    );

    // The simulated sensor reads volts = c0 + c1 q; with the gain kept, the
    // offset that reads q = 0 at rest is -gain * c0. The ADC truncates: a
    // noiseless channel's mean is under one step below c0, a noisy one's
    // about half a step (the reading in operation carries the same bias, so
    // the offset takes it out too); the tolerance is one step plus 3 sigma
    // of the window's mean.
    let p = params();
    let set = SensorSet::with_errors(&p, &errors);
    let step_v = 20.0 / 4096.0;
    let window = zero_offsets::WINDOW_S * p.sensors.sample_rate_hz;
    let mut worst_recovered: f64 = 0.0;
    let mut largest_true_offset: f64 = 0.0;
    for r in &cal.linear {
        let n: usize = r.signal.rsplit('_').next().unwrap().parse().unwrap();
        let c = sim_channel(r.kind, n);
        let true_offset = -r.gain_si_per_v * set.curve[c].volts(0.0);
        let noise_v = set.noise_rms_v[c];
        let tol = r.gain_si_per_v.abs() * (step_v + 3.0 * noise_v / window.sqrt());
        let err = (r.offset_si - true_offset).abs();
        println!(
            "{:<18} offset {:+.4e} (true {:+.4e}): off by {:.2} ADC steps",
            r.signal,
            r.offset_si,
            true_offset,
            err / (r.gain_si_per_v.abs() * step_v)
        );
        assert!(err <= tol, "{}: {err:e} off, tolerance {tol:e}", r.signal);
        worst_recovered = worst_recovered.max(err / (r.gain_si_per_v.abs() * step_v));
        largest_true_offset =
            largest_true_offset.max(true_offset.abs() / (r.gain_si_per_v.abs() * step_v));
    }
    println!("recovered within {worst_recovered:.2} ADC steps; the largest true offset is {largest_true_offset:.1} steps");
    // Offsets up to 50 mV are ten ADC steps: the nominal zero would be off.
    assert!(largest_true_offset > 5.0, "{largest_true_offset}");

    let dir_runs = tempfile::tempdir().expect("tempdir");
    let report = common::run_in(dir_runs.path(), "six-decentralized", |o| {
        o.sim_sensor_errors = Some(errors);
        o.sensor_calibration = Some(path.clone());
    });
    assert!(report.succeeded, "{:?}", report.loop_report.failure);
}

#[test]
fn all_runs_end_to_end_and_writes_a_file_that_preflight_accepts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = run_in(dir.path(), InsituProcedure::All, |_| {});
    assert!(run.passed, "{:?}", run.failures());
    let names: Vec<&str> = run.reports.iter().map(|r| r.procedure).collect();
    assert_eq!(
        names,
        [
            "zero-offsets",
            "resting-gap",
            "amplifier",
            "flux-cross-check"
        ]
    );
    let path = run.written.clone().expect("a new file");
    let cal = preflight_accepts(&path);
    // 20 zeroed inputs and the 6 amplifiers' command records.
    assert_eq!(cal.linear.len(), 26);
    let p = params();
    let expected_a_per_v = amplifier::expected_gain(&p) * p.amplifier.command_full_scale_a / 10.0;
    for n in 1..=6 {
        let r = cal
            .linear_record(&format!("current_command_{n}"))
            .expect("command record");
        assert!(
            (r.gain_si_per_v / expected_a_per_v - 1.0).abs() < 0.01,
            "{}: {} A/V, the amplifier model gives {expected_a_per_v}",
            r.signal,
            r.gain_si_per_v
        );
    }
    for r in &run.reports {
        for c in &r.checks {
            if c.quantity == "time_constant_s" {
                assert!(
                    (c.measured / c.previous - 1.0).abs() < amplifier::TIME_CONSTANT_TOLERANCE,
                    "{}: {} s against {} s",
                    c.channel,
                    c.measured,
                    c.previous
                );
            }
        }
    }
    let mut opts = maglevd::RunOptions::new("six-decentralized");
    opts.sensor_calibration = Some(path);
    let text = maglevd::check(&opts).unwrap_or_else(|e| panic!("{e}"));
    assert!(text.contains("sensor_calibration"), "{text}");
}

#[test]
fn a_new_calibration_is_never_written_over_an_existing_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let existing = dir.path().join("out.toml");
    std::fs::write(&existing, "# keep me\n").expect("write");
    let err = calibrate(&{
        let mut o = CalibrateOptions::new(InsituProcedure::ZeroOffsets);
        o.out = Some(existing.clone());
        o
    })
    .expect_err("refused")
    .to_string();
    assert!(err.contains("already exists"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&existing).expect("read"),
        "# keep me\n"
    );
    // Without --out, the new file goes next to the base, with a new name.
    let base = shifted_gap_file(dir.path(), 1, 0.0);
    let before = std::fs::read(&base).expect("read");
    let run = calibrate(&{
        let mut o = CalibrateOptions::new(InsituProcedure::ZeroOffsets);
        o.sensor_calibration = Some(base.clone());
        o
    })
    .expect("calibrate");
    let written = run.written.expect("a new file");
    assert_ne!(written, base);
    assert_eq!(written.parent(), base.parent());
    assert_eq!(
        std::fs::read(&base).expect("read"),
        before,
        "the base is untouched"
    );
    let cal = preflight_accepts(&written);
    assert!(
        cal.gap_record("gap_1").is_some(),
        "the base's records are kept"
    );
}

#[test]
fn the_amplifier_check_refuses_a_dead_amplifier_naming_its_magnet() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = run_in(dir.path(), InsituProcedure::Amplifier, |o| {
        o.faults = FaultSchedule::one(0.0, InjectedFault::AmplifierDead { magnet: 4 });
    });
    assert!(!run.passed);
    assert!(run.written.is_none());
    assert!(!dir.path().join("out.toml").exists());
    let failures = run.failures();
    assert!(!failures.is_empty());
    assert!(
        failures.iter().all(|f| f.contains("magnet_4")),
        "{failures:?}"
    );
    let gain = run.reports[0]
        .checks
        .iter()
        .find(|c| c.channel == "magnet_4" && c.quantity == "current_gain")
        .expect("magnet 4's gain");
    assert!(gain.measured.abs() < 0.05, "{}", gain.measured);
}

#[test]
fn the_amplifier_check_refuses_a_wrong_command_gain_naming_its_magnet() {
    let dir = tempfile::tempdir().expect("tempdir");
    // A record that claims 20 % less current per volt than the amplifier gives.
    let nominal_a_per_v = params().amplifier.command_full_scale_a / 10.0;
    let mut r = LinearRecord {
        signal: "current_command_2".into(),
        serial: "AM-002".into(),
        kind: LinearKind::CurrentCommand,
        date: "2026-12-14".into(),
        method: "test: a wrong gain".into(),
        valid_v: [-10.0, 10.0],
        offset_si: 0.0,
        gain_si_per_v: 0.8 * nominal_a_per_v,
        residual_rms_si: 0.0,
        residual_max_si: 0.0,
        checksum: String::new(),
    };
    r.seal();
    let base = write_calibration(dir.path(), "wrong-gain.toml", vec![], vec![r]);
    let run = run_in(dir.path(), InsituProcedure::Amplifier, |o| {
        o.sensor_calibration = Some(base);
    });
    assert!(!run.passed);
    let failures = run.failures();
    assert!(
        !failures.is_empty() && failures.iter().all(|f| f.contains("magnet_2")),
        "{failures:?}"
    );
    let gain = run.reports[0]
        .checks
        .iter()
        .find(|c| c.channel == "magnet_2" && c.quantity == "current_gain")
        .expect("magnet 2's gain");
    assert!(
        (gain.measured - 1.25 * gain.previous).abs() < 0.02,
        "{}",
        gain.measured
    );
}

#[test]
fn the_resting_gap_check_refuses_a_gap_sensor_off_by_more_than_its_tolerance() {
    let dir = tempfile::tempdir().expect("tempdir");
    let shift_m = 2.5 * resting_gap::TOLERANCE_M;
    let base = shifted_gap_file(dir.path(), 3, shift_m);
    let run = run_in(dir.path(), InsituProcedure::RestingGap, |o| {
        o.sensor_calibration = Some(base);
    });
    assert!(!run.passed);
    let checks = &run.reports[0].checks;
    for c in checks {
        println!(
            "{}: {:.4} mm (expected {:.4} mm)",
            c.channel,
            c.measured * 1e3,
            c.previous * 1e3
        );
        let off = c.measured - c.previous;
        if c.channel == "gap_3" {
            assert!(!c.pass);
            assert!((off - shift_m).abs() < 20e-6, "{off}");
        } else {
            assert!(c.pass, "{}: {}", c.channel, c.note);
            assert!(off.abs() < 20e-6, "{}: {off}", c.channel);
        }
    }
    assert!(run.failures().iter().all(|f| f.contains("gap_3")));
}

#[test]
fn the_flux_cross_check_flags_a_biased_gap_sensor_and_passes_the_healthy_ones() {
    let dir = tempfile::tempdir().expect("tempdir");
    let shift_m = 1.5 * flux_cross_check::TOLERANCE_M;
    let base = shifted_gap_file(dir.path(), 2, shift_m);
    let run = run_in(dir.path(), InsituProcedure::FluxCrossCheck, |o| {
        o.sensor_calibration = Some(base);
    });
    assert!(!run.passed);
    for c in &run.reports[0].checks {
        let off = c.measured - c.previous;
        println!(
            "{}: gap {:.3} mm, flux gap {:.3} mm",
            c.channel,
            c.measured * 1e3,
            c.previous * 1e3
        );
        if c.channel == "gap_2" {
            assert!(!c.pass);
        } else {
            assert!(c.pass, "{}: {}", c.channel, c.note);
            assert!(
                off.abs() < 0.2 * flux_cross_check::TOLERANCE_M,
                "{}: {off}",
                c.channel
            );
        }
    }
}

#[test]
fn zero_offsets_refuse_a_channel_that_is_not_steady_and_an_e_stop_stops_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = run_in(dir.path(), InsituProcedure::ZeroOffsets, |o| {
        o.faults = FaultSchedule::one(
            0.0,
            InjectedFault::NoiseBurst {
                sensor: SensorKind::Hall,
                index: 2,
                rms_v: 0.2,
                duration_s: 5.0,
            },
        );
    });
    assert!(!run.passed);
    assert!(run.written.is_none());
    let failures = run.failures();
    assert_eq!(failures.len(), 1, "{failures:?}");
    assert!(
        failures[0].contains("hall_2") && failures[0].contains("not steady"),
        "{failures:?}"
    );

    let err = calibrate(&{
        let mut o = CalibrateOptions::new(InsituProcedure::All);
        o.out = Some(dir.path().join("estop.toml"));
        o.bench.estop_pressed = true;
        o
    })
    .expect_err("stopped")
    .to_string();
    assert!(err.contains("e-stop"), "{err}");
    assert!(!dir.path().join("estop.toml").exists());
}
