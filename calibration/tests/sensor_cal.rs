//! Sensor calibrations: a fit recovers a sensor's true curve within its
//! noise; sealed records load back; and every bad input is refused with the
//! file and the reason: non-monotonic data, too few points, a residual over
//! the limit, a serial number that is not the channel map's, a corrupted
//! checksum.

use std::path::Path;

use maglev_calibration::fit::{
    fit_linear, fit_polynomial, parse_sweep_csv, FitError, FitLimits, SweepPoint,
};
use maglev_calibration::sensor_cal::{
    polynomial, CalibrationLimits, GapRecord, LinearKind, LinearRecord, RecordHeader,
    SensorCalibration,
};

/// A sensor's true (nonlinear) response: gap -> volts, as an eddy-current probe bends at its ends.
fn true_volts(gap_m: f64) -> f64 {
    let x = gap_m / 0.025;
    0.15 + 9.0 * x + 1.2 * x * x - 0.6 * x * x * x
}

/// A seeded, repeatable noise of about `rms` (a sum of uniform draws from an LCG).
fn noise(seed: &mut u64, rms: f64) -> f64 {
    let mut sum = 0.0;
    for _ in 0..12 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        sum += (*seed >> 11) as f64 / (1u64 << 53) as f64;
    }
    (sum - 6.0) * rms
}

/// A gauge-block sweep 1..24 mm every 0.5 mm, with gauge and reading noise.
fn sweep(noise_rms_m: f64) -> Vec<SweepPoint> {
    let mut seed = 7;
    (2..=48)
        .map(|k| {
            let gap = k as f64 * 0.0005;
            SweepPoint {
                volts: true_volts(gap + noise(&mut seed, noise_rms_m)),
                reference_si: gap,
            }
        })
        .collect()
}

fn gap_limits() -> FitLimits {
    FitLimits {
        max_order: 5,
        min_points: 8,
        residual_max_si: 20e-6,
    }
}

fn limits() -> CalibrationLimits {
    CalibrationLimits {
        gap_residual_max_m: 20e-6,
        linear_residual_max_fraction: 0.01,
        adc_range_v: [-10.0, 10.0],
    }
}

fn record_from(fit: &maglev_calibration::fit::Fit) -> GapRecord {
    GapRecord::from_fit(
        RecordHeader {
            signal: "gap_1".into(),
            serial: "EC-001".into(),
            date: "2026-12-14".into(),
            method: "static sweep, gauge blocks 1 to 24 mm".into(),
        },
        fit,
    )
}

#[test]
fn a_fit_recovers_the_true_curve_within_the_noise_over_the_valid_range() {
    let noise_rms_m = 3e-6;
    let fit = fit_polynomial(&sweep(noise_rms_m), &gap_limits()).expect("fit");
    assert!(
        fit.order >= 2,
        "a cubic sensor fitted with order {}",
        fit.order
    );
    // Compare with the inverse of the true curve across the valid range.
    let mut worst: f64 = 0.0;
    for k in 0..=200 {
        let gap = 0.001 + 0.023 * k as f64 / 200.0;
        let v = true_volts(gap);
        if v >= fit.valid_v[0] && v <= fit.valid_v[1] {
            worst = worst.max((polynomial(&fit.coefficients, v) - gap).abs());
        }
    }
    println!("order {}, residual rms {:.2} um; worst error against the true curve {:.2} um (noise {} um)",
        fit.order, fit.residual_rms_si * 1e6, worst * 1e6, noise_rms_m * 1e6);
    assert!(worst < 3.0 * noise_rms_m, "worst error {worst} m");
    // A linear fit of the same sensor is measurably off: calibration matters.
    let linear = fit_polynomial(
        &sweep(noise_rms_m),
        &FitLimits {
            max_order: 1,
            residual_max_si: 1.0,
            ..gap_limits()
        },
    )
    .unwrap();
    assert!(
        linear.residual_max_si > 100e-6,
        "the sensor is too linear to test: {}",
        linear.residual_max_si
    );
}

#[test]
fn a_sealed_record_loads_back_and_converts_like_the_fit() {
    let fit = fit_polynomial(&sweep(2e-6), &gap_limits()).unwrap();
    let cal = SensorCalibration {
        limits: limits(),
        gap: vec![record_from(&fit)],
        linear: vec![],
    };
    let text = toml::to_string(&cal).unwrap();
    let back = SensorCalibration::from_toml_str(&text, Path::new("cal.toml")).expect("valid");
    assert_eq!(back, cal);
}

#[test]
fn non_monotonic_data_is_refused() {
    let mut points = sweep(1e-6);
    points[10].volts = points[12].volts + 0.01;
    let err = fit_polynomial(&points, &gap_limits()).unwrap_err();
    assert!(matches!(err, FitError::NotMonotonic { .. }), "{err}");
    assert!(err.to_string().contains("not monotonic"), "{err}");
}

#[test]
fn too_few_points_are_refused() {
    let points = &sweep(1e-6)[..5];
    let err = fit_polynomial(points, &gap_limits()).unwrap_err();
    assert_eq!(
        err,
        FitError::TooFewPoints {
            found: 5,
            needed: 8
        }
    );
}

#[test]
fn a_residual_over_the_limit_is_refused() {
    let err = fit_polynomial(&sweep(40e-6), &gap_limits()).unwrap_err();
    assert!(matches!(err, FitError::ResidualOverLimit { .. }), "{err}");
    assert!(err.to_string().contains("over the limit"), "{err}");
}

#[test]
fn a_serial_number_that_is_not_the_channel_maps_is_refused() {
    let fit = fit_polynomial(&sweep(2e-6), &gap_limits()).unwrap();
    let cal = SensorCalibration {
        limits: limits(),
        gap: vec![record_from(&fit)],
        linear: vec![],
    };
    let file = Path::new("lab-sensors.toml");
    cal.check_serials(file, [("gap_1", Some("EC-001"))])
        .expect("matching serial");
    let err = cal
        .check_serials(file, [("gap_1", Some("EC-099"))])
        .unwrap_err();
    assert_eq!(err.field, "gap[0].serial");
    assert!(
        err.to_string().contains("lab-sensors.toml") && err.to_string().contains("EC-099"),
        "{err}"
    );
}

#[test]
fn a_corrupted_checksum_or_edited_record_is_refused() {
    let fit = fit_polynomial(&sweep(2e-6), &gap_limits()).unwrap();
    let cal = SensorCalibration {
        limits: limits(),
        gap: vec![record_from(&fit)],
        linear: vec![],
    };
    let text = toml::to_string(&cal).unwrap();
    // An edited coefficient no longer matches the checksum.
    let mut edited = cal.clone();
    edited.gap[0].coefficients_m[0] += 1e-4;
    let err =
        SensorCalibration::from_toml_str(&toml::to_string(&edited).unwrap(), Path::new("cal.toml"))
            .unwrap_err();
    assert_eq!(err.field, "gap[0].checksum");
    assert!(err.problem.contains("edited or corrupted"), "{err}");
    // A corrupted checksum itself.
    let corrupted = text.replacen("sha256:", "sha256:0", 1);
    let err = SensorCalibration::from_toml_str(&corrupted, Path::new("cal.toml")).unwrap_err();
    assert_eq!(err.field, "gap[0].checksum");
}

#[test]
fn a_curve_that_folds_over_inside_its_range_is_refused() {
    let mut r = record_from(&fit_polynomial(&sweep(2e-6), &gap_limits()).unwrap());
    r.coefficients_m = vec![0.0, 0.004, -0.0003];
    r.seal();
    let cal = SensorCalibration {
        limits: limits(),
        gap: vec![r],
        linear: vec![],
    };
    let err =
        SensorCalibration::from_toml_str(&toml::to_string(&cal).unwrap(), Path::new("cal.toml"))
            .unwrap_err();
    assert_eq!(err.field, "gap[0].coefficients_m");
    assert!(err.problem.contains("not monotonic"), "{err}");
}

#[test]
fn a_linear_sensor_fits_its_offset_and_gain() {
    // A Hall sensor: 0.1 T/V with a 20 mT offset.
    let points: Vec<SweepPoint> = (-8..=8)
        .map(|k| SweepPoint {
            volts: k as f64,
            reference_si: 0.02 + 0.1 * k as f64,
        })
        .collect();
    let fit = fit_linear(
        &points,
        &FitLimits {
            max_order: 1,
            min_points: 5,
            residual_max_si: 1e-3,
        },
    )
    .unwrap();
    assert!(
        (fit.coefficients[0] - 0.02).abs() < 1e-12 && (fit.coefficients[1] - 0.1).abs() < 1e-12
    );
    let mut r = LinearRecord {
        signal: "hall_1".into(),
        serial: "HS-001".into(),
        kind: LinearKind::Hall,
        date: "2026-12-14".into(),
        method: "reference gaussmeter".into(),
        valid_v: fit.valid_v,
        offset_si: fit.coefficients[0],
        gain_si_per_v: fit.coefficients[1],
        residual_rms_si: fit.residual_rms_si,
        residual_max_si: fit.residual_max_si,
        checksum: String::new(),
    };
    r.seal();
    let cal = SensorCalibration {
        limits: limits(),
        gap: vec![],
        linear: vec![r],
    };
    SensorCalibration::from_toml_str(&toml::to_string(&cal).unwrap(), Path::new("cal.toml"))
        .expect("valid");
}

#[test]
fn a_sweep_csv_names_the_line_it_cannot_read() {
    let points =
        parse_sweep_csv("reference_m,volts\n0.001,0.5\n0.002,1.0 # block 2\n\n", "m").unwrap();
    assert_eq!(points.len(), 2);
    let (line, why) = parse_sweep_csv("reference_m,volts\n0.001,0.5\n0.002,x\n", "m").unwrap_err();
    assert_eq!(line, 3);
    assert!(why.contains("`x`"), "{why}");
    // Columns by name, in any order, others ignored.
    let p = parse_sweep_csv("block,volts,reference_m\n1,0.5,0.001\n", "m").unwrap();
    assert_eq!(p[0].reference_si, 0.001);
    assert_eq!(p[0].volts, 0.5);
    // A sweep in millimetres says so in its header, and is refused.
    let (line, why) = parse_sweep_csv("reference_mm,volts\n1.0,0.5\n", "m").unwrap_err();
    assert_eq!(line, 1);
    assert!(
        why.contains("`reference_mm`") && why.contains("`reference_m`"),
        "{why}"
    );
    let (_, why) = parse_sweep_csv("0.001,0.5\n", "m").unwrap_err();
    assert!(why.contains("header row"), "{why}");
    let (line, why) = parse_sweep_csv("reference_m,volts\n0.001,0.5,7\n", "m").unwrap_err();
    assert_eq!(line, 2, "{why}");
}
