//! The amplifier check at rest, one magnet at a time: the amplifiers share
//! one enable line, so "only this magnet's amplifier" means every amplifier
//! enabled and every other command held at zero. The magnet's command goes
//! through [`LEVELS`] + 1 steady currents from 0 to [`LIFT_OFF_FRACTION`] of
//! its lift-off current at the resting gap (its share of the weight, Eq.
//! 2.20 inverted: the bogie stays on its skids), and at each level above 0
//! a small step up and back down.
//!
//! The amplifier model (Eq. 4.21, the coil Eq. 4.22 with ERRATA.md's
//! back-EMF sign, which vanishes at rest): `V = K_A (I_c - I)`, `L dI/dt = V - R I`,
//! so the steady current is `K_A / (K_A + R)` of the command and the step
//! response a first-order lag with `tau = L(z) / (K_A + R)`.
//!
//! - Gain: the slope of the monitored against the commanded current over the
//!   levels, against `K_A / (K_A + R)`, within [`GAIN_TOLERANCE`].
//! - Time constant: each step's mean time (the area between the response
//!   and its final value over the step: exactly `tau` for a first-order lag,
//!   and unlike the 63 % time it does not depend on the response's shape),
//!   less the measurement chain's own mean delay (the anti-aliasing
//!   Butterworth's group delay at DC, `sum_k sin((2k-1) pi / 2n) / w_c`),
//!   averaged over the steps, against `L(z_rest) / (K_A + R)`, within
//!   [`TIME_CONSTANT_TOLERANCE`]. The steps are kept small enough
//!   ([`STEP_HEADROOM`] of the bus left over the coil's R I) that the
//!   amplifier never saturates at the bus, where the response is a ramp.
//!
//! The levels' (command volts, monitored current) points are fitted
//! (`fit_linear`) into a new `current_command` record per magnet: the
//! command calibrated against the current monitor, which makes the
//! commanded current the steady current the monitor reads. It is only as
//! good as the monitor's own gain.

use maglev_calibration::fit::{fit_linear, FitLimits, SweepPoint};
use maglev_calibration::sensor_cal::{LinearKind, LinearRecord, RecordHeader, SensorCalibration};
use maglev_calibration::{BogieParams, MagnetModel};
use maglev_drivers::Daq;

use super::bench::{BenchError, RestBench, VoltStats};
use super::report::{ChannelCheck, ProcedureReport};
use super::{Context, Outcome};
use crate::sample::MAGNETS;

pub const NAME: &str = "amplifier";
/// The largest test current, as a fraction of the magnet's lift-off current at rest.
pub const LIFT_OFF_FRACTION: f64 = 0.4;
/// Steady levels above zero.
pub const LEVELS: usize = 4;
/// |measured / expected gain - 1| accepted: the current monitor's and the
/// command's gains are each known to about 2 %.
pub const GAIN_TOLERANCE: f64 = 0.05;
/// |measured / expected time constant - 1| accepted.
pub const TIME_CONSTANT_TOLERANCE: f64 = 0.25;
/// The fraction of the bus voltage (less R I) a step may ask of the amplifier.
pub const STEP_HEADROOM: f64 = 0.5;
/// Ramps between levels go at this fraction of the coil's slew limit (bus / L).
const RAMP_FRACTION: f64 = 0.25;
const SETTLE_S: f64 = 0.02;
const AVERAGE_S: f64 = 0.02;
/// Each step is recorded this long (about ten time constants).
const STEP_RECORD_S: f64 = 0.008;
const METHOD_PREFIX: &str = "in-situ amplifier steps at rest against";

/// One magnet's lift-off current at the resting gap (A): its share of the
/// weight through Eq. 2.20 inverted at y = 0.
pub fn lift_off_current_a(p: &BogieParams) -> f64 {
    let share_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / p.magnet.count as f64;
    MagnetModel::new(&p.magnet).equilibrium_current_a(share_n, p.gap.resting_m)
}

/// The largest current the in-situ procedures command (A).
pub fn test_current_a(p: &BogieParams) -> f64 {
    LIFT_OFF_FRACTION * lift_off_current_a(p)
}

/// How fast the procedures move a command between levels (A/s): a
/// fraction of the coil's slew limit at rest (bus / L(z_rest)), so the
/// amplifier follows without saturating.
pub fn ramp_rate_a_per_s(p: &BogieParams) -> f64 {
    let l = MagnetModel::new(&p.magnet).inductance_h(p.gap.resting_m, 0.0);
    RAMP_FRACTION * p.amplifier.bus_voltage_v / l
}

/// The steady current over the command, `K_A / (K_A + R)` (Eq. 4.21-4.22).
pub fn expected_gain(p: &BogieParams) -> f64 {
    let k = p.amplifier.gain_v_per_a;
    k / (k + p.magnet.coil_resistance_ohm)
}

/// The current loop's time constant at the resting gap, `L(z) / (K_A + R)` (s).
pub fn expected_time_constant_s(p: &BogieParams) -> f64 {
    let l = MagnetModel::new(&p.magnet).inductance_h(p.gap.resting_m, 0.0);
    l / (p.amplifier.gain_v_per_a + p.magnet.coil_resistance_ohm)
}

/// The anti-aliasing Butterworth's group delay at DC (s): the sum over its
/// poles of Re(-p) / |p|^2, `sum_k sin((2k-1) pi / 2n) / w_c`.
pub fn anti_alias_delay_s(p: &BogieParams) -> f64 {
    let f = &p.sensors.anti_alias_filter;
    let n = f.order as f64;
    let wc = 2.0 * std::f64::consts::PI * f.cutoff_hz;
    (1..=f.order)
        .map(|k| ((2 * k - 1) as f64 * std::f64::consts::PI / (2.0 * n)).sin())
        .sum::<f64>()
        / wc
}

/// The mean time of one recorded step (s): the trapezoid area of
/// `(final - y) / (final - initial)`, sample k at k periods after the write.
fn mean_time_s(samples_a: &[f64], initial_a: f64, period_s: f64) -> f64 {
    let tail = &samples_a[samples_a.len() * 3 / 4..];
    let final_a = tail.iter().sum::<f64>() / tail.len() as f64;
    let step = final_a - initial_a;
    let e: Vec<f64> = samples_a.iter().map(|y| (final_a - y) / step).collect();
    let last = e.len() - 1;
    period_s * (0.5 * (e[0] + e[last]) + e[1..last].iter().sum::<f64>())
}

/// What one magnet's steps measured.
struct MagnetSteps {
    /// (command volts, mean monitored current A) per level.
    points: Vec<SweepPoint>,
    commanded_a: Vec<f64>,
    mean_times_s: Vec<f64>,
    monitor_scatter_a: f64,
}

fn measure<D: Daq>(
    bench: &mut RestBench<D>,
    i: usize,
    p: &BogieParams,
) -> Result<MagnetSteps, BenchError> {
    let top_a = test_current_a(p);
    let r = p.magnet.coil_resistance_ohm;
    let bus = p.amplifier.bus_voltage_v;
    // The step asks K_A * step of the amplifier on top of the coil's R I.
    let step_a = STEP_HEADROOM * (bus - r * top_a) / p.amplifier.gain_v_per_a;
    let ramp = ramp_rate_a_per_s(p);
    let monitor = bench.index().current_monitor[i];
    let to_amps =
        |bench: &RestBench<D>, v: f64| bench.models.current_monitor[i].to_si(v).unwrap_or(f64::NAN);
    let mut cmd = [0.0; MAGNETS];
    bench.hold(&cmd, true, bench.scans_in(SETTLE_S), |_| {})?;
    let mut out = MagnetSteps {
        points: Vec::new(),
        commanded_a: Vec::new(),
        mean_times_s: Vec::new(),
        monitor_scatter_a: 0.0,
    };
    let mut level_a = 0.0;
    for k in 0..=LEVELS {
        let target = top_a * k as f64 / LEVELS as f64;
        bench.ramp(i, level_a, target, ramp)?;
        level_a = target;
        cmd[i] = target;
        bench.hold(&cmd, true, bench.scans_in(SETTLE_S), |_| {})?;
        let st = bench.window(&cmd, true, bench.scans_in(AVERAGE_S), &[monitor])?[0];
        let gain = bench.models.current_monitor[i].gain_si_per_v.abs();
        out.monitor_scatter_a = out.monitor_scatter_a.max(st.std_v * gain);
        let level_mon_a = to_amps(bench, st.mean_v);
        out.points.push(SweepPoint {
            volts: bench.models.current_command[i].to_volts(target),
            reference_si: level_mon_a,
        });
        out.commanded_a.push(target);
        if k == 0 {
            continue;
        }
        // Up by step_a and back: each recorded from the write on.
        let mut initial_a = level_mon_a;
        for to in [target + step_a, target] {
            cmd[i] = to;
            let mut rec = Vec::with_capacity(bench.scans_in(STEP_RECORD_S));
            bench.hold(&cmd, true, bench.scans_in(STEP_RECORD_S), |s| {
                rec.push(s.ai_v[monitor])
            })?;
            let rec_a: Vec<f64> = rec.iter().map(|v| to_amps(bench, *v)).collect();
            out.mean_times_s
                .push(mean_time_s(&rec_a, initial_a, bench.period_s));
            initial_a = VoltStats::of(&rec_a[rec_a.len() * 3 / 4..]).mean_v;
        }
    }
    bench.ramp(i, level_a, 0.0, ramp)?;
    Ok(out)
}

pub fn run<D: Daq>(
    bench: &mut RestBench<D>,
    cx: &Context,
    cal: &SensorCalibration,
) -> Result<Outcome, BenchError> {
    let p = cx.params;
    let (gain_expected, tau_expected) = (expected_gain(p), expected_time_constant_s(p));
    let delay_s = anti_alias_delay_s(p);
    let mut checks = Vec::new();
    let mut records = Vec::new();
    for i in 0..MAGNETS {
        let m = measure(bench, i, p)?;
        let n = m.points.len() - 1;
        let gain = (m.points[n].reference_si - m.points[0].reference_si)
            / (m.commanded_a[n] - m.commanded_a[0]);
        let gain_ok = (gain / gain_expected - 1.0).abs() <= GAIN_TOLERANCE;
        let tau = m.mean_times_s.iter().sum::<f64>() / m.mean_times_s.len() as f64 - delay_s;
        let tau_ok = gain_ok && (tau / tau_expected - 1.0).abs() <= TIME_CONSTANT_TOLERANCE;
        let magnet = format!("magnet_{}", i + 1);
        let gain_note = if gain_ok {
            String::new()
        } else {
            format!(
                "magnet {}: the monitored current is {gain:.3} of the command, expected {gain_expected:.3} \
                 +/- {:.0} % (a dead amplifier, an open coil, a wrong command or monitor gain?)",
                i + 1,
                GAIN_TOLERANCE * 100.0
            )
        };
        let tau_note = if tau_ok {
            String::new()
        } else if !gain_ok {
            "not measured: the gain is already off".to_string()
        } else {
            format!(
                "magnet {}: the current loop's time constant is {:.3} ms, expected {:.3} ms +/- {:.0} % \
                 (the coil's inductance or the amplifier's gain K_A is not the model's)",
                i + 1,
                tau * 1e3,
                tau_expected * 1e3,
                TIME_CONSTANT_TOLERANCE * 100.0
            )
        };
        let mut record = None;
        let mut gain_note = gain_note;
        if gain_ok && tau_ok {
            match command_record(cx, cal, i, &m) {
                Ok(r) => record = Some(r),
                Err(why) => gain_note = format!("magnet {}: {why}", i + 1),
            }
        }
        let previous_a_per_v = 1.0 / bench.models.current_command[i].volts_per_a;
        checks.push(ChannelCheck {
            channel: magnet.clone(),
            quantity: "current_gain".into(),
            measured: gain,
            previous: gain_expected,
            new: None,
            tolerance: GAIN_TOLERANCE * gain_expected,
            scatter: Some(m.monitor_scatter_a),
            pass: gain_note.is_empty(),
            note: gain_note,
        });
        checks.push(ChannelCheck {
            channel: magnet.clone(),
            quantity: "time_constant_s".into(),
            measured: tau,
            previous: tau_expected,
            new: None,
            tolerance: TIME_CONSTANT_TOLERANCE * tau_expected,
            scatter: None,
            pass: tau_ok,
            note: tau_note,
        });
        if let Some(r) = &record {
            checks.push(ChannelCheck {
                channel: r.signal.clone(),
                quantity: "command_gain_a_per_v".into(),
                measured: r.gain_si_per_v,
                previous: previous_a_per_v,
                new: Some(r.gain_si_per_v),
                tolerance: GAIN_TOLERANCE * previous_a_per_v,
                scatter: None,
                pass: true,
                note: String::new(),
            });
        }
        records.extend(record);
    }
    Ok(Outcome {
        report: ProcedureReport::new(NAME, checks),
        records,
    })
}

/// The `current_command_N` record fitted from the levels.
fn command_record(
    cx: &Context,
    cal: &SensorCalibration,
    i: usize,
    m: &MagnetSteps,
) -> Result<LinearRecord, String> {
    let signal = format!("{}{}", LinearKind::CurrentCommand.signal_prefix(), i + 1);
    let serial = cx.serial(&signal).ok_or_else(|| {
        format!("the channel map has no serial number for {signal}: a calibration record needs one")
    })?;
    let full_scale_a = m.commanded_a.last().copied().unwrap_or(0.0);
    let fit = fit_linear(
        &m.points,
        &FitLimits {
            max_order: 1,
            min_points: 3,
            residual_max_si: cal.limits.linear_residual_max_fraction * full_scale_a,
        },
    )
    .map_err(|e| format!("the command's calibration cannot be fitted: {e}"))?;
    Ok(LinearRecord::from_fit(
        RecordHeader {
            signal,
            serial,
            date: cx.date.clone(),
            method: format!(
                "{METHOD_PREFIX} current_monitor_{} (maglevd calibrate)",
                i + 1
            ),
        },
        LinearKind::CurrentCommand,
        &fit,
    ))
}
