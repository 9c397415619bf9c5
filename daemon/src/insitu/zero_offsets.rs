//! Zero offsets at rest: amplifiers disabled, zero commands, the bogie on
//! its skids. Every Hall sensor, accelerometer, lateral laser and current
//! monitor is averaged over [`WINDOW_S`]; its new offset is the one that
//! makes that average read the channel's known rest value:
//!
//! - Hall sensors: 0 T (no coil current; the cores' remanence is neglected).
//! - Current monitors: 0 A (amplifiers disabled, the coils freewheeled to zero).
//! - Accelerometers: 0 m/s^2. They read the gap's acceleration with gravity
//!   removed, as the sensor model (a span centred on zero) and the
//!   estimator take them; at rest that is zero.
//! - Lateral lasers: 0 m. Assumed: the bogie sits centred on its skids,
//!   which is where the lateral guidance's zero is defined.
//!
//! Gains are kept (a single rest point cannot fix a gain). A channel is
//! refused when its scatter over the window exceeds [`NOISE_FACTOR`] times
//! the parameter file's noise for it plus one ADC step (something moves: the
//! bogie, the rail, a loose connector), when its average is outside its
//! valid band, or when the correction exceeds [`MAX_CORRECTION_FRACTION`] of
//! its full scale (not an offset drift: an amplifier on, a wrong sensor).

use maglev_calibration::sensor_cal::{LinearKind, LinearRecord, SensorCalibration};
use maglev_drivers::{Daq, LinearSensor};

use super::bench::{BenchError, RestBench, VoltStats};
use super::report::{ChannelCheck, ProcedureReport};
use super::{Context, Outcome};
use crate::sample::MAGNETS;

/// How long each channel is averaged (s).
pub const WINDOW_S: f64 = 0.5;
/// Settling before the window, after the amplifiers were disabled (s).
pub const SETTLE_S: f64 = 0.05;
/// A window's standard deviation may be this many times the sensor's noise (plus one ADC step).
pub const NOISE_FACTOR: f64 = 3.0;
/// The largest offset correction, as a fraction of the channel's full scale.
pub const MAX_CORRECTION_FRACTION: f64 = 0.05;

pub const NAME: &str = "zero-offsets";
const METHOD: &str = "in-situ zero offset at rest, amplifiers disabled";

/// One linear channel the procedure zeroes.
struct Channel {
    signal: String,
    kind: LinearKind,
    ai: usize,
    model: LinearSensor,
    noise_rms_si: f64,
}

fn channels<D: Daq>(bench: &RestBench<D>, cx: &Context) -> Vec<Channel> {
    let (m, ix, s) = (&bench.models, bench.index(), &cx.params.sensors);
    let mut out = Vec::new();
    let mut add = |kind: LinearKind, n: usize, ai: usize, model: LinearSensor, noise: f64| {
        out.push(Channel {
            signal: format!("{}{}", kind.signal_prefix(), n + 1),
            kind,
            ai,
            model,
            noise_rms_si: noise,
        })
    };
    for i in 0..MAGNETS {
        add(
            LinearKind::Hall,
            i,
            ix.hall[i],
            m.hall[i],
            s.hall_sensor.noise_rms_t,
        );
        add(
            LinearKind::Accelerometer,
            i,
            ix.accel[i],
            m.accel[i],
            s.accelerometer.noise_rms_m_s2,
        );
        add(
            LinearKind::CurrentMonitor,
            i,
            ix.current_monitor[i],
            m.current_monitor[i],
            0.0,
        );
    }
    for j in 0..maglev_drivers::LATERAL_SENSORS {
        add(
            LinearKind::Laser,
            j,
            ix.lateral[j],
            m.lateral[j],
            s.lateral_sensor.noise_rms_m,
        );
    }
    out
}

/// The unit suffix of a kind's SI quantity.
pub(crate) fn unit(kind: LinearKind) -> &'static str {
    match kind {
        LinearKind::Hall => "t",
        LinearKind::Accelerometer => "m_s2",
        LinearKind::Laser => "m",
        LinearKind::CurrentMonitor | LinearKind::CurrentCommand => "a",
    }
}

pub fn run<D: Daq>(
    bench: &mut RestBench<D>,
    cx: &Context,
    cal: &SensorCalibration,
) -> Result<Outcome, BenchError> {
    let off = [0.0; MAGNETS];
    bench.hold(&off, false, bench.scans_in(SETTLE_S), |_| {})?;
    let chans = channels(bench, cx);
    let ai: Vec<usize> = chans.iter().map(|c| c.ai).collect();
    let stats = bench.window(&off, false, bench.scans_in(WINDOW_S), &ai)?;
    let step_v = bench.models.adc.step_v();
    let mut checks = Vec::new();
    let mut records = Vec::new();
    for (c, st) in chans.iter().zip(&stats) {
        let (check, record) = zero(c, st, step_v, cx, cal);
        checks.push(check);
        records.extend(record);
    }
    Ok(Outcome {
        report: ProcedureReport::new(NAME, checks),
        records,
    })
}

/// One channel's check and, when it passes, its re-zeroed record.
fn zero(
    c: &Channel,
    st: &VoltStats,
    step_v: f64,
    cx: &Context,
    cal: &SensorCalibration,
) -> (ChannelCheck, Option<LinearRecord>) {
    let gain = c.model.gain_si_per_v;
    let rest_si = 0.0;
    let reading_si = c.model.offset_si + gain * st.mean_v;
    let new_offset = rest_si - gain * st.mean_v;
    let scatter_si = st.std_v * gain.abs();
    let stability_si = NOISE_FACTOR * c.noise_rms_si + step_v * gain.abs();
    let full_scale_si = gain.abs() * (c.model.band_v[1] - c.model.band_v[0]);
    let max_correction_si = MAX_CORRECTION_FRACTION * full_scale_si;
    let u = unit(c.kind);
    let note = if !(c.model.band_v[0]..=c.model.band_v[1]).contains(&st.mean_v) {
        format!(
            "reads {:.4} V at rest, outside its valid band [{}, {}] V (open wire, or beyond range?)",
            st.mean_v, c.model.band_v[0], c.model.band_v[1]
        )
    } else if scatter_si > stability_si {
        format!(
            "not steady at rest: standard deviation {scatter_si:.3e} {u} over {WINDOW_S} s, limit {stability_si:.3e} {u} \
             ({NOISE_FACTOR} x its noise + one ADC step): is the bogie or the rail moving?"
        )
    } else if (reading_si - rest_si).abs() > max_correction_si {
        format!(
            "reads {reading_si:.4e} {u} at rest: a correction over {:.0} % of its full scale ({max_correction_si:.3e} {u}) \
             is not an offset drift (amplifiers on, the bogie not at rest, another sensor?)",
            MAX_CORRECTION_FRACTION * 100.0
        )
    } else {
        String::new()
    };
    let pass = note.is_empty();
    let record = pass
        .then(|| {
            super::linear_update(cx, cal, &c.signal, c.kind, &c.model, st, METHOD, |r| {
                r.offset_si = new_offset
            })
        })
        .flatten();
    let (pass, note) = match (&record, pass) {
        (None, true) => (
            false,
            format!(
                "the channel map has no serial number for {}: a calibration record needs one",
                c.signal
            ),
        ),
        _ => (pass, note),
    };
    (
        ChannelCheck {
            channel: c.signal.clone(),
            quantity: format!("rest_reading_{u}"),
            measured: reading_si,
            previous: c.model.offset_si,
            new: record.as_ref().map(|r| r.offset_si),
            tolerance: max_correction_si,
            scatter: Some(scatter_si),
            pass,
            note,
        },
        record,
    )
}
