//! The real-time loop (DESIGN.md, "The data path of one tick"): read,
//! convert, estimate, procedure, control, interlocks, amplifier model,
//! write, publish. It runs on its own thread and owns its data. Inside the
//! loop nothing allocates, no lock is shared, nothing is logged through
//! `tracing`, and no I/O happens but the DAQ's. Commands come in and
//! samples and events leave through bounded SPSC rings (`rtrb`).
//!
//! Timing: in lockstep (simulated, virtual time) the loop never sleeps and
//! waits for the logger when a ring is full, so the log is complete. Paced,
//! it sleeps to absolute deadlines (`clock_nanosleep`, CLOCK_MONOTONIC,
//! TIMER_ABSTIME); a full ring then drops and counts, never waits.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use maglev_calibration::{BogieParams, MagnetModel};
use maglev_controllers::{Controller, Geometry, Loss, Measurements, Mode, Setpoints};
use maglev_drivers::{Daq, InputScan, OutputFrame, SensorModels, SignalIndex};
use rtrb::{Consumer, Producer};

use crate::config::RealtimeConfig;
use crate::histogram::Histogram;
use crate::interlock::{CoilThermal, Debounce, Fault, Interlocks, Reaction};
use crate::procedure::{ProcedureFile, StageKind, TestInput};
use crate::profile::Ramp;
use crate::sample::{Condition, Event, EventKind, FailReason, Sample, LATERALS, MAGNETS};

/// What other threads may ask of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Abort the procedure: a controlled landing, then disarm.
    Abort,
    /// The software e-stop: safe-off at once, as the button.
    EStop,
    /// The operator's acknowledgement: a reset edge for the interlock latch,
    /// accepted only with every condition clear.
    Acknowledge,
    /// The operator's gap command for the hold (`set_gap`): `gap_m` for
    /// `magnet` (1..=6; 0: every magnet), reached along a rate-limited
    /// [`Ramp`]. Ignored outside the hold and outside [`Plan::set_gap_range`].
    SetGap { magnet: u8, gap_m: f64 },
}

/// The fastest an operator's gap change moves the setpoint (m/s): the
/// ramp's peak rate, well below the lift's (9.8 mm/s in the shipped files).
pub const SET_GAP_RATE_M_S: f64 = 0.002;

/// The interlock table compiled for the loop (config + parameter file),
/// plain `Copy` data: limits in SI, debounces in ticks, reactions by fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InterlockLimits {
    pub reactions: [Reaction; Fault::SLOTS],
    pub debounce_ticks: [u32; Fault::SLOTS],
    pub min_safe_m: f64,
    pub max_safe_m: f64,
    pub lateral_max_m: f64,
    pub peak_current_a: f64,
    /// The RMS current the I^2 t model may settle at (`coil_thermal`).
    pub continuous_current_a: f64,
    pub thermal_time_constant_s: f64,
    /// `flux_over_limit`: the largest |B| a Hall sensor may read (T).
    pub flux_max_t: f64,
    /// `gap_flux_disagree`: the largest |gap reading - gap from B and I| (m),
    /// judged only at a monitored current of at least `gap_flux_min_current_a`.
    pub gap_flux_disagree_m: f64,
    pub gap_flux_min_current_a: f64,
    /// `gap_mode_residual`: the largest |gap reading - the gap the other
    /// gaps' modes predict| (m), judged while every active magnet carries at
    /// least `gap_flux_min_current_a` ([`GapModeResidual`]).
    pub gap_mode_residual_m: f64,
    /// The magnets' laws, for the gap implied by B and I (Eq. 2.55).
    pub magnet: MagnetModel,
    /// `wakeup_latency`: the latest a tick may wake after its deadline (ns).
    pub wakeup_latency_ns: u64,
    pub disagree_a: f64,
    /// The largest current the amplifier can be commanded (the DAQ's +-10 V).
    pub command_full_scale_a: f64,
    pub stuck_ticks: u32,
    /// The current loop's model (Eq. 4.21-4.22 without back-EMF): K_A, bus, R,
    /// and the coil's inductance at the largest and the smallest gap it can
    /// have (L ~ 1/z, Eq. 2.9): a healthy coil's current stays between the
    /// fast and the slow model's.
    pub amplifier_gain_v_per_a: f64,
    pub bus_voltage_v: f64,
    pub coil_resistance_ohm: f64,
    pub inductance_fast_h: f64,
    pub inductance_slow_h: f64,
    /// The longest the loop may go without a control update (a tick whose
    /// scan was read and whose outputs were written) before `daq_error`
    /// trips: `interlocks.control_free_fraction` of the heave pole's
    /// e-folding time ([`heave_e_folding_s`], SAFETY.md).
    pub control_free_budget_ns: u64,
    /// `unlandable_loss`: the least share of the weight, as a fraction of
    /// an even one, each magnet left after a loss must carry.
    pub min_share_of_even: f64,
}

/// The open-loop heave pole's e-folding time at the operating gap (s):
/// `sqrt(m_i / k_i)` for a magnet carrying an even share `m_i` of the
/// bogie at `gap.nominal_m`, with `k_i = -dF/dz` its negative spring
/// (Eq. 2.12, `MagnetModel::lift_gradients`) at the equilibrium current.
/// For an ideal magnet (F ~ (I/z)^2) this is `sqrt(z0 / 2g)`: 22.6 ms at
/// 10 mm; the fringing term of Eq. 2.20 makes it 23.2 ms.
pub fn heave_e_folding_s(params: &BogieParams, magnets: usize) -> f64 {
    let model = MagnetModel::new(&params.magnet);
    let share_kg = params.vehicle.mass_kg / magnets.max(1) as f64;
    let z0 = params.gap.nominal_m;
    let current_a = model.equilibrium_current_a(share_kg * params.vehicle.gravity_m_s2, z0);
    let spring_n_per_m = -model.lift_gradients(current_a, z0, 0.0).dforce_dgap_n_per_m;
    (share_kg / spring_n_per_m).sqrt()
}

impl InterlockLimits {
    /// `magnets`: how many the configuration drives (the heave pole's share).
    pub fn new(
        c: &crate::config::InterlocksConfig,
        params: &BogieParams,
        magnets: usize,
        dt_s: f64,
    ) -> Self {
        let mut reactions = Interlocks::default().reactions;
        let mut debounce_ticks = [0u32; Fault::SLOTS];
        for (f, spec) in c.entries() {
            reactions[f as usize] = spec.reaction;
            debounce_ticks[f as usize] = (spec.debounce_s / dt_s).round() as u32;
        }
        let or = |v: Option<f64>, d: f64| v.unwrap_or(d);
        Self {
            reactions,
            debounce_ticks,
            min_safe_m: or(c.gap_below_min_safe.limit, params.gap.min_safe_m),
            max_safe_m: or(c.gap_above_max_safe.limit, params.gap.max_safe_m),
            lateral_max_m: or(c.lateral_limit.limit, 0.005),
            peak_current_a: or(c.coil_over_current.limit, params.magnet.max_peak_current_a),
            continuous_current_a: or(c.coil_thermal.limit, params.magnet.max_continuous_current_a),
            thermal_time_constant_s: c.coil_thermal_time_constant_s,
            flux_max_t: or(
                c.flux_over_limit.limit,
                params.magnet.saturation_flux_density_t,
            ),
            gap_flux_disagree_m: or(c.gap_flux_disagree.limit, 0.002),
            gap_flux_min_current_a: c.gap_flux_min_current_a,
            gap_mode_residual_m: or(c.gap_mode_residual.limit, 0.001),
            magnet: MagnetModel::new(&params.magnet),
            wakeup_latency_ns: (or(c.wakeup_latency.limit, 0.002) * 1e9).round() as u64,
            disagree_a: or(c.current_disagree.limit, 4.0),
            command_full_scale_a: params.amplifier.command_full_scale_a,
            stuck_ticks: (or(c.sensor_stuck.limit, 0.05) / dt_s).round().max(2.0) as u32,
            amplifier_gain_v_per_a: params.amplifier.gain_v_per_a,
            bus_voltage_v: params.amplifier.bus_voltage_v,
            coil_resistance_ohm: params.magnet.coil_resistance_ohm,
            inductance_fast_h: params.magnet.coil_inductance_h * params.gap.nominal_m
                / params.gap.resting_m,
            inductance_slow_h: params.magnet.coil_inductance_h * params.gap.nominal_m
                / params.gap.min_safe_m,
            min_share_of_even: or(
                c.unlandable_loss.limit,
                maglev_controllers::geometry::MIN_SHARE_OF_EVEN,
            ),
            control_free_budget_ns: (c.control_free_fraction
                * heave_e_folding_s(params, magnets)
                * 1e9)
                .round() as u64,
        }
    }

    /// The gap reading minus the gap the flux density implies at this
    /// current (Eq. 2.55 inverted, `MagnetModel::gap_from_flux_m`), judged
    /// only at `gap_flux_min_current_a` or more (None below). No positive
    /// gap explains a B at or below the fringing term: the estimate is then
    /// taken as infinitely far.
    #[inline]
    pub fn flux_gap_error_m(&self, gap_m: f64, flux_density_t: f64, current_a: f64) -> Option<f64> {
        (current_a.abs() >= self.gap_flux_min_current_a).then(|| {
            let from_flux = self
                .magnet
                .gap_from_flux_m(flux_density_t.abs(), current_a.abs())
                .unwrap_or(f64::INFINITY);
            gap_m - from_flux
        })
    }

    /// One tick of the current loop's model: the current an amplifier
    /// given `command_a` should reach from `current_a` (first order with
    /// the pole (K_A + R) / L, the output clamped at the bus).
    #[inline]
    pub fn expected_current(
        &self,
        current_a: f64,
        command_a: f64,
        inductance_h: f64,
        dt_s: f64,
    ) -> f64 {
        let v = (self.amplifier_gain_v_per_a * (command_a - current_a))
            .clamp(-self.bus_voltage_v, self.bus_voltage_v);
        let next = current_a + (v - self.coil_resistance_ohm * current_a) / inductance_h * dt_s;
        // Explicit Euler must not step past the command (the pole is fast).
        if (next - command_a).signum() != (current_a - command_a).signum() {
            command_a
        } else {
            next
        }
    }
}

/// Each coil's current as the current loop's model expects it from the
/// commands the amplifier was given, with the coil's inductance at its
/// smallest and its largest ([`InterlockLimits::expected_current`]): a
/// healthy monitor stays between the two, slew at the bus included.
#[derive(Debug, Clone, Copy, Default)]
struct CurrentModel {
    fast_a: [f64; MAGNETS],
    slow_a: [f64; MAGNETS],
}

impl CurrentModel {
    /// One tick of magnet `i`'s models under `command_a` (clamped to what
    /// the amplifier can be commanded); returns that command.
    #[inline]
    fn advance(&mut self, i: usize, command_a: f64, limits: &InterlockLimits, dt: f64) -> f64 {
        let want = command_a.clamp(-limits.command_full_scale_a, limits.command_full_scale_a);
        let (fast_h, slow_h) = (limits.inductance_fast_h, limits.inductance_slow_h);
        self.fast_a[i] = limits.expected_current(self.fast_a[i], want, fast_h, dt);
        self.slow_a[i] = limits.expected_current(self.slow_a[i], want, slow_h, dt);
        want
    }

    /// The band a healthy monitor of magnet `i` stays in, `margin_a` wider.
    #[inline]
    fn band(&self, i: usize, margin_a: f64) -> (f64, f64) {
        let (f, s) = (self.fast_a[i], self.slow_a[i]);
        (f.min(s) - margin_a, f.max(s) + margin_a)
    }

    /// Both models at the measured current (the amplifiers disabled).
    #[inline]
    fn settle(&mut self, i: usize, current_a: f64) {
        self.fast_a[i] = current_a;
        self.slow_a[i] = current_a;
    }
}

/// How the loop keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// Virtual time: one tick per DAQ scan, no sleeping (simulated backend).
    Lockstep,
    /// Absolute deadlines on CLOCK_MONOTONIC.
    Paced,
}

/// Monotonic time in nanoseconds (CLOCK_MONOTONIC, the clock the deadlines use).
#[inline]
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns`.
fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

/// Applies the real-time options to the calling thread. Returns one
/// warning per option the OS refused (the caller logs them; the run goes on).
pub fn apply_realtime(rt: &RealtimeConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    if rt.mlockall {
        // SAFETY: plain syscall with flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc != 0 {
            warnings.push(format!(
                "mlockall refused ({}): pages may be swapped out; raise RLIMIT_MEMLOCK or grant CAP_IPC_LOCK",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(prio) = rt.sched_fifo_priority {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: pthread_self is the calling thread; param is valid.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc != 0 {
            warnings.push(format!(
                "SCHED_FIFO priority {prio} refused ({}): the loop runs with normal scheduling; grant CAP_SYS_NICE or an rtprio limit",
                std::io::Error::from_raw_os_error(rc)
            ));
        }
    }
    if let Some(cpu) = rt.cpu {
        if let Err(e) = crate::affinity::pin_current_thread(cpu) {
            warnings.push(format!(
                "pinning the loop to CPU {cpu} refused ({e}): it may migrate between CPUs"
            ));
        }
    }
    warnings
}

/// The modal estimator: heave, roll, pitch, twist from the active gaps and
/// lateral, yaw from the two lasers, by the least-squares inverse of the
/// geometry's sensitivities (T1 of Eq. 4.26 over all six modes), with
/// filtered rates. Built once; `update` is a fixed 6 x 8 product. It also
/// carries each gap's residual against the gap modes ([`GapModeResidual`]).
#[derive(Debug, Clone)]
pub struct Estimator {
    t1: [[f64; MAGNETS + LATERALS]; 6],
    pub residual: GapModeResidual,
    inputs: [f64; MAGNETS + LATERALS],
    pub modes: [f64; 6],
    pub rates: [f64; 6],
    alpha: f64,
    dt: f64,
    started: bool,
}

impl Estimator {
    /// `rate_cutoff_hz`: the first-order low-pass on the differenced modes.
    pub fn new(geometry: &Geometry, dt: f64, rate_cutoff_hz: f64) -> Result<Self, String> {
        let obs = geometry.observation(&Mode::ALL);
        let pinv = obs
            .pseudo_inverse(1e-12)
            .map_err(|e| format!("the modal estimator's T1 cannot be formed: {e}"))?;
        let mut t1 = [[0.0; MAGNETS + LATERALS]; 6];
        let active: Vec<usize> = geometry.active_indices().collect();
        for (r, row) in t1.iter_mut().enumerate() {
            for (k, &i) in active.iter().enumerate() {
                row[i] = pinv[(r, k)];
            }
            for l in 0..LATERALS {
                row[MAGNETS + l] = pinv[(r, active.len() + l)];
            }
        }
        Ok(Self {
            t1,
            residual: GapModeResidual::new(geometry)?,
            inputs: [0.0; MAGNETS + LATERALS],
            modes: [0.0; 6],
            rates: [0.0; 6],
            alpha: 1.0 - (-2.0 * std::f64::consts::PI * rate_cutoff_hz * dt).exp(),
            dt,
            started: false,
        })
    }

    #[inline]
    pub fn update(&mut self, m: &Measurements) {
        for i in 0..MAGNETS {
            if m.gap_valid[i] && m.gap_m[i].is_finite() {
                self.inputs[i] = m.gap_m[i];
            }
        }
        for l in 0..LATERALS {
            if m.lateral_valid[l] && m.lateral_m[l].is_finite() {
                self.inputs[MAGNETS + l] = m.lateral_m[l];
            }
        }
        for r in 0..6 {
            let mut v = 0.0;
            for k in 0..MAGNETS + LATERALS {
                v += self.t1[r][k] * self.inputs[k];
            }
            if self.started {
                let d = (v - self.modes[r]) / self.dt;
                self.rates[r] += self.alpha * (d - self.rates[r]);
            }
            self.modes[r] = v;
        }
        self.started = true;
    }
}

/// `gap_mode_residual` (issue 5): each active gap against the gap the other
/// active gaps predict through the gap modes, the modes with a gap
/// sensitivity (heave, roll, pitch, twist; `Geometry::gap_sensitivity`).
///
/// With `A` the active gaps' sensitivities to those modes and `H = A A^+`
/// the least-squares fit's hat matrix, the fit's residual is `e = (I - H) g`
/// and the leave-one-out residual of magnet i (the modes fitted to the
/// other gaps, gap i predicted from them) is `r_i = e_i / (1 - h_ii)`
/// (Sherman-Morrison on the normal equations: the PRESS residual). So
/// `r_i = sum_k w_ik g_k` with the fixed row `w_ik = (delta_ik - h_ik) /
/// (1 - h_ii)`, built here once; the loop does a six-term dot product. A
/// rigid displacement `g = A q` gives `r = 0`; a bias `b` on gap j alone
/// gives `r_j = b` exactly.
///
/// Redundancy: six gaps for four modes leave two degrees, one per rail (per
/// rail the four modes are an offset and a slope, so the residual is each
/// rail's curvature `g_front - 2 g_middle + g_rear`). Within a rail a bias
/// is detected but not isolated: leaving out any one of its three gaps, the
/// other two fit a line exactly, and a bias `b` on an end gap gives `r = b`
/// at both ends (`-b/2` in the middle), one on the middle gap `-2b` at the
/// ends; normalized by `sqrt(1 - h_ii)` the three tie. The flux density
/// isolates ([`GapModeResidual::judge`], [`FluxGapChange`]). An end sensor
/// thus trips at a bias of the limit, a middle one at half of it. The
/// four-magnet set (1, 2, 5, 6)
/// has four gaps for four modes: no redundancy, `h_ii = 1`, no residual is
/// formed and the check is off. A magnet without which the other gaps
/// cannot fit the modes (`1 - h_ii` below 1e-9) has no prediction either.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapModeResidual {
    /// Per magnet: the weights of its leave-one-out residual over the six
    /// gaps (zero for inactive magnets), or None where none is formed.
    pub weights: [Option<[f64; MAGNETS]>; MAGNETS],
}

impl GapModeResidual {
    /// The smallest `1 - h_ii` for which a magnet's gap is predicted.
    const MIN_REDUNDANCY: f64 = 1e-9;

    pub fn new(geometry: &Geometry) -> Result<Self, String> {
        let active: Vec<usize> = geometry.active_indices().collect();
        let modes: Vec<Mode> = Mode::ALL
            .into_iter()
            .filter(|&m| {
                active
                    .iter()
                    .any(|&i| geometry.gap_sensitivity(m, i) != 0.0)
            })
            .collect();
        let n = active.len();
        let a = geometry.observation(&modes).rows(0, n).into_owned();
        let hat = &a
            * a.clone()
                .pseudo_inverse(1e-12)
                .map_err(|e| format!("the gap modes' fit cannot be formed: {e}"))?;
        let mut weights = [None; MAGNETS];
        for (r, &i) in active.iter().enumerate() {
            let redundancy = 1.0 - hat[(r, r)];
            if redundancy < Self::MIN_REDUNDANCY {
                continue;
            }
            let mut w = [0.0; MAGNETS];
            for (c, &k) in active.iter().enumerate() {
                let identity = if c == r { 1.0 } else { 0.0 };
                w[k] = (identity - hat[(r, c)]) / redundancy;
            }
            weights[i] = Some(w);
        }
        Ok(Self { weights })
    }

    /// Whether any residual is formed (not for four magnets).
    pub fn formed(&self) -> bool {
        self.weights.iter().any(Option::is_some)
    }

    /// Magnet i's leave-one-out residual of `gap_m` (m), if formed.
    #[inline]
    pub fn residual(&self, i: usize, gap_m: &[f64; MAGNETS]) -> Option<f64> {
        // Only the active gaps: an inactive magnet's reading may be NaN.
        self.weights[i].map(|w| {
            w.iter()
                .zip(gap_m)
                .filter(|(w, _)| **w != 0.0)
                .map(|(w, g)| w * g)
                .sum()
        })
    }

    /// Whether magnet k's gap enters magnet i's residual: the magnets a
    /// bias could be on when i's residual is off.
    #[inline]
    pub fn shares(&self, i: usize, k: usize) -> bool {
        self.weights[i].is_some_and(|w| w[k].abs() > Self::MIN_REDUNDANCY)
    }

    /// One tick's judgement of the residuals ([`GapModeResidual::residuals`]):
    /// None within `limit_m`; else the magnet whose reading is indicted
    /// (0-based) and its residual (m). The residuals cannot tell which of
    /// the magnets sharing the largest one is biased (see the type's doc):
    /// of those, the one whose reading has moved most against the gap its
    /// flux density implies is (`flux_gap_change_m`, [`FluxGapChange`]);
    /// the largest residual's own where none has a change.
    #[inline]
    pub fn judge(
        &self,
        residual_m: &[Option<f64>; MAGNETS],
        flux_gap_change_m: &[f64; MAGNETS],
        limit_m: f64,
    ) -> Option<(usize, f64)> {
        // (magnet, |residual|); none yet while the magnet is MAGNETS.
        let mut worst = (MAGNETS, limit_m);
        for (i, r) in residual_m.iter().enumerate() {
            if let Some(r) = r {
                if r.abs() > worst.1 {
                    worst = (i, r.abs());
                }
            }
        }
        let worst = worst.0;
        if worst == MAGNETS {
            return None;
        }
        let mut suspect = worst;
        for k in 0..MAGNETS {
            let change = flux_gap_change_m[k].abs();
            if self.shares(worst, k)
                && (change > flux_gap_change_m[suspect].abs()
                    || (change.is_finite() && flux_gap_change_m[suspect].is_nan()))
            {
                suspect = k;
            }
        }
        residual_m[suspect].map(|r| (suspect, r))
    }

    /// Each magnet's residual as judged (m), None where none is formed.
    ///
    /// The bogie may bend as commanded (decentralized controllers follow
    /// each magnet's setpoint, `set_gap` may give one magnet its own) or
    /// stay rigid (the centralized ones follow the setpoints' modes): the
    /// healthy residual is then that of the gap errors `g - sp` or that of
    /// the gaps, and each magnet's residual is the smaller of the two (they
    /// are the same for setpoints common to all magnets, as every
    /// procedure's are).
    #[inline]
    pub fn residuals(
        &self,
        gap_m: &[f64; MAGNETS],
        setpoint_m: &[f64; MAGNETS],
    ) -> [Option<f64>; MAGNETS] {
        let mut error_m = [0.0; MAGNETS];
        for ((e, g), sp) in error_m.iter_mut().zip(gap_m).zip(setpoint_m) {
            *e = g - sp;
        }
        let mut residual_m = [None; MAGNETS];
        for (i, r) in residual_m.iter_mut().enumerate() {
            if let (Some(of_gaps), Some(of_errors)) =
                (self.residual(i, gap_m), self.residual(i, &error_m))
            {
                *r = Some(if of_gaps.abs() <= of_errors.abs() {
                    of_gaps
                } else {
                    of_errors
                });
            }
        }
        residual_m
    }
}

/// How far each magnet's flux gap error (its gap reading minus the gap
/// its flux density and current imply, Eq. 2.55 inverted) has moved since
/// the gaps last agreed with their modes: `gap_mode_residual`'s isolation.
/// A biased reading moves against its flux by the bias; a healthy one
/// follows its true gap, as its flux does, whatever the bias does to the
/// bogie. The change, not the error itself: the healthy error has static
/// offsets of its own (up to -1.2 mm on the staggered middle magnets, for
/// which Eq. 2.55 at y = 0 is off), larger than the bias at the limit.
/// Per magnet a low-pass of the error (`filter_s`, against Hall noise) and
/// a slower one of that (`baseline_s`), updated only while the gaps agree;
/// both restart where the error is not judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FluxGapChange {
    filtered_m: [f64; MAGNETS],
    baseline_m: [f64; MAGNETS],
    filter_alpha: f64,
    baseline_alpha: f64,
}

impl FluxGapChange {
    pub fn new(dt_s: f64, filter_s: f64, baseline_s: f64) -> Self {
        Self {
            filtered_m: [f64::NAN; MAGNETS],
            baseline_m: [f64::NAN; MAGNETS],
            filter_alpha: 1.0 - (-dt_s / filter_s).exp(),
            baseline_alpha: 1.0 - (-dt_s / baseline_s).exp(),
        }
    }

    /// One tick: each magnet's flux gap error (NaN where not judged), and
    /// whether the gaps agree with their modes (the baseline follows).
    #[inline]
    pub fn update(&mut self, flux_gap_error_m: &[f64; MAGNETS], gaps_agree: bool) {
        let each = flux_gap_error_m
            .iter()
            .zip(&mut self.filtered_m)
            .zip(&mut self.baseline_m);
        for ((&e, f), b) in each {
            if !e.is_finite() {
                (*f, *b) = (f64::NAN, f64::NAN);
                continue;
            }
            *f = if f.is_nan() {
                e
            } else {
                *f + self.filter_alpha * (e - *f)
            };
            if gaps_agree {
                *b = if b.is_nan() {
                    *f
                } else {
                    *b + self.baseline_alpha * (*f - *b)
                };
            }
        }
    }

    /// Per magnet: the filtered error minus its baseline (m), NaN where none.
    #[inline]
    pub fn change_m(&self) -> [f64; MAGNETS] {
        let mut c = [0.0; MAGNETS];
        for ((c, f), b) in c.iter_mut().zip(&self.filtered_m).zip(&self.baseline_m) {
            *c = f - b;
        }
        c
    }
}

/// Per stage and magnet: gap error (measured minus setpoint), peak current
/// and peak flux density, accumulated in the loop without allocation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MagnetStats {
    pub samples: u64,
    pub sum_sq_error_m2: f64,
    pub max_abs_error_m: f64,
    pub peak_current_a: f64,
    pub peak_flux_density_t: f64,
}

impl MagnetStats {
    pub fn rms_error_m(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            (self.sum_sq_error_m2 / self.samples as f64).sqrt()
        }
    }
}

/// Accumulated per stage: ticks spent and the magnets' figures.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StageStats {
    pub ticks: u64,
    pub entered: bool,
    pub magnets: [MagnetStats; MAGNETS],
}

/// The procedure compiled for the loop: plain `Copy` data.
#[derive(Debug, Clone, Copy)]
pub struct Plan {
    pub file: ProcedureFileCopy,
    pub resting_m: f64,
    pub nominal_m: f64,
    pub min_safe_m: f64,
    pub max_safe_m: f64,
    pub lift: Ramp,
}

/// The parts of the procedure file the loop uses (all `Copy`).
#[derive(Debug, Clone, Copy)]
pub struct ProcedureFileCopy {
    pub preflight: crate::procedure::Preflight,
    pub arm: crate::procedure::Arm,
    pub lift: crate::procedure::Lift,
    pub hold: crate::procedure::Hold,
    pub land: crate::procedure::Land,
    pub disarm: crate::procedure::Disarm,
}

impl Plan {
    pub fn new(p: &ProcedureFile, params: &BogieParams) -> Self {
        Self {
            file: ProcedureFileCopy {
                preflight: p.preflight,
                arm: p.arm,
                lift: p.lift,
                hold: p.hold,
                land: p.land,
                disarm: p.disarm,
            },
            resting_m: params.gap.resting_m,
            nominal_m: params.gap.nominal_m,
            min_safe_m: params.gap.min_safe_m,
            max_safe_m: params.gap.max_safe_m,
            lift: Ramp {
                from: params.gap.resting_m,
                to: params.gap.nominal_m,
                duration_s: p.lift.duration_s,
            },
        }
    }

    /// The earliest time (s from the loop's start) the hold can begin: the
    /// simulated disturbances are scheduled from it.
    /// The gaps a `set_gap` may ask for in the hold: the parameter file's
    /// safe band narrowed by the hold's `max_gap_error_m` on each side, so
    /// that neither the interlock nor the hold's own check can trip. The
    /// ends are rounded to whole micrometres (the nearest doubles to them),
    /// so the documented edges are in (22 mm - 1.5 mm is 0.020499999999999997
    /// in floating point, 0.0205 here). The operator API narrows this to
    /// what the hold can reach (`api::gap_limits`).
    pub fn set_gap_range(&self) -> (f64, f64) {
        let margin = self.file.hold.max_gap_error_m;
        let micrometres = |m: f64| (m * 1e6).round() / 1e6;
        (
            micrometres(self.min_safe_m + margin),
            micrometres(self.max_safe_m - margin),
        )
    }

    /// Whether the hold's test input holds the bogie laterally `t_s` into
    /// the hold (negative: before it), so the centralized lateral loops
    /// track instead of acting against the restraint
    /// (`Setpoints::lateral_held`, `TestInput::holds_lateral`).
    pub fn lateral_held(&self, t_s: f64) -> bool {
        self.file
            .hold
            .test_input
            .is_some_and(|ti| ti.holds_lateral(t_s))
    }

    pub fn planned_hold_start_s(&self) -> f64 {
        let f = &self.file;
        f.preflight.settle_s + f.arm.duration_s + f.lift.duration_s + f.lift.settle_s
    }
}

/// When the bogie is at rest after a run: every believed gap reading of an
/// active magnet within `tolerance_m` of the resting gap and every monitor
/// in its band within `current_below_a` of zero, for `settle_s`. A gap
/// reading is not believed when it is out of band, stuck
/// (`sensor_stuck`) or indicted (`Fault::distrusts_gap_sensor`). The loop
/// records until then, or for `timeout_s` at most (reported, with the
/// reading that was not at rest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestWatch {
    pub tolerance_m: f64,
    pub current_below_a: f64,
    pub settle_s: f64,
    pub timeout_s: f64,
}

impl RestWatch {
    /// The first reading that is not at rest on this tick, if any.
    /// `believed_gap[i]`: whether magnet i's gap reading counts.
    #[inline]
    pub fn blocker(
        &self,
        m: &Measurements,
        believed_gap: &[bool; MAGNETS],
        resting_m: f64,
    ) -> Option<RestBlocker> {
        (0..MAGNETS).find_map(|i| {
            let (g, c) = (m.gap_m[i], m.current_a[i]);
            let magnet = (i + 1) as u8;
            if believed_gap[i] && g.is_finite() && (g - resting_m).abs() > self.tolerance_m {
                Some(RestBlocker {
                    magnet,
                    gap: true,
                    value: g,
                })
            } else if c.abs() > self.current_below_a {
                Some(RestBlocker {
                    magnet,
                    gap: false,
                    value: c,
                })
            } else {
                None
            }
        })
    }
}

/// A reading that kept the bogie from being judged at rest on the last
/// tick: a believed gap reading off the resting gap, or a current monitor
/// above `current_below_a` with the amplifiers disabled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestBlocker {
    /// 1-based.
    pub magnet: u8,
    pub gap: bool,
    /// The reading (m or A).
    pub value: f64,
}

/// How the recording to rest ended.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RestReport {
    /// The bogie was at rest (for the settle time) when the loop ended.
    pub reached: bool,
    /// Otherwise what the loop saw last that was not at rest.
    pub blocker: Option<RestBlocker>,
    /// From the procedure's end to the loop's end (s).
    pub recorded_s: f64,
}

/// Everything the loop needs, built before it starts.
pub struct LoopSetup {
    pub plan: Plan,
    pub models: SensorModels,
    pub index: SignalIndex,
    pub controller: Box<dyn Controller>,
    /// Whether a lost magnet also turns the controller's flux inner loop
    /// off for the landing on the others (`GainFile::magnet_loss`).
    pub drop_flux_loop_on_loss: bool,
    /// By set of lost magnets (bit i: magnet i): the magnet left with the
    /// smallest share of the weight (1-based) and that share as a fraction
    /// of an even one (`Geometry::smallest_share_without`), for
    /// `unlandable_loss`.
    pub smallest_share_after_loss: [(u8, f64); 64],
    pub active: [bool; MAGNETS],
    pub estimator: Estimator,
    pub timing: Timing,
    pub period_ns: u64,
    pub max_consecutive_overruns: u32,
    pub limits: InterlockLimits,
    /// The operator acknowledges the interlocks at the first tick (`maglevd
    /// run` is that acknowledgement); otherwise it comes as `Command::Acknowledge`.
    pub acknowledge_on_start: bool,
    /// Abort at this tick (a drill, or a test of the landing path).
    pub abort_at_tick: Option<u64>,
    /// Press the software e-stop at this tick (a drill, or a test).
    pub software_estop_at_tick: Option<u64>,
    /// Give up after this many ticks whatever the stage (a backstop).
    pub max_ticks: u64,
    /// After the procedure ends (landed, or after a trip), how the loop
    /// keeps recording with the outputs safe until the bogie is at rest.
    pub rest: RestWatch,
    pub realtime: RealtimeConfig,
}

/// The rings of the loop, and the logger's health flag.
pub struct LoopIo {
    pub samples: Producer<Sample>,
    pub events: Producer<Event>,
    pub commands: Consumer<Command>,
    /// Raised by the logger thread when it cannot write the log
    /// ([`crate::logger::LoggerHandle::failed_flag`]); the loop reads it once
    /// a tick (an atomic load: no lock, no wait) as `logger_failure`.
    pub logger_failed: Arc<AtomicBool>,
}

/// How the run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Failure {
    pub stage: StageKind,
    pub reason: FailReason,
    pub condition: Condition,
    pub magnet: u8,
    pub value: f64,
    pub limit: f64,
    pub tick: u64,
}

/// What the loop hands back when it ends.
#[derive(Debug, Clone)]
pub struct LoopReport {
    pub ticks: u64,
    pub succeeded: bool,
    /// The first stage failure (timeout, broken condition, interlock, abort).
    pub failure: Option<Failure>,
    pub interlocks: Interlocks,
    pub aborted: bool,
    pub stages: [StageStats; 6],
    pub compute: Histogram,
    /// The whole tick's work: read to publish (everything but the wait).
    pub tick: Histogram,
    pub latency: Histogram,
    pub read: Histogram,
    pub write: Histogram,
    pub overruns: u64,
    pub dropped_samples: u64,
    pub dropped_events: u64,
    /// Ticks the loop waited for the logger (lockstep only).
    pub logger_waits: u64,
    pub final_gap_m: [f64; MAGNETS],
    pub final_current_a: [f64; MAGNETS],
    /// When the hold actually began (s), for the disturbance schedule.
    pub hold_started_s: Option<f64>,
    /// The recording to rest after the procedure's end.
    pub rest: RestReport,
    /// Ticks whose scan could not be read (DAQ errors; logged as dropouts).
    pub unread_scans: u64,
    pub realtime_warnings: Vec<String>,
    pub wall_s: f64,
}

/// The procedure's state machine, inside the loop.
struct Sequencer {
    stage: StageKind,
    stage_start: u64,
    /// Tick since which the stage's exit conditions have held.
    holding_since: Option<u64>,
    controlled_landing: bool,
    failure: Option<Failure>,
    land_from: [f64; MAGNETS],
    land_to: f64,
    sp: Setpoints,
    test_started: bool,
    hold_started_tick: Option<u64>,
    /// The present stage has failed (it is then not reported as completed).
    stage_failed: bool,
    /// The controller has been started (the lift began).
    lifted: bool,
    /// The operator's offsets from nominal in the hold (`set_gap`), each
    /// along its own ramp started at `gap_ramp_start[i]` (a tick).
    gap_ramp: [Ramp; MAGNETS],
    gap_ramp_start: [u64; MAGNETS],
}

/// What the sequencer wants this tick.
#[derive(Debug, Clone, Copy)]
struct StageOutput {
    enable: bool,
    controller_on: bool,
    reset_controller: bool,
    current_scale: f64,
}

/// A stage's exit condition this tick, how long it must hold, and the stage's timeout.
#[derive(Debug, Clone, Copy)]
struct Settle {
    passed: bool,
    settle_s: f64,
    timeout_s: f64,
}

/// The first condition that fails among the checks, with magnet and value.
struct Check {
    condition: Condition,
    magnet: u8,
    value: f64,
    limit: f64,
}

fn first_failing<const N: usize>(items: [(bool, Condition, u8, f64, f64); N]) -> Option<Check> {
    items
        .iter()
        .find(|(ok, ..)| !ok)
        .map(|&(_, condition, magnet, value, limit)| Check {
            condition,
            magnet,
            value,
            limit,
        })
}

/// Each active magnet's |x_i - target_i| against `limit`: the worst one.
fn worst(active: &[bool; MAGNETS], valid: &[bool; MAGNETS], f: impl Fn(usize) -> f64) -> (u8, f64) {
    let mut w = (0u8, 0.0f64);
    for i in 0..MAGNETS {
        if active[i] {
            let v = if valid[i] { f(i).abs() } else { f64::INFINITY };
            if v > w.1 || w.0 == 0 {
                w = ((i + 1) as u8, v);
            }
        }
    }
    w
}

struct TickInputs<'a> {
    tick: u64,
    dt: f64,
    m: &'a Measurements,
    reaction: Reaction,
    abort: bool,
    estop: bool,
    amp_fault: bool,
    /// The interlock latch is OK (acknowledged, nothing tripped since).
    reset_ok: bool,
    active: &'a [bool; MAGNETS],
}

impl Sequencer {
    fn new(plan: &Plan) -> Self {
        Self {
            stage: StageKind::Preflight,
            stage_start: 0,
            holding_since: None,
            controlled_landing: false,
            failure: None,
            land_from: [plan.resting_m; MAGNETS],
            land_to: plan.resting_m + plan.file.land.beyond_resting_m,
            sp: Setpoints::common_gap(plan.resting_m),
            test_started: false,
            hold_started_tick: None,
            stage_failed: false,
            lifted: false,
            gap_ramp: [Ramp {
                from: 0.0,
                to: 0.0,
                duration_s: 0.0,
            }; MAGNETS],
            gap_ramp_start: [0; MAGNETS],
        }
    }

    /// The operator's offset for magnet `i` at `tick`.
    #[inline]
    fn gap_offset(&self, i: usize, tick: u64, dt: f64) -> f64 {
        let t = tick.saturating_sub(self.gap_ramp_start[i]) as f64 * dt;
        self.gap_ramp[i].at(t)
    }

    /// A `set_gap`: accepted only in the hold and within the range; the
    /// new offset is reached along a ramp from where the setpoint is now.
    /// Returns whether it was accepted.
    fn set_gap(&mut self, plan: &Plan, magnet: u8, gap_m: f64, tick: u64, dt: f64) -> bool {
        let (lo, hi) = plan.set_gap_range();
        if self.stage != StageKind::Hold
            || !gap_m.is_finite()
            || !(lo..=hi).contains(&gap_m)
            || magnet as usize > MAGNETS
        {
            return false;
        }
        let to = gap_m - plan.nominal_m;
        for i in 0..MAGNETS {
            if magnet == 0 || magnet as usize == i + 1 {
                let from = self.gap_offset(i, tick, dt);
                self.gap_ramp[i] = Ramp {
                    from,
                    to,
                    duration_s: crate::profile::PEAK_VELOCITY * (to - from).abs()
                        / SET_GAP_RATE_M_S,
                };
                self.gap_ramp_start[i] = tick;
            }
        }
        true
    }

    fn enter(&mut self, stage: StageKind, tick: u64, events: &mut EventSink) {
        if self.stage != stage && self.stage != StageKind::Done && !self.stage_failed {
            events.push(tick, EventKind::StageCompleted { stage: self.stage });
        }
        self.stage_failed = false;
        self.stage = stage;
        self.stage_start = tick;
        self.holding_since = None;
        if stage != StageKind::Done {
            events.push(
                tick,
                EventKind::StageEntered {
                    stage,
                    controlled_landing: self.controlled_landing,
                },
            );
        }
    }

    fn fail(
        &mut self,
        tick: u64,
        reason: FailReason,
        check: Option<Check>,
        events: &mut EventSink,
    ) {
        let c = check.unwrap_or(Check {
            condition: Condition::None,
            magnet: 0,
            value: 0.0,
            limit: 0.0,
        });
        let f = Failure {
            stage: self.stage,
            reason,
            condition: c.condition,
            magnet: c.magnet,
            value: c.value,
            limit: c.limit,
            tick,
        };
        events.push(
            tick,
            EventKind::StageFailed {
                stage: self.stage,
                reason,
                condition: c.condition,
                magnet: c.magnet,
                value: c.value,
                limit: c.limit,
            },
        );
        if self.failure.is_none() {
            self.failure = Some(f);
        }
        self.stage_failed = true;
        self.controlled_landing = true;
        let next = match self.stage {
            StageKind::Preflight | StageKind::Arm => StageKind::Disarm,
            StageKind::Lift | StageKind::Hold => StageKind::Land,
            StageKind::Land => StageKind::Disarm,
            StageKind::Disarm | StageKind::Done => StageKind::Done,
        };
        self.start(next, tick, events);
    }

    /// Enters `next` with its entry actions.
    fn start(&mut self, next: StageKind, tick: u64, events: &mut EventSink) {
        if next == StageKind::Land {
            self.land_from = self.sp.gap_m;
        }
        if next == StageKind::Hold {
            self.hold_started_tick = Some(tick);
        }
        self.enter(next, tick, events);
    }

    /// Whether `ok` has held for `need_s` (tracking the start of the run of ticks).
    /// Moves on to `next` once the stage's exit condition has held for its
    /// settle time, or fails the stage with `check` when its timeout comes first.
    #[allow(clippy::too_many_arguments)]
    fn settle_or_time_out(
        &mut self,
        s: Settle,
        check: Option<Check>,
        next: StageKind,
        t: f64,
        tick: u64,
        dt: f64,
        events: &mut EventSink,
    ) {
        if self.held_for(s.passed, tick, dt, s.settle_s) {
            self.start(next, tick, events);
        } else if t >= s.timeout_s {
            self.fail(tick, FailReason::Timeout, check, events);
        }
    }

    fn held_for(&mut self, ok: bool, tick: u64, dt: f64, need_s: f64) -> bool {
        if !ok {
            self.holding_since = None;
            return false;
        }
        let since = *self.holding_since.get_or_insert(tick);
        (tick - since) as f64 * dt + 1e-9 >= need_s
    }

    fn step(&mut self, plan: &Plan, inp: &TickInputs, events: &mut EventSink) -> StageOutput {
        let tick = inp.tick;
        let dt = inp.dt;
        let m = inp.m;
        let f = &plan.file;
        // Interlocks and aborts first: they decide the stage.
        if inp.reaction == Reaction::SafeOff && self.stage != StageKind::Done {
            if self.failure.is_none() {
                self.fail_without_transition(tick, FailReason::Interlock, events);
            }
            self.controlled_landing = true;
            self.enter(StageKind::Done, tick, events);
        } else if inp.reaction >= Reaction::Land
            && matches!(
                self.stage,
                StageKind::Preflight | StageKind::Arm | StageKind::Lift | StageKind::Hold
            )
        {
            let reason = if inp.abort {
                FailReason::Abort
            } else {
                FailReason::Interlock
            };
            self.fail(tick, reason, None, events);
        }
        let t = (tick - self.stage_start) as f64 * dt;
        let active = inp.active;
        let mut out = StageOutput {
            enable: false,
            controller_on: false,
            reset_controller: false,
            current_scale: 1.0,
        };
        match self.stage {
            StageKind::Preflight => {
                self.sp = Setpoints::common_gap(plan.resting_m);
                let p = &f.preflight;
                let gap = worst(active, &m.gap_valid, |i| m.gap_m[i] - plan.resting_m);
                let hall = worst(active, &m.flux_valid, |i| m.flux_density_t[i]);
                let lat = worst(
                    &[true, true, false, false, false, false],
                    &[
                        m.lateral_valid[0],
                        m.lateral_valid[1],
                        false,
                        false,
                        false,
                        false,
                    ],
                    |l| m.lateral_m[l],
                );
                let check = first_failing([
                    (inp.reset_ok, Condition::Acknowledged, 0, 0.0, 1.0),
                    (!inp.estop, Condition::EStopReleased, 0, 1.0, 0.0),
                    (!inp.amp_fault, Condition::AmplifierFaultClear, 0, 1.0, 0.0),
                    (
                        gap.1 <= p.gap_tolerance_m,
                        Condition::GapsAtRest,
                        gap.0,
                        gap.1,
                        p.gap_tolerance_m,
                    ),
                    (
                        hall.1 <= p.hall_max_t,
                        Condition::HallNearZero,
                        hall.0,
                        hall.1,
                        p.hall_max_t,
                    ),
                    (
                        lat.1 <= p.lateral_max_m,
                        Condition::LateralNearZero,
                        lat.0,
                        lat.1,
                        p.lateral_max_m,
                    ),
                ]);
                let passed = check.is_none();
                let hold = Settle {
                    passed,
                    settle_s: p.settle_s,
                    timeout_s: p.timeout_s,
                };
                self.settle_or_time_out(hold, check, StageKind::Arm, t, tick, dt, events);
            }
            StageKind::Arm => {
                out.enable = true;
                let a = &f.arm;
                let cur = worst(active, &[true; MAGNETS], |i| m.current_a[i]);
                let check = first_failing([
                    (!inp.amp_fault, Condition::AmplifierFaultClear, 0, 1.0, 0.0),
                    (
                        cur.1 <= a.current_max_a,
                        Condition::CurrentsNearZero,
                        cur.0,
                        cur.1,
                        a.current_max_a,
                    ),
                ]);
                if check.is_some() {
                    self.fail(tick, FailReason::ConditionBroken, check, events);
                } else if t + 1e-9 >= a.duration_s {
                    self.start(StageKind::Lift, tick, events);
                    out.reset_controller = true;
                    self.lifted = true;
                    self.sp = Setpoints::common_gap(plan.lift.at(0.0));
                    self.sp.lateral_held = plan.lateral_held(-1.0);
                } else if t >= a.timeout_s {
                    self.fail(tick, FailReason::Timeout, None, events);
                }
            }
            StageKind::Lift => {
                out.enable = true;
                out.controller_on = true;
                let l = &f.lift;
                self.sp = Setpoints::common_gap(plan.lift.at(t));
                // A lateral release's restraint holds the bogie from the run's start.
                self.sp.lateral_held = plan.lateral_held(-1.0);
                if t + 1e-9 >= l.duration_s {
                    let err = worst(active, &m.gap_valid, |i| m.gap_m[i] - plan.nominal_m);
                    let check = Check {
                        condition: Condition::GapsSettled,
                        magnet: err.0,
                        value: err.1,
                        limit: l.settle_tolerance_m,
                    };
                    let passed = err.1 <= l.settle_tolerance_m;
                    let hold = Settle {
                        passed,
                        settle_s: l.settle_s,
                        timeout_s: l.timeout_s,
                    };
                    self.settle_or_time_out(
                        hold,
                        Some(check),
                        StageKind::Hold,
                        t,
                        tick,
                        dt,
                        events,
                    );
                }
            }
            StageKind::Hold => {
                out.enable = true;
                out.controller_on = true;
                let h = &f.hold;
                let offset = h.test_input.map_or(0.0, |ti| ti.gap_offset_m(t));
                if let Some(ti) = h.test_input {
                    if !self.test_started && t >= ti.start_s() {
                        self.test_started = true;
                        events.push(tick, EventKind::TestInputStarted);
                    }
                }
                let prev = self.sp;
                self.sp = Setpoints::common_gap(plan.nominal_m + offset);
                self.sp.lateral_held = plan.lateral_held(t);
                for i in 0..MAGNETS {
                    self.sp.gap_m[i] += self.gap_offset(i, tick, dt);
                }
                // Judge the measured gaps against the setpoints they answer.
                let err = worst(active, &m.gap_valid, |i| m.gap_m[i] - prev.gap_m[i]);
                if err.1 > h.max_gap_error_m {
                    let check = Check {
                        condition: Condition::GapErrorWithinLimit,
                        magnet: err.0,
                        value: err.1,
                        limit: h.max_gap_error_m,
                    };
                    self.fail(tick, FailReason::ConditionBroken, Some(check), events);
                } else if t + 1e-9 >= h.duration_s {
                    self.start(StageKind::Land, tick, events);
                }
            }
            StageKind::Land => {
                out.enable = true;
                out.controller_on = true;
                let d = &f.land;
                for i in 0..MAGNETS {
                    self.sp.gap_m[i] = Ramp {
                        from: self.land_from[i],
                        to: self.land_to,
                        duration_s: d.duration_s,
                    }
                    .at(t);
                }
                self.sp.lateral_m = 0.0;
                self.sp.yaw_rad = 0.0;
                self.sp.lateral_held = false;
                if t + 1e-9 >= d.duration_s {
                    let low = worst(active, &m.gap_valid, |i| {
                        (plan.resting_m - d.landed_tolerance_m - m.gap_m[i]).max(0.0)
                    });
                    let check = Check {
                        condition: Condition::GapsLanded,
                        magnet: low.0,
                        value: low.1,
                        limit: d.landed_tolerance_m,
                    };
                    let passed = low.1 <= 0.0;
                    let hold = Settle {
                        passed,
                        settle_s: d.settle_s,
                        timeout_s: d.timeout_s,
                    };
                    self.settle_or_time_out(
                        hold,
                        Some(check),
                        StageKind::Disarm,
                        t,
                        tick,
                        dt,
                        events,
                    );
                }
            }
            StageKind::Disarm => {
                let x = &f.disarm;
                self.sp = Setpoints::common_gap(self.land_to);
                // Before a lift the controller never ran: nothing to ramp down.
                let ramping = self.lifted && t < x.current_ramp_s;
                out.enable = ramping;
                out.controller_on = ramping;
                out.current_scale = if x.current_ramp_s > 0.0 {
                    (1.0 - t / x.current_ramp_s).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                if !ramping {
                    let cur = worst(&[true; MAGNETS], &[true; MAGNETS], |i| m.current_a[i]);
                    if cur.1 <= x.current_below_a {
                        self.enter(StageKind::Done, tick, events);
                    } else if t >= x.timeout_s {
                        let check = Check {
                            condition: Condition::CurrentsNearZero,
                            magnet: cur.0,
                            value: cur.1,
                            limit: x.current_below_a,
                        };
                        self.fail(tick, FailReason::Timeout, Some(check), events);
                    }
                }
            }
            StageKind::Done => {}
        }
        out
    }

    fn fail_without_transition(&mut self, tick: u64, reason: FailReason, events: &mut EventSink) {
        self.stage_failed = true;
        events.push(
            tick,
            EventKind::StageFailed {
                stage: self.stage,
                reason,
                condition: Condition::None,
                magnet: 0,
                value: 0.0,
                limit: 0.0,
            },
        );
        self.failure = Some(Failure {
            stage: self.stage,
            reason,
            condition: Condition::None,
            magnet: 0,
            value: 0.0,
            limit: 0.0,
            tick,
        });
    }
}

/// The event ring with the loop's drop policy.
struct EventSink {
    ring: Producer<Event>,
    lockstep: bool,
    dropped: u64,
    waits: u64,
}

impl EventSink {
    fn new(ring: Producer<Event>, lockstep: bool) -> Self {
        Self {
            ring,
            lockstep,
            dropped: 0,
            waits: 0,
        }
    }

    /// Paced, the last quarter of the ring is kept for what the operator
    /// must see (trips, reactions, stages, the end): a flood of warnings
    /// (overruns on a loaded host) is dropped and counted first.
    fn reserve_slots(&self) -> usize {
        self.ring.buffer().capacity() / 4
    }

    fn push(&mut self, tick: u64, kind: EventKind) {
        let warning = matches!(
            kind,
            EventKind::Fault {
                reaction: Reaction::Warn,
                ..
            }
        );
        if warning && !self.lockstep && self.ring.slots() <= self.reserve_slots() {
            self.dropped += 1;
            return;
        }
        let mut ev = Event { tick, kind };
        loop {
            match self.ring.push(ev) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(back)) => {
                    if self.lockstep && !self.ring.is_abandoned() {
                        self.waits += 1;
                        std::thread::yield_now();
                        ev = back;
                    } else {
                        self.dropped += 1;
                        return;
                    }
                }
            }
        }
    }
}

/// Writes a safe frame (zero currents, amplifiers disabled, no heartbeat)
/// when dropped: at the loop's end and if it panics.
struct SafeOffOnDrop<'a, D: Daq> {
    daq: &'a mut D,
    index: SignalIndex,
}

impl<D: Daq> Drop for SafeOffOnDrop<'_, D> {
    fn drop(&mut self) {
        let mut out = OutputFrame::default();
        self.index.amplifier_enable.drive(&mut out.do_bits, false);
        let _ = self.daq.write(&out);
    }
}

/// Converts one scan to SI with the health flags (Rig::measure in the
/// controllers' tests is the same conversion).
#[inline]
fn convert(
    models: &SensorModels,
    ix: &SignalIndex,
    scan: &InputScan,
    m: &mut Measurements,
) -> bool {
    let v = &scan.ai_v;
    let mut monitors_ok = true;
    for i in 0..MAGNETS {
        let gap = models.gap[i].to_si(v[ix.gap[i]]);
        let hall = models.hall[i].to_si(v[ix.hall[i]]);
        m.gap_valid[i] = gap.is_ok();
        m.flux_valid[i] = hall.is_ok();
        m.gap_m[i] = gap.unwrap_or(f64::NAN);
        m.flux_density_t[i] = hall.unwrap_or(f64::NAN);
        // An out-of-band monitor is unknown (NaN), never its last value:
        // the checks that need a current skip that magnet.
        let accel = models.accel[i].to_si(v[ix.accel[i]]);
        let current = models.current_monitor[i].to_si(v[ix.current_monitor[i]]);
        monitors_ok &= accel.is_ok() && current.is_ok();
        m.accel_m_s2[i] = accel.unwrap_or(f64::NAN);
        m.current_a[i] = current.unwrap_or(f64::NAN);
    }
    for l in 0..LATERALS {
        let y = models.lateral[l].to_si(v[ix.lateral[l]]);
        m.lateral_valid[l] = y.is_ok();
        m.lateral_m[l] = y.unwrap_or(f64::NAN);
    }
    monitors_ok
}

/// Runs the loop until the procedure is done. Call on the loop's own thread.
pub fn run_loop<D: Daq>(daq: &mut D, mut setup: LoopSetup, io: LoopIo) -> LoopReport {
    let realtime_warnings = apply_realtime(&setup.realtime);
    for w in &realtime_warnings {
        tracing::warn!("{w}");
    }
    let LoopIo {
        samples: mut sample_ring,
        events,
        mut commands,
        logger_failed,
    } = io;
    let lockstep = setup.timing == Timing::Lockstep;
    let mut events = EventSink::new(events, lockstep);
    let plan = setup.plan;
    let index = setup.index;
    let models = setup.models;
    let active = setup.active;
    let period_ns = setup.period_ns;
    let dt = period_ns as f64 * 1e-9;
    let guard = SafeOffOnDrop { daq, index };

    let mut report_compute = Histogram::new();
    let mut report_tick = Histogram::new();
    let mut report_latency = Histogram::new();
    let mut report_read = Histogram::new();
    let mut report_write = Histogram::new();
    let mut stages = [StageStats::default(); 6];
    let mut seq = Sequencer::new(&plan);
    let limits = setup.limits;
    let mut interlocks = Interlocks::with_reactions(limits.reactions);
    let mut debounce = Debounce::new(limits.debounce_ticks);
    let mut thermal = CoilThermal::new(dt, limits.thermal_time_constant_s);
    // 5 ms against Hall noise; the baseline over 1 s, far slower than a
    // bias reaching the limit.
    let mut flux_gap_change = FluxGapChange::new(dt, 0.005, 1.0);
    let mut acknowledged = false;
    let mut ack_request = setup.acknowledge_on_start;
    let mut software_estop = false;
    let mut stuck_count = [0u32; MAGNETS];
    let mut last_gap_v = [f64::NAN; MAGNETS];
    let mut written_cmd = [0.0f64; MAGNETS];
    let mut written_enable = false;
    let mut current_model = CurrentModel::default();
    // Magnets de-energized for the landing because their gap reading is
    // not to be trusted (`Fault::distrusts_gap_sensor`), and the others.
    let mut dropped = [false; MAGNETS];
    let mut flying = active;
    // Magnets lost to a landing fault (`Fault::loses_magnet`), and those
    // the controller has been reconfigured without.
    let mut lost = [false; MAGNETS];
    let mut reconfigured = [false; MAGNETS];
    // Readings the controller has been told it lost: (gap, Hall).
    let mut reading_lost = [(false, false); MAGNETS];
    // A loss that leaves magnets unable to share the weight: (the magnet
    // with the smallest share, 1-based; that share of an even one).
    let mut unlandable: Option<(u8, f64)> = None;
    // The digital inputs of the last scan read, and when the last control
    // update (a scan read and the outputs written) was: ns of the loop's
    // clock (ticks in lockstep).
    let mut last_di = 0u32;
    let mut last_update_ns = 0u64;
    let mut unread_scans = 0u64;
    let mut write_ok_last = true;
    let mut last_stage_output = StageOutput {
        enable: false,
        controller_on: false,
        reset_controller: false,
        current_scale: 1.0,
    };
    // The recording to rest: the tick the procedure ended, and since when
    // the bogie has been at rest.
    let mut done_tick: Option<u64> = None;
    let mut rest_since: Option<u64> = None;
    let mut rest_reached = false;
    let mut rest_blocker = None;
    let mut scan = InputScan::default();
    let mut m = Measurements::at([0.0; MAGNETS], [0.0; MAGNETS]);
    let mut out = OutputFrame::default();
    let mut sample = Sample::default();
    let mut abort = false;
    let mut overrun_last = false;
    let mut consecutive_overruns = 0u32;
    let mut overruns = 0u64;
    let mut dropped_samples = 0u64;
    let mut logger_waits = 0u64;
    let mut heartbeat = false;
    let mut tick = 0u64;
    let wall_start = std::time::Instant::now();
    let start_ns = mono_ns() + if lockstep { 0 } else { 2 * period_ns };
    events.push(
        0,
        EventKind::StageEntered {
            stage: StageKind::Preflight,
            controlled_landing: false,
        },
    );

    loop {
        // 1. Wake at the deadline.
        let deadline = start_ns + tick * period_ns;
        let wake_latency_ns = if lockstep {
            0
        } else {
            sleep_until(deadline);
            mono_ns().saturating_sub(deadline)
        };
        // 2. Read, timed here.
        let t0 = mono_ns();
        let read_ok = guard.daq.read_scan(&mut scan).is_ok();
        let t1 = mono_ns();
        // A failed read is retried on the next tick: the outputs hold, and
        // `daq_error` trips only once the loop has gone without a control
        // update for longer than the budget (SAFETY.md). Until then the
        // tick checks nothing that needs the scan and logs a dropout.
        let clock_ns = if lockstep { tick * period_ns } else { t1 };
        if tick == 0 {
            last_update_ns = clock_ns;
        }
        let control_free_ns = clock_ns.saturating_sub(last_update_ns);
        // 3. Convert.
        let monitors_ok = if read_ok {
            last_di = scan.di;
            let ok = convert(&models, &index, &scan, &mut m);
            // 4. Estimate.
            setup.estimator.update(&m);
            ok
        } else {
            unread_scans += 1;
            m.gap_valid = [false; MAGNETS];
            m.flux_valid = [false; MAGNETS];
            m.lateral_valid = [false; LATERALS];
            true
        };
        // Commands from other threads.
        while let Ok(cmd) = commands.pop() {
            match cmd {
                Command::Abort => {
                    if !abort {
                        abort = true;
                        events.push(tick, EventKind::AbortRequested);
                    }
                }
                Command::EStop => software_estop = true,
                Command::Acknowledge => ack_request = true,
                Command::SetGap { magnet, gap_m } => {
                    let _ = seq.set_gap(&plan, magnet, gap_m, tick, dt);
                }
            }
        }
        if setup.software_estop_at_tick == Some(tick) {
            software_estop = true;
        }
        if setup.abort_at_tick == Some(tick) && !abort {
            abort = true;
            events.push(tick, EventKind::AbortRequested);
        }
        // 5. Interlocks: this tick's faults, latched.
        let estop = index.estop.is_asserted(last_di);
        let amp_fault = index.amplifier_fault.is_asserted(last_di);
        let mut faults = 0u32;
        let mut detail = [(0u8, 0.0f64); Fault::SLOTS];
        let mut raise = |faults: &mut u32, f: Fault, magnet: usize, value: f64| {
            if *faults & f.bit() == 0 {
                detail[f as usize] = (magnet as u8, value);
            }
            *faults |= f.bit();
        };
        thermal.update(&m.current_a);
        let cont2 = limits.continuous_current_a * limits.continuous_current_a;
        // Per magnet: the gap reading minus the gap from B and I, where judged.
        let mut flux_gap_error_m = [f64::NAN; MAGNETS];
        for i in 0..MAGNETS {
            if !active[i] {
                continue;
            }
            let c = m.current_a[i];
            if !read_ok {
                // The current loop's model runs on the commands alone.
                if written_enable {
                    current_model.advance(i, written_cmd[i], &limits, dt);
                }
                continue;
            }
            if !m.gap_valid[i] {
                raise(
                    &mut faults,
                    Fault::SensorInvalid,
                    i + 1,
                    scan.ai_v[index.gap[i]],
                );
            } else if m.gap_m[i] < limits.min_safe_m {
                raise(&mut faults, Fault::GapBelowMinSafe, i + 1, m.gap_m[i]);
            } else if m.gap_m[i] > limits.max_safe_m {
                raise(&mut faults, Fault::GapAboveMaxSafe, i + 1, m.gap_m[i]);
            }
            let b = m.flux_density_t[i];
            if !m.flux_valid[i] {
                raise(
                    &mut faults,
                    Fault::SensorInvalid,
                    i + 1,
                    scan.ai_v[index.hall[i]],
                );
            } else if b.abs() > limits.flux_max_t {
                raise(&mut faults, Fault::FluxOverLimit, i + 1, b);
            }
            if m.gap_valid[i] && m.flux_valid[i] {
                if let Some(d) = limits.flux_gap_error_m(m.gap_m[i], b, c) {
                    flux_gap_error_m[i] = d;
                    if d.abs() > limits.gap_flux_disagree_m {
                        raise(&mut faults, Fault::GapFluxDisagree, i + 1, d);
                    }
                }
            }
            // Stuck: the raw gap reading has not moved by one ADC step for too long.
            let gv = scan.ai_v[index.gap[i]];
            stuck_count[i] = if gv == last_gap_v[i] {
                stuck_count[i].saturating_add(1)
            } else {
                0
            };
            last_gap_v[i] = gv;
            if stuck_count[i] >= limits.stuck_ticks {
                raise(
                    &mut faults,
                    Fault::SensorStuck,
                    i + 1,
                    stuck_count[i] as f64 * dt,
                );
            }
            if c.abs() > limits.peak_current_a {
                raise(&mut faults, Fault::CoilOverCurrent, i + 1, c);
            }
            if thermal.theta_a2[i] > cont2 {
                raise(
                    &mut faults,
                    Fault::CoilThermal,
                    i + 1,
                    thermal.theta_a2[i].sqrt(),
                );
            }
            // The monitor against the current loop's model driven by the
            // commands the amplifier was given (slew at the bus included).
            if written_enable && c.is_finite() {
                let want = current_model.advance(i, written_cmd[i], &limits, dt);
                let (lo, hi) = current_model.band(i, limits.disagree_a);
                if c < lo || c > hi {
                    raise(&mut faults, Fault::CurrentDisagree, i + 1, c - want);
                }
            } else if c.is_finite() {
                current_model.settle(i, c);
            }
        }
        // The gaps against their modes, while levitating: every active
        // reading valid (an invalid one is sensor_invalid's) and every
        // active magnet carrying current (its flux gap judged).
        let residual = &setup.estimator.residual;
        let residual_m = residual.residuals(&m.gap_m, &seq.sp.gap_m);
        let gaps_agree = residual_m
            .iter()
            .flatten()
            .all(|r| r.abs() <= 0.5 * limits.gap_mode_residual_m);
        flux_gap_change.update(&flux_gap_error_m, gaps_agree);
        let levitating =
            read_ok && (0..MAGNETS).all(|i| !active[i] || flux_gap_error_m[i].is_finite());
        if levitating {
            if let Some((i, r)) = residual.judge(
                &residual_m,
                &flux_gap_change.change_m(),
                limits.gap_mode_residual_m,
            ) {
                raise(&mut faults, Fault::GapModeResidual, i + 1, r);
            }
        }
        for l in 0..LATERALS {
            if !read_ok {
                break;
            }
            if !m.lateral_valid[l] {
                raise(
                    &mut faults,
                    Fault::SensorInvalid,
                    0,
                    scan.ai_v[index.lateral[l]],
                );
            } else if m.lateral_m[l].abs() > limits.lateral_max_m {
                raise(&mut faults, Fault::LateralLimit, l + 1, m.lateral_m[l]);
            }
        }
        if !monitors_ok {
            faults |= Fault::MonitorInvalid.bit();
        }
        if estop {
            faults |= Fault::EStop.bit();
        }
        if software_estop {
            faults |= Fault::SoftwareEStop.bit();
        }
        if amp_fault {
            faults |= Fault::AmplifierFault.bit();
        }
        // Only a failing DAQ: a late tick (the host, not the DAQ) is the
        // wake-up latency's and the overruns' to judge.
        if (!read_ok || !write_ok_last) && control_free_ns > limits.control_free_budget_ns {
            raise(
                &mut faults,
                Fault::DaqError,
                0,
                control_free_ns as f64 * 1e-9,
            );
        }
        if overrun_last {
            faults |= Fault::Overrun.bit();
        }
        // The first tick's deadline is the loop's own start: waking late for
        // it is the thread's start-up, with nothing commanded yet.
        if tick > 0 && wake_latency_ns > limits.wakeup_latency_ns {
            raise(
                &mut faults,
                Fault::WakeupLatency,
                0,
                wake_latency_ns as f64 * 1e-9,
            );
        }
        if let Some((magnet, share)) = unlandable {
            raise(&mut faults, Fault::UnlandableLoss, magnet as usize, share);
        }
        if logger_failed.load(Ordering::Relaxed) {
            faults |= Fault::LoggerFailure.bit();
        }
        if consecutive_overruns > setup.max_consecutive_overruns {
            faults |= Fault::OverrunsRepeated.bit();
        }
        if seq.failure.is_some() {
            faults |= Fault::StageFailed.bit();
        }
        if abort {
            faults |= Fault::OperatorAbort.bit();
        }
        let faults = debounce.apply(faults);
        let upd = interlocks.update_detailed(tick, faults, &detail);
        for f in Fault::ALL {
            let (magnet, _) = detail[f as usize];
            if faults & f.bit() != 0
                && f.loses_magnet()
                && interlocks.reaction_of(f) >= Reaction::Land
                && magnet > 0
            {
                let i = magnet as usize - 1;
                lost[i] = true;
                if f.distrusts_gap_sensor() {
                    dropped[i] = true;
                    flying[i] = false;
                }
            }
        }
        // Readings lost to a landing fault: an invalid gap or Hall reading
        // (`sensor_invalid`), a stuck gap reading (`sensor_stuck`); the
        // controller goes on without them (`Controller::lose`).
        for (f, stuck) in [(Fault::SensorInvalid, false), (Fault::SensorStuck, true)] {
            if faults & f.bit() == 0 || interlocks.reaction_of(f) < Reaction::Land {
                continue;
            }
            for i in 0..MAGNETS {
                let gap_lost = if stuck {
                    stuck_count[i] >= limits.stuck_ticks
                } else {
                    !m.gap_valid[i]
                };
                if active[i] && gap_lost && !reading_lost[i].0 {
                    reading_lost[i].0 = true;
                    setup.controller.lose(i, Loss::GapReading);
                }
                if active[i] && !stuck && !m.flux_valid[i] && !reading_lost[i].1 {
                    reading_lost[i].1 = true;
                    setup.controller.lose(i, Loss::FluxReading);
                }
            }
        }
        // A lost magnet: the controller lands on the others, reconfigured,
        // without its gap reading where that is indicted, and drops its
        // flux loop where the gain file says so.
        for i in 0..MAGNETS {
            if lost[i] && !reconfigured[i] {
                reconfigured[i] = true;
                setup.controller.lose(i, Loss::Actuator);
                if dropped[i] && !reading_lost[i].0 {
                    reading_lost[i].0 = true;
                    setup.controller.lose(i, Loss::GapReading);
                }
                if setup.drop_flux_loop_on_loss {
                    setup.controller.drop_flux_loop();
                }
                let mut driven = 0u8;
                let mut lost_mask = 0u8;
                for k in 0..MAGNETS {
                    driven |= u8::from(active[k] && !lost[k]) << k;
                    lost_mask |= u8::from(lost[k]) << k;
                }
                // The others cannot share the weight: no landing on them
                // (from the next tick, `unlandable_loss`).
                let (magnet, share) = setup.smallest_share_after_loss[lost_mask as usize];
                if share < limits.min_share_of_even {
                    unlandable = Some((magnet, share));
                }
                events.push(
                    tick,
                    EventKind::MagnetLost {
                        magnet: (i + 1) as u8,
                        driven,
                        flux_loop: setup.controller.has_flux_loop(),
                    },
                );
            }
        }
        if ack_request {
            // The reset edge: accepted only with every condition clear.
            ack_request = false;
            if interlocks.acknowledge() {
                acknowledged = true;
            }
        }
        if upd.raised != 0 {
            for f in Fault::ALL {
                if upd.raised & f.bit() != 0 {
                    let (magnet, value) = detail[f as usize];
                    events.push(
                        tick,
                        EventKind::Fault {
                            fault: f,
                            reaction: interlocks.reaction_of(f),
                            magnet,
                            value,
                        },
                    );
                }
            }
        }
        if upd.reaction_rose {
            events.push(
                tick,
                EventKind::Reaction {
                    reaction: interlocks.reaction,
                },
            );
        }
        // 6. Procedure: the setpoints and enables of this tick.
        // An unread scan holds the stage (its conditions need the scan),
        // but a safe-off ends the procedure at once.
        let stage_in_force = seq.stage;
        if read_ok || interlocks.reaction == Reaction::SafeOff {
            last_stage_output = seq.step(
                &plan,
                &TickInputs {
                    tick,
                    dt,
                    m: &m,
                    reaction: interlocks.reaction,
                    abort,
                    estop,
                    amp_fault,
                    reset_ok: interlocks.reset_ok,
                    active: &flying,
                },
                &mut events,
            );
        }
        let so = last_stage_output;
        last_stage_output.reset_controller = false;
        // 7. Control.
        if so.reset_controller {
            setup.controller.reset(&m, &seq.sp);
        }
        let mut cmd = [0.0; MAGNETS];
        if so.controller_on && !read_ok {
            // Nothing new to control on: the outputs hold.
            cmd = written_cmd;
        } else if so.controller_on {
            cmd = setup.controller.step(&m, &seq.sp).current_command_a;
            for (c, off) in cmd.iter_mut().zip(dropped) {
                *c = if off { 0.0 } else { *c * so.current_scale };
            }
        }
        let mut enable = so.enable;
        if interlocks.reaction == Reaction::SafeOff || seq.stage == StageKind::Done || !acknowledged
        {
            cmd = [0.0; MAGNETS];
            enable = false;
        }
        // 8. Amplifier model: volts, enable and heartbeat lines.
        out.ao_v = [0.0; maglev_drivers::MAX_AO_CHANNELS];
        for i in 0..MAGNETS {
            out.ao_v[index.current_command[i]] = models.current_command[i].to_volts(cmd[i]);
        }
        out.do_bits = 0;
        index.amplifier_enable.drive(&mut out.do_bits, enable);
        // The watchdog output toggles only while the latch has been
        // acknowledged and nothing asks for safe-off (LinuxCNC's estop_latch).
        heartbeat = !heartbeat && acknowledged && interlocks.reaction != Reaction::SafeOff;
        index.heartbeat.drive(&mut out.do_bits, heartbeat);
        // 9. Write, timed here.
        let t2 = mono_ns();
        let write_ok = guard.daq.write(&out).is_ok();
        if read_ok && write_ok {
            last_update_ns = clock_ns;
        }
        write_ok_last = write_ok;
        written_cmd = cmd;
        written_enable = enable;
        let t3 = mono_ns();

        // Statistics of the stage this tick ran in (not the recording to
        // rest after the procedure's end).
        if let Some(st) = stages.get_mut(stage_in_force.index()) {
            st.ticks += 1;
            st.entered = true;
        }
        for i in 0..MAGNETS {
            let Some(st) = stages.get_mut(stage_in_force.index()) else {
                break;
            };
            if !active[i] || !read_ok {
                continue;
            }
            let ms = &mut st.magnets[i];
            if m.gap_valid[i] {
                let e = m.gap_m[i] - sample.setpoint_gap_m[i];
                if tick > 0 {
                    ms.samples += 1;
                    ms.sum_sq_error_m2 += e * e;
                    ms.max_abs_error_m = ms.max_abs_error_m.max(e.abs());
                }
                ms.peak_flux_density_t = ms.peak_flux_density_t.max(m.flux_density_t[i].abs());
            }
            ms.peak_current_a = ms.peak_current_a.max(m.current_a[i].abs());
        }

        // 10. Publish.
        let compute_ns = t2 - t1;
        sample.tick = tick;
        sample.time_s = tick as f64 * dt;
        sample.stage = stage_in_force;
        sample.stage_time_s = (tick - seq.stage_start.min(tick)) as f64 * dt;
        sample.ai_v = scan.ai_v;
        sample.di = scan.di;
        sample.ao_v = out.ao_v;
        sample.do_bits = out.do_bits;
        sample.gap_m = m.gap_m;
        sample.lateral_m = m.lateral_m;
        sample.flux_density_t = m.flux_density_t;
        sample.accel_m_s2 = m.accel_m_s2;
        sample.current_a = m.current_a;
        for i in 0..MAGNETS {
            sample.magnet_valid[i] = m.gap_valid[i] && m.flux_valid[i];
        }
        sample.lateral_valid = m.lateral_valid;
        sample.modes = setup.estimator.modes;
        sample.mode_rates = setup.estimator.rates;
        sample.setpoint_gap_m = seq.sp.gap_m;
        sample.setpoint_lateral_m = seq.sp.lateral_m;
        sample.setpoint_yaw_rad = seq.sp.yaw_rad;
        sample.current_command_a = cmd;
        sample.amplifier_enable = enable;
        sample.heartbeat = heartbeat;
        sample.reaction = interlocks.current();
        sample.first_fault = interlocks.first_fault;
        sample.active_faults = interlocks.active;
        sample.wake_latency_ns = wake_latency_ns;
        sample.read_ns = t1 - t0;
        sample.compute_ns = compute_ns;
        sample.write_ns = t3 - t2;
        sample.overruns = overruns;
        sample.dropped_samples = dropped_samples;
        sample.dropped_events = events.dropped;
        // After the procedure's end: on until the bogie is at rest.
        if seq.stage == StageKind::Done {
            done_tick.get_or_insert(tick);
            let rest = &setup.rest;
            let mut believed = [false; MAGNETS];
            for i in 0..MAGNETS {
                believed[i] = active[i] && !dropped[i] && stuck_count[i] < limits.stuck_ticks;
            }
            if read_ok {
                rest_blocker = rest.blocker(&m, &believed, plan.resting_m);
            }
            let at_rest = read_ok && rest_blocker.is_none();
            if !at_rest {
                rest_since = None;
            } else if (tick - *rest_since.get_or_insert(tick)) as f64 * dt + 1e-9 >= rest.settle_s {
                rest_reached = true;
            }
        }
        let rest_over = done_tick
            .is_some_and(|d| rest_reached || (tick - d) as f64 * dt + 1e-9 >= setup.rest.timeout_s);
        let finished = rest_over || tick + 1 >= setup.max_ticks;
        if finished {
            let succeeded = seq.failure.is_none() && interlocks.reaction < Reaction::Land;
            events.push(
                tick,
                EventKind::Finished {
                    succeeded,
                    at_rest: rest_reached,
                },
            );
        }
        let mut s = sample;
        // An unread scan has nothing to log: the logger writes a dropout.
        if read_ok {
            loop {
                match sample_ring.push(s) {
                    Ok(()) => break,
                    Err(rtrb::PushError::Full(back)) => {
                        if lockstep && !sample_ring.is_abandoned() {
                            logger_waits += 1;
                            std::thread::yield_now();
                            s = back;
                        } else {
                            dropped_samples += 1;
                            break;
                        }
                    }
                }
            }
        }
        let t4 = mono_ns();
        report_compute.record(t4 - t1 - (t3 - t2));
        report_tick.record(t4 - t0);
        report_read.record(t1 - t0);
        report_write.record(t3 - t2);
        report_latency.record(wake_latency_ns);
        // Overrun: this tick ended after the next one's deadline.
        if !lockstep {
            overrun_last = t4 > deadline + period_ns;
            if overrun_last {
                overruns += 1;
                consecutive_overruns += 1;
            } else {
                consecutive_overruns = 0;
            }
        }
        if finished {
            break;
        }
        tick += 1;
    }

    let succeeded = seq.failure.is_none() && interlocks.reaction < Reaction::Land;
    LoopReport {
        ticks: tick + 1,
        succeeded,
        failure: seq.failure,
        interlocks,
        aborted: abort,
        stages,
        compute: report_compute,
        tick: report_tick,
        latency: report_latency,
        read: report_read,
        write: report_write,
        overruns,
        dropped_samples,
        dropped_events: events.dropped,
        logger_waits: logger_waits + events.waits,
        final_gap_m: m.gap_m,
        final_current_a: m.current_a,
        hold_started_s: seq.hold_started_tick.map(|t| t as f64 * dt),
        rest: RestReport {
            reached: rest_reached,
            blocker: rest_blocker.filter(|_| !rest_reached),
            recorded_s: done_tick.map_or(0.0, |d| (tick - d) as f64 * dt),
        },
        unread_scans,
        realtime_warnings,
        wall_s: wall_start.elapsed().as_secs_f64(),
    }
}

/// Test inputs that are simulated disturbances, as the plant takes them,
/// scheduled from the hold's planned start.
pub fn plant_disturbances(
    input: Option<&TestInput>,
    hold_start_s: f64,
) -> maglev_sim::Disturbances {
    use maglev_calibration::params::{GustShape, WindGust};
    use maglev_sim::disturbance::{GapVariation, LateralRelease, PayloadStep};
    let mut d = maglev_sim::Disturbances::default();
    match input.copied() {
        Some(TestInput::WindGust {
            amplitude_n,
            start_s,
            duration_s,
            rise_s,
        }) => {
            d.wind_gust = Some(WindGust {
                amplitude_n,
                start_s: hold_start_s + start_s,
                end_s: hold_start_s + start_s + duration_s,
                shape: GustShape::OneMinusCosine,
                rise_s,
            })
        }
        Some(TestInput::GapVariation {
            amplitude_m,
            freq_hz,
            start_s,
            duration_s,
        }) => {
            d.gap_variation = Some(GapVariation {
                amplitude_m,
                freq_hz,
                start_s: hold_start_s + start_s,
                duration_s,
            })
        }
        Some(TestInput::PayloadStep { mass_kg, start_s }) => {
            d.payload_step = Some(PayloadStep {
                time_s: hold_start_s + start_s,
                mass_kg,
            })
        }
        Some(TestInput::LateralRelease {
            offset_m,
            release_s,
        }) => {
            d.lateral_release = Some(LateralRelease {
                offset_m,
                release_s: hold_start_s + release_s,
            })
        }
        _ => {}
    }
    d
}

/// Runs the loop with no logger: a thread drains and discards the samples
/// and events (benchmarks, and tests that look at the plant instead).
pub fn run_loop_unlogged<D: Daq>(daq: &mut D, setup: LoopSetup) -> LoopReport {
    run_loop_observed(daq, setup, |_, _| {})
}

/// Runs the loop with no logger; a thread hands each sample to `observe`
/// (in order) with the loop's command ring, then drops it, and discards the
/// events: tests that command the loop from what it does.
pub fn run_loop_observed<D: Daq>(
    daq: &mut D,
    setup: LoopSetup,
    mut observe: impl FnMut(&Sample, &mut rtrb::Producer<Command>) + Send + 'static,
) -> LoopReport {
    let (stx, mut srx) = rtrb::RingBuffer::new(16_384);
    let (etx, mut erx) = rtrb::RingBuffer::new(1024);
    let (mut ctx, crx) = rtrb::RingBuffer::new(16);
    let drain = std::thread::spawn(move || loop {
        let mut any = false;
        while let Ok(s) = srx.pop() {
            any = true;
            observe(&s, &mut ctx);
        }
        while erx.pop().is_ok() {}
        if !any {
            if srx.is_abandoned() && srx.is_empty() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    });
    let report = run_loop(
        daq,
        setup,
        LoopIo {
            samples: stx,
            events: etx,
            commands: crx,
            logger_failed: Arc::new(AtomicBool::new(false)),
        },
    );
    // The drain thread only pops; it ends when the loop drops its producer.
    let _ = drain.join();
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(ids: &[usize]) -> Geometry {
        let params = BogieParams::odu_bogie().expect("the parameter file");
        Geometry::new(&params, ids, false).expect("the geometry")
    }

    const SIX: [usize; 6] = [1, 2, 3, 4, 5, 6];

    #[test]
    fn the_heave_pole_folds_in_about_sqrt_of_the_gap_over_twice_g() {
        // F ~ (I/z)^2 alone gives dF/dz = -2F/z, so tau = sqrt(z0 / 2g); the
        // fringing term (Eq. 2.20's rho) softens the spring a little.
        let params = BogieParams::odu_bogie().expect("the parameter file");
        let ideal_s = (params.gap.nominal_m / (2.0 * params.vehicle.gravity_m_s2)).sqrt();
        for magnets in [6, 4] {
            let tau_s = heave_e_folding_s(&params, magnets);
            println!(
                "heave e-folding time, {magnets} magnets: {:.2} ms",
                tau_s * 1e3
            );
            assert!(tau_s > ideal_s && tau_s < 1.05 * ideal_s, "{tau_s} s");
        }
    }
    const GAP_MODES: [Mode; 4] = [Mode::Heave, Mode::Roll, Mode::Pitch, Mode::Twist];

    /// 10 mm plus any combination of the gap modes.
    fn rigid_gaps(g: &Geometry, q: [f64; 4]) -> [f64; MAGNETS] {
        let mut gap_m = [0.01; MAGNETS];
        for (i, gap) in gap_m.iter_mut().enumerate() {
            for (mode, q) in GAP_MODES.iter().zip(q) {
                *gap += g.gap_sensitivity(*mode, i) * q;
            }
        }
        gap_m
    }

    #[test]
    fn a_rigid_displacement_leaves_every_gap_mode_residual_at_zero() {
        let g = geometry(&SIX);
        let res = GapModeResidual::new(&g).unwrap();
        assert!((0..MAGNETS).all(|i| res.weights[i].is_some()));
        // Heave 2 mm, roll 3 mrad, pitch -1 mrad, twist 0.1 (1.2 mm at the corners).
        for q in [
            [0.002, 0.0, 0.0, 0.0],
            [0.0, 0.003, -0.001, 0.1],
            [-0.001, -0.002, 0.0015, -0.05],
        ] {
            let gaps = rigid_gaps(&g, q);
            for i in 0..MAGNETS {
                let r = res.residual(i, &gaps).unwrap();
                assert!(r.abs() < 1e-12, "magnet {}: {r} m for {q:?}", i + 1);
            }
            let r = res.residuals(&gaps, &[0.01; MAGNETS]);
            assert_eq!(res.judge(&r, &[0.0; MAGNETS], 1e-4), None);
        }
    }

    #[test]
    fn a_biased_gap_sensor_has_the_bias_as_its_residual_and_is_isolated_by_its_flux() {
        let g = geometry(&SIX);
        let res = GapModeResidual::new(&g).unwrap();
        let b = 0.0012;
        for j in 0..MAGNETS {
            let mut gaps = rigid_gaps(&g, [0.001, 0.002, -0.001, 0.05]);
            gaps[j] += b;
            let r: Vec<f64> = (0..MAGNETS)
                .map(|i| res.residual(i, &gaps).unwrap())
                .collect();
            assert!((r[j] - b).abs() < 1e-12, "magnet {}: {r:?}", j + 1);
            // One rail's curvature: the other rail's residuals stay at zero;
            // on this rail an end magnet's bias shows as b at both ends and
            // -b/2 in the middle, a middle magnet's as -2b at the ends.
            let middle = j / 2 == 1;
            for i in 0..MAGNETS {
                let want = if i % 2 != j % 2 {
                    0.0
                } else if i == j {
                    b
                } else if middle {
                    -2.0 * b
                } else if i / 2 == 1 {
                    -b / 2.0
                } else {
                    b
                };
                assert!(
                    (r[i] - want).abs() < 1e-12,
                    "bias on {}, magnet {}: {r:?}",
                    j + 1,
                    i + 1
                );
            }
            // The residuals alone cannot tell the rail's magnets apart; the
            // reading that moved against its flux is the indicted one.
            let mut flux_gap_change_m = [0.0001; MAGNETS];
            flux_gap_change_m[j] = b;
            let r = res.residuals(&gaps, &[0.01; MAGNETS]);
            let (i, rj) = res.judge(&r, &flux_gap_change_m, 0.001).unwrap();
            assert_eq!((i, (rj - b).abs() < 1e-12), (j, true), "bias on {}", j + 1);
            assert_eq!(res.judge(&r, &flux_gap_change_m, 0.0025), None);
            // Without a change to go by, the largest residual's magnet.
            let (i, _) = res.judge(&r, &[f64::NAN; MAGNETS], 0.001).unwrap();
            assert_eq!(
                i % 2,
                j % 2,
                "bias on {}: magnet {} on the other rail",
                j + 1,
                i + 1
            );
        }
    }

    #[test]
    fn a_commanded_bend_is_not_a_gap_mode_residual() {
        // set_gap gives magnet 3 its own setpoint, 1.2 mm lower: followed
        // (decentralized) or not (centralized), no residual.
        let g = geometry(&SIX);
        let res = GapModeResidual::new(&g).unwrap();
        let mut sp = [0.01; MAGNETS];
        sp[2] = 0.0112;
        let flux = [0.0; MAGNETS];
        assert_eq!(res.judge(&res.residuals(&sp, &sp), &flux, 0.001), None);
        let rigid = res.residuals(&[0.01; MAGNETS], &sp);
        assert_eq!(res.judge(&rigid, &flux, 0.001), None);
    }

    #[test]
    fn four_magnets_have_no_redundancy_and_no_gap_mode_residual() {
        let g = geometry(&[1, 2, 5, 6]);
        let res = GapModeResidual::new(&g).unwrap();
        assert!(!res.formed());
        assert_eq!(res.weights, [None; MAGNETS]);
        let mut gaps = [0.01; MAGNETS];
        gaps[0] += 0.005;
        let r = res.residuals(&gaps, &[0.01; MAGNETS]);
        assert_eq!(r, [None; MAGNETS]);
        assert_eq!(res.judge(&r, &[0.005, 0.0, 0.0, 0.0, 0.0, 0.0], 1e-6), None);
    }

    #[test]
    fn the_flux_gap_change_follows_a_bias_and_not_a_static_offset() {
        let dt = 1e-4;
        let mut c = FluxGapChange::new(dt, 0.005, 1.0);
        // Static offsets (a staggered middle magnet's -1.2 mm), the gaps agreeing.
        let mut e = [0.0003, -0.0003, -0.0012, -0.0012, 0.0003, -0.0003];
        for _ in 0..20_000 {
            c.update(&e, true);
        }
        assert!(
            c.change_m().iter().all(|d| d.abs() < 1e-9),
            "{:?}",
            c.change_m()
        );
        // A 1 mm bias on magnet 2 for 50 ms (ten filter constants), the gaps
        // disagreeing: the baseline holds.
        e[1] += 0.001;
        for _ in 0..500 {
            c.update(&e, false);
        }
        let d = c.change_m();
        assert!((d[1] - 0.001).abs() < 1e-6, "{d:?}");
        assert!(d.iter().enumerate().all(|(i, d)| i == 1 || d.abs() < 1e-9));
        // Not judged (current below the limit): no change to go by.
        e[3] = f64::NAN;
        c.update(&e, false);
        assert!(c.change_m()[3].is_nan());
    }

    fn warning() -> EventKind {
        EventKind::Fault {
            fault: Fault::Overrun,
            reaction: Reaction::Warn,
            magnet: 0,
            value: 0.0,
        }
    }

    #[test]
    fn paced_a_flood_of_warnings_leaves_room_for_the_trip_and_the_end() {
        let (tx, mut rx) = rtrb::RingBuffer::new(16);
        let mut sink = EventSink::new(tx, false);
        for tick in 0..100 {
            sink.push(tick, warning());
        }
        assert_eq!(rx.slots(), 12, "warnings stop at the reserve (a quarter)");
        sink.push(
            100,
            EventKind::Fault {
                fault: Fault::SoftwareEStop,
                reaction: Reaction::SafeOff,
                magnet: 0,
                value: 0.0,
            },
        );
        sink.push(
            101,
            EventKind::Finished {
                succeeded: false,
                at_rest: false,
            },
        );
        assert_eq!(sink.dropped, 88);
        let last: Vec<Event> = std::iter::from_fn(|| rx.pop().ok()).collect();
        assert!(matches!(
            last[12].kind,
            EventKind::Fault {
                fault: Fault::SoftwareEStop,
                ..
            }
        ));
        assert!(matches!(last[13].kind, EventKind::Finished { .. }));
    }
}
