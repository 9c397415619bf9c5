//! Calibration matters in the simulator as it does on the bogie: the
//! simulated sensors have true curves of their own (gain, offset and bow off
//! the data sheet's). A static sweep of each gap sensor against known gaps,
//! fitted with maglev-cal's fit, recovers its curve within the sensor noise;
//! a levitation with that calibration holds the true gaps within 0.1 mm of
//! the command, while one with the nominal calibration does not.

use std::path::Path;

use maglev_calibration::fit::{fit_polynomial, FitLimits, SweepPoint};
use maglev_calibration::sensor_cal::{
    polynomial, CalibrationLimits, GapRecord, RecordHeader, SensorCalibration,
};
use maglev_calibration::BogieParams;
use maglev_drivers::{Daq, DaqError, InputScan, OutputFrame};
use maglev_sim::{SensorErrors, SensorSet, SimDaq};
use maglevd::rt;
use maglevd::RunOptions;

const SENSOR_SEED: u64 = 11;

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("parameters")
}

/// The gauge-block sweep of gap sensor i (1 to 24 mm every 0.5 mm), read
/// with the sensor's noise (seeded), and its fit as a sealed record.
fn calibrate(p: &BogieParams, set: &SensorSet, i: usize) -> GapRecord {
    let noise_v = p.sensors.gap_sensor.noise_rms_m * 400.0;
    let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ i as u64;
    let mut gauss = || {
        // Irwin-Hall: 12 uniforms, mean 6, variance 1.
        (0..12)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64
            })
            .sum::<f64>()
            - 6.0
    };
    let points: Vec<SweepPoint> = (2..=48)
        .map(|k| {
            let gap_m = k as f64 * 0.0005;
            SweepPoint {
                volts: set.gap_volts(i, gap_m) + noise_v * gauss(),
                reference_si: gap_m,
            }
        })
        .collect();
    let fit = fit_polynomial(
        &points,
        &FitLimits {
            max_order: 5,
            min_points: 8,
            residual_max_si: 20e-6,
        },
    )
    .expect("fit");
    GapRecord::from_fit(
        RecordHeader {
            signal: format!("gap_{}", i + 1),
            serial: format!("EC-{:03}", i + 1),
            date: "2026-12-14".into(),
            method: "simulated static sweep, 47 gauge blocks 1 to 24 mm".into(),
        },
        &fit,
    )
}

fn calibration(p: &BogieParams, set: &SensorSet) -> SensorCalibration {
    SensorCalibration {
        limits: CalibrationLimits {
            gap_residual_max_m: 20e-6,
            linear_residual_max_fraction: 0.01,
            adc_range_v: [-10.0, 10.0],
        },
        gap: (0..6).map(|i| calibrate(p, set, i)).collect(),
        linear: vec![],
    }
}

#[test]
fn a_fitted_sweep_recovers_each_simulated_sensors_true_curve_within_its_noise() {
    let p = params();
    let set = SensorSet::with_errors(&p, &SensorErrors::typical(SENSOR_SEED));
    let nominal_m_per_v =
        (p.sensors.gap_sensor.range_m[1] - p.sensors.gap_sensor.range_m[0]) / 10.0;
    let mut worst_nominal: f64 = 0.0;
    for (i, r) in calibration(&p, &set).gap.iter().enumerate() {
        let mut worst_fit: f64 = 0.0;
        for k in 0..=100 {
            let gap_m = 0.0015 + 0.022 * k as f64 / 100.0;
            let v = set.gap_volts(i, gap_m);
            if v >= r.valid_v[0] && v <= r.valid_v[1] {
                worst_fit = worst_fit.max((polynomial(&r.coefficients_m, v) - gap_m).abs());
                worst_nominal = worst_nominal.max((v * nominal_m_per_v - gap_m).abs());
            }
        }
        println!(
            "gap sensor {}: fitted curve within {:.1} um of the true one (noise {:.0} um)",
            i + 1,
            worst_fit * 1e6,
            p.sensors.gap_sensor.noise_rms_m * 1e6
        );
        assert!(
            worst_fit < 3.0 * p.sensors.gap_sensor.noise_rms_m,
            "sensor {}: {worst_fit} m",
            i + 1
        );
    }
    println!(
        "the nominal curve is up to {:.3} mm off",
        worst_nominal * 1e3
    );
    assert!(
        worst_nominal > 1e-4,
        "the simulated sensors are too close to nominal: {worst_nominal} m"
    );
}

/// The simulated bogie behind the loop, recording the true gaps in a window.
struct TrueGaps {
    inner: SimDaq,
    window_s: [f64; 2],
    sum_m: [f64; 6],
    count: f64,
}

impl Daq for TrueGaps {
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError> {
        self.inner.read_scan(scan)?;
        let t = self.inner.plant().time_s();
        if t >= self.window_s[0] && t < self.window_s[1] {
            for (i, m) in self.inner.plant().truth().magnets.iter().enumerate() {
                self.sum_m[i] += m.gap_m;
            }
            self.count += 1.0;
        }
        Ok(())
    }
    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError> {
        self.inner.write(out)
    }
}

/// Levitates six-decentralized with the given calibration file (or the
/// nominal models); returns the largest |mean true gap - command| over the
/// last 2 s of the hold.
fn hold_error_m(calibration: Option<&Path>) -> f64 {
    let mut opts = RunOptions::new("six-decentralized");
    opts.sim_sensor_errors = Some(SensorErrors::typical(SENSOR_SEED));
    opts.sensor_calibration = calibration.map(Path::to_path_buf);
    let prepared = maglevd::prepare(&opts).expect("prepare");
    let (sim, setup) = maglevd::run::build(&opts, &prepared).expect("build");
    let hold_start = setup.plan.planned_hold_start_s();
    let hold_end = hold_start + setup.plan.file.hold.duration_s;
    let nominal_m = setup.plan.nominal_m;
    let mut daq = TrueGaps {
        inner: sim,
        window_s: [hold_end - 2.0, hold_end],
        sum_m: [0.0; 6],
        count: 0.0,
    };
    let report = rt::run_loop_unlogged(&mut daq, setup);
    assert!(
        daq.count > 1000.0,
        "the hold window saw {} scans",
        daq.count
    );
    let _ = report;
    daq.sum_m
        .iter()
        .map(|s| (s / daq.count - nominal_m).abs())
        .fold(0.0, f64::max)
}

#[test]
fn with_the_fitted_calibration_the_true_gaps_hold_within_0_1_mm_and_with_the_nominal_they_do_not() {
    let p = params();
    let set = SensorSet::with_errors(&p, &SensorErrors::typical(SENSOR_SEED));
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("sim-bogie-sensors.toml");
    std::fs::write(
        &path,
        toml::to_string(&calibration(&p, &set)).expect("toml"),
    )
    .expect("write");
    let fitted = hold_error_m(Some(&path));
    let nominal = hold_error_m(None);
    println!("true gap error during the hold: fitted calibration {:.3} mm, nominal calibration {:.3} mm (limit 0.1 mm)", fitted * 1e3, nominal * 1e3);
    assert!(fitted < 1e-4, "fitted calibration: {fitted} m");
    assert!(nominal > 1e-4, "nominal calibration: {nominal} m");
}
