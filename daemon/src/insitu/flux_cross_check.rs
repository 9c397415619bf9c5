//! The flux cross-check of the gap sensors, one magnet at a time at rest:
//! with a steady current of [`super::amplifier::LIFT_OFF_FRACTION`] of the
//! lift-off current (every other command at zero), the gap implied by the
//! Hall sensor's flux density and the monitored current (Eq. 2.55 inverted,
//! `MagnetModel::gap_from_flux_m`) against the eddy-current sensor's
//! reading. A disagreement over [`TOLERANCE_M`] is refused, naming the
//! sensor. It measures and writes nothing.
//!
//! The tolerance is set by what zero-offsets leaves uncalibrated: the Hall
//! sensor's and the monitor's gains (about 2 % each) scale the flux gap by
//! up to 4 %, 0.76 mm at 19 mm; a gap sensor off by more than 1 mm is
//! caught. Run it after zero-offsets (as `all` does): an uncorrected Hall
//! offset of 5 mT is another 3 % at the test current's 0.18 T.

use maglev_calibration::sensor_cal::SensorCalibration;
use maglev_calibration::MagnetModel;
use maglev_drivers::Daq;

use super::amplifier::{ramp_rate_a_per_s, test_current_a};
use super::bench::{BenchError, RestBench};
use super::report::{ChannelCheck, ProcedureReport};
use super::{Context, Outcome};
use crate::sample::MAGNETS;

pub const NAME: &str = "flux-cross-check";
/// The largest |gap reading - flux gap| accepted (m).
pub const TOLERANCE_M: f64 = 1.0e-3;
const SETTLE_S: f64 = 0.05;
const WINDOW_S: f64 = 0.1;

pub fn run<D: Daq>(
    bench: &mut RestBench<D>,
    cx: &Context,
    _cal: &SensorCalibration,
) -> Result<Outcome, BenchError> {
    let current_a = test_current_a(cx.params);
    let magnet = MagnetModel::new(&cx.params.magnet);
    let ramp = ramp_rate_a_per_s(cx.params);
    let mut checks = Vec::new();
    for i in 0..MAGNETS {
        let mut cmd = [0.0; MAGNETS];
        bench.hold(&cmd, true, bench.scans_in(SETTLE_S), |_| {})?;
        bench.ramp(i, 0.0, current_a, ramp)?;
        cmd[i] = current_a;
        bench.hold(&cmd, true, bench.scans_in(SETTLE_S), |_| {})?;
        let ix = bench.index();
        let ai = [ix.hall[i], ix.current_monitor[i], ix.gap[i]];
        let st = bench.window(&cmd, true, bench.scans_in(WINDOW_S), &ai)?;
        bench.ramp(i, current_a, 0.0, ramp)?;
        let m = &bench.models;
        let b = m.hall[i].to_si(st[0].mean_v);
        let current = m.current_monitor[i].to_si(st[1].mean_v);
        let gap = m.gap[i].to_si(st[2].mean_v);
        let flux_gap = match (b, current) {
            (Ok(b), Ok(c)) => magnet.gap_from_flux_m(b, c),
            _ => None,
        };
        let (measured, expected, note) = match (gap, flux_gap) {
            (Err(e), _) => (
                f64::NAN,
                flux_gap.unwrap_or(f64::NAN),
                format!("gap sensor {} reads {:.4} V, outside its valid range", i + 1, e.volts),
            ),
            (Ok(g), None) => (
                g,
                f64::NAN,
                format!(
                    "magnet {}: no positive gap fits B = {:.4} T at I = {:.3} A (Eq. 2.55): \
                     check the Hall sensor and the current monitor",
                    i + 1,
                    b.unwrap_or(f64::NAN),
                    current.unwrap_or(f64::NAN)
                ),
            ),
            (Ok(g), Some(z)) if (g - z).abs() > TOLERANCE_M => (
                g,
                z,
                format!(
                    "gap sensor {} reads {:.3} mm, the flux gives {:.3} mm ({:+.3} mm, tolerance {:.1} mm): \
                     the gap sensor (or hall_{} / current_monitor_{}) is off",
                    i + 1,
                    g * 1e3,
                    z * 1e3,
                    (g - z) * 1e3,
                    TOLERANCE_M * 1e3,
                    i + 1,
                    i + 1
                ),
            ),
            (Ok(g), Some(z)) => (g, z, String::new()),
        };
        checks.push(ChannelCheck {
            channel: format!("gap_{}", i + 1),
            quantity: "gap_vs_flux_gap_m".into(),
            measured,
            previous: expected,
            new: None,
            tolerance: TOLERANCE_M,
            scatter: None,
            pass: note.is_empty(),
            note,
        });
    }
    Ok(Outcome {
        report: ProcedureReport::new(NAME, checks),
        records: Vec::new(),
    })
}
