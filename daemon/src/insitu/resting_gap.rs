//! The resting-gap check: amplifiers disabled, the bogie on its skids, each
//! gap sensor's reading (with the present calibration) against the gap the
//! skids hold: `gap.resting_m` plus the skid's static compression under its
//! share of the weight (`contact.skid_stiffness_n_per_m`; 18.5 um on the ODU
//! bogie). A sensor more than [`TOLERANCE_M`] off is refused.
//!
//! It measures and writes nothing. A single point could only shift a gap
//! polynomial by a constant, and the reference here is the skids' height,
//! known to about 0.05 mm (19.05 mm by the dissertation, 19 mm in the
//! parameter file, plus skid wear): writing a shift from it would replace a
//! gauge-block sweep's few micrometres with the skids' tenths. A sensor that
//! fails here needs a new sweep (`maglev-cal fit`), not a patch.

use maglev_calibration::sensor_cal::SensorCalibration;
use maglev_drivers::Daq;

use super::bench::{BenchError, RestBench};
use super::report::{ChannelCheck, ProcedureReport};
use super::{Context, Outcome};
use crate::sample::MAGNETS;

pub const NAME: &str = "resting-gap";
/// How far a gap reading may be from the resting gap (m): four times the
/// skids' own uncertainty, 2 % of the 10 mm operating gap.
pub const TOLERANCE_M: f64 = 0.2e-3;
/// How long each sensor is averaged (s).
pub const WINDOW_S: f64 = 0.2;
const SETTLE_S: f64 = 0.05;
/// The scatter a reading may have, as a multiple of the sensor's noise (plus one ADC step).
const NOISE_FACTOR: f64 = super::zero_offsets::NOISE_FACTOR;

/// The gap the skids hold at rest (m).
pub fn expected_resting_gap_m(cx: &Context) -> f64 {
    let p = cx.params;
    let share_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / p.magnet.count as f64;
    p.gap.resting_m + share_n / p.contact.skid_stiffness_n_per_m
}

pub fn run<D: Daq>(
    bench: &mut RestBench<D>,
    cx: &Context,
    _cal: &SensorCalibration,
) -> Result<Outcome, BenchError> {
    let off = [0.0; MAGNETS];
    bench.hold(&off, false, bench.scans_in(SETTLE_S), |_| {})?;
    let ai: Vec<usize> = bench.index().gap.to_vec();
    let stats = bench.window(&off, false, bench.scans_in(WINDOW_S), &ai)?;
    let expected_m = expected_resting_gap_m(cx);
    let step_v = bench.models.adc.step_v();
    let noise_m = cx.params.sensors.gap_sensor.noise_rms_m;
    let checks = stats
        .iter()
        .enumerate()
        .map(|(i, st)| {
            let model = &bench.models.gap[i];
            let h = 1e-3;
            let slope_m_per_v =
                ((model.eval_m(st.mean_v + h) - model.eval_m(st.mean_v - h)) / (2.0 * h)).abs();
            let scatter_m = st.std_v * slope_m_per_v;
            let stability_m = NOISE_FACTOR * noise_m + step_v * slope_m_per_v;
            let (reading_m, note) = match model.to_si(st.mean_v) {
                Err(e) => (
                    f64::NAN,
                    format!(
                        "reads {:.4} V at rest, outside its calibration's valid range [{}, {}] V",
                        e.volts, model.band_v[0], model.band_v[1]
                    ),
                ),
                Ok(g) if scatter_m > stability_m => (
                    g,
                    format!(
                        "not steady at rest: standard deviation {:.1} um, limit {:.1} um: is the bogie moving?",
                        scatter_m * 1e6,
                        stability_m * 1e6
                    ),
                ),
                Ok(g) if (g - expected_m).abs() > TOLERANCE_M => (
                    g,
                    format!(
                        "reads {:.3} mm on the skids, {:+.3} mm off the resting gap {:.3} mm (tolerance {:.3} mm): \
                         the sensor or its mount moved since its sweep; sweep it again",
                        g * 1e3,
                        (g - expected_m) * 1e3,
                        expected_m * 1e3,
                        TOLERANCE_M * 1e3
                    ),
                ),
                Ok(g) => (g, String::new()),
            };
            ChannelCheck {
                channel: format!("gap_{}", i + 1),
                quantity: "rest_gap_m".into(),
                measured: reading_m,
                previous: expected_m,
                new: None,
                tolerance: TOLERANCE_M,
                scatter: Some(scatter_m),
                pass: note.is_empty(),
                note,
            }
        })
        .collect();
    Ok(Outcome {
        report: ProcedureReport::new(NAME, checks),
        records: Vec::new(),
    })
}
