//! Volts <-> SI for every sensor and amplifier line: round trips over the
//! valid band, the ADC's quantization, rail readings, the gap polynomial and
//! the current command's clamp.

use maglev_calibration::BogieParams;
use maglev_drivers::sensors::MAX_POLY_COEFFS;
use maglev_drivers::{AdcRange, CurrentCommand, GapSensor, LinearSensor, SensorModels};
use proptest::prelude::*;

fn models() -> SensorModels {
    SensorModels::nominal(&BogieParams::odu_bogie().expect("the shipped parameter file must load"))
}

/// Every linear channel of the nominal models, with its name.
fn linear_channels(m: &SensorModels) -> Vec<(String, LinearSensor)> {
    let mut out = Vec::new();
    for (k, s) in m.lateral.iter().enumerate() {
        out.push((format!("lateral_{}", k + 1), *s));
    }
    for (k, s) in m.hall.iter().enumerate() {
        out.push((format!("hall_{}", k + 1), *s));
    }
    for (k, s) in m.accel.iter().enumerate() {
        out.push((format!("accel_{}", k + 1), *s));
    }
    for (k, s) in m.current_monitor.iter().enumerate() {
        out.push((format!("current_monitor_{}", k + 1), *s));
    }
    out
}

/// A point `t` of the way across `band`.
fn across(band: [f64; 2], t: f64) -> f64 {
    band[0] + t * (band[1] - band[0])
}

/// A mild cubic, rising over 0..10 V: about 0 to 25 mm, 7 % off linear at the top.
fn cubic_gap_sensor() -> GapSensor {
    let mut coeffs_m = [0.0; MAX_POLY_COEFFS];
    coeffs_m[..4].copy_from_slice(&[0.0002, 0.0021, 0.00002, 0.000001]);
    GapSensor {
        coeffs_m,
        band_v: [-0.1, 9.99],
    }
}

#[test]
fn nominal_models_map_the_parameter_file_spans() {
    let m = models();
    // Hall: +-10 V is +-1 T; lateral: +-10 V is +-10 mm; monitor: 10 V is 40 A.
    assert!((m.hall[0].gain_si_per_v - 0.1).abs() < 1e-15);
    assert!((m.lateral[0].gain_si_per_v - 0.001).abs() < 1e-15);
    assert!((m.current_monitor[0].gain_si_per_v - 4.0).abs() < 1e-15);
    assert!((m.accel[0].gain_si_per_v - 4.905).abs() < 1e-12);
    // Gap: 0 V is 0 m, 10 V would be 25 mm.
    assert!((m.gap[0].eval_m(0.0)).abs() < 1e-15);
    assert!((m.gap[0].eval_m(4.0) - 0.010).abs() < 1e-15);
}

#[test]
fn adc_step_is_the_range_over_4096_for_12_bits() {
    let m = models();
    assert_eq!(m.adc.bits, 12);
    assert_eq!(m.adc.step_v(), 20.0 / 4096.0);
    assert_eq!(m.adc.max_code(), 4095);
    let unipolar = AdcRange {
        min_v: 0.0,
        max_v: 5.0,
        bits: 12,
    };
    assert_eq!(unipolar.step_v(), 5.0 / 4096.0);
}

#[test]
fn adc_clips_beyond_its_range_to_the_end_codes() {
    let adc = models().adc;
    assert_eq!(adc.quantize(-25.0), -10.0);
    assert_eq!(adc.quantize(-10.0), -10.0);
    assert_eq!(adc.quantize(10.0), 10.0 - adc.step_v());
    assert_eq!(adc.quantize(25.0), 10.0 - adc.step_v());
}

proptest! {
    #[test]
    fn quantize_is_idempotent_and_within_one_step_below_its_input(v in -10.0f64..10.0) {
        let adc = models().adc;
        let q = adc.quantize(v);
        prop_assert_eq!(adc.quantize(q), q);
        prop_assert!(q <= v && v - q < adc.step_v(), "{} -> {}", v, q);
    }

    #[test]
    fn quantize_is_idempotent_for_any_range_and_resolution(
        min_v in -20.0f64..0.0,
        span in 0.1f64..40.0,
        bits in 2u32..=24,
        t in 0.0f64..1.0,
    ) {
        let adc = AdcRange { min_v, max_v: min_v + span, bits };
        let v = min_v + t * span;
        let q = adc.quantize(v);
        prop_assert_eq!(adc.quantize(q), q, "range [{}, {}] bits {} v {}", min_v, min_v + span, bits, v);
        prop_assert!((v - q).abs() <= adc.step_v() * (1.0 + 1e-9), "{} -> {}", v, q);
    }

    #[test]
    fn linear_sensors_round_trip_volts_through_si(t in 0.0f64..=1.0) {
        for (name, s) in linear_channels(&models()) {
            let v = across(s.band_v, t);
            let si = s.to_si(v);
            prop_assert!(si.is_ok(), "{} refused {} V inside its band", name, v);
            let back = s.to_volts(si.unwrap_or(f64::NAN));
            prop_assert!((back - v).abs() <= 1e-12, "{}: {} V -> {} V", name, v, back);
        }
    }

    #[test]
    fn gap_sensors_round_trip_volts_through_metres(t in 0.0f64..=1.0) {
        for (k, s) in models().gap.iter().enumerate() {
            let v = across(s.band_v, t);
            let gap = s.to_si(v);
            prop_assert!(gap.is_ok(), "gap_{} refused {} V inside its band", k + 1, v);
            let back = s.to_volts(gap.unwrap_or(f64::NAN));
            prop_assert!((back - v).abs() <= 1e-9, "gap_{}: {} V -> {} V", k + 1, v, back);
        }
    }

    #[test]
    fn gap_to_volts_inverts_a_rising_cubic(t in 0.0f64..=1.0) {
        let s = cubic_gap_sensor();
        let v = across(s.band_v, t);
        let back = s.to_volts(s.eval_m(v));
        prop_assert!((back - v).abs() <= 1e-9, "{} V -> {} V", v, back);
    }

    #[test]
    fn gap_to_volts_inverts_a_falling_cubic(t in 0.0f64..=1.0) {
        let mut s = cubic_gap_sensor();
        for c in s.coeffs_m.iter_mut().skip(1) {
            *c = -*c;
        }
        s.coeffs_m[0] = 0.03;
        let v = across(s.band_v, t);
        let back = s.to_volts(s.eval_m(v));
        prop_assert!((back - v).abs() <= 1e-9, "{} V -> {} V", v, back);
    }

    #[test]
    fn current_command_round_trips_inside_its_range(amps in -40.0f64..=40.0) {
        let c = models().current_command[0];
        let v = c.to_volts(amps);
        prop_assert!(v.abs() <= 10.0);
        prop_assert!((c.to_amps(v) - amps).abs() <= 1e-12);
    }
}

#[test]
fn cubic_gap_sensor_is_really_nonlinear() {
    // Guards the test above: a linear curve would not exercise the inversion.
    let s = cubic_gap_sensor();
    let chord = (s.eval_m(10.0) - s.eval_m(0.0)) / 10.0;
    let mid_linear = s.eval_m(0.0) + 5.0 * chord;
    assert!((s.eval_m(5.0) - mid_linear).abs() > 1e-4);
}

#[test]
fn gap_to_volts_clamps_beyond_the_band() {
    let s = cubic_gap_sensor();
    assert!((s.to_volts(1.0) - s.band_v[1]).abs() < 1e-9);
    assert!((s.to_volts(-1.0) - s.band_v[0]).abs() < 1e-9);
}

#[test]
fn rail_readings_are_out_of_band_for_every_sensor_kind() {
    let m = models();
    let rails = [
        10.0,
        -10.0,
        m.adc.quantize(10.0),
        m.adc.quantize(-10.0),
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for v in rails {
        for (name, s) in linear_channels(&m) {
            let e = s.to_si(v).expect_err(&format!("{name} accepted {v} V"));
            assert_eq!(e.volts, v);
        }
        for (k, s) in m.gap.iter().enumerate() {
            let e = s
                .to_si(v)
                .expect_err(&format!("gap_{} accepted {v} V", k + 1));
            assert_eq!(e.volts, v);
        }
    }
    for (name, s) in linear_channels(&m) {
        assert!(s.to_si(f64::NAN).unwrap_err().volts.is_nan(), "{name}");
    }
    for s in &m.gap {
        assert!(s.to_si(f64::NAN).unwrap_err().volts.is_nan());
    }
}

#[test]
fn readings_just_inside_the_rails_are_in_band() {
    let m = models();
    let step = m.adc.step_v();
    // One code above the bottom rail and two below the top one are real readings.
    for (name, s) in linear_channels(&m) {
        assert!(s.to_si(-10.0 + step).is_ok(), "{name}");
        assert!(s.to_si(10.0 - 2.0 * step).is_ok(), "{name}");
    }
    assert!(m.gap[0].to_si(0.0).is_ok());
}

#[test]
fn current_command_clamps_to_plus_minus_10_v() {
    let c = models().current_command[0];
    assert_eq!(c.to_volts(12.33), 12.33 * 10.0 / 40.0);
    assert_eq!(c.to_volts(100.0), 10.0);
    assert_eq!(c.to_volts(-100.0), -10.0);
    assert_eq!(c.to_volts(40.0), 10.0);
}

#[test]
fn non_finite_current_command_is_zero_volts() {
    let c = CurrentCommand {
        volts_per_a: 0.25,
        offset_a: 0.0,
        limit_v: 10.0,
    };
    assert_eq!(c.to_volts(f64::NAN), 0.0);
    assert_eq!(c.to_volts(f64::INFINITY), 0.0);
    assert_eq!(c.to_volts(f64::NEG_INFINITY), 0.0);
}
