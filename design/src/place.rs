//! Pole placement on the whole discrete closed loop: the gains that put
//! the poles of a configuration (`analysis::loop_model` at the nominal
//! gap) on its declared targets, by Newton's method on the realized poles.
//!
//! Each PID loop has three gains (kp, ki, kd) and three targets (a real
//! pole and a pair); the flux loop has two gains (kp, ki) and a pair. The
//! gains are solved in logarithms (they stay positive), the Jacobian by
//! forward differences of the realized poles (each target's pole followed
//! by continuity), the step limited and halved until the residual falls. The first guess is the design model of each
//! loop: a PID on a unit inertia with the loop's spring `k` gives
//! `s^3 + kd s^2 + (kp - k) s + ki = (s + a)(s^2 + 2 zeta w s + w^2)`; the
//! whole loop (coils, filters, derivative filter, delay, the flexible
//! modes, the other loops) then moves the poles, which is why the
//! hand-written files realized their heave pairs at 91 and 50 rad/s where
//! their comments said 60 and 40 (issue 25).

use maglev_calibration::BogieParams;
use maglev_controllers::analysis::{flux_plant, loop_model, sensor_delay_samples, LoopModel};
use maglev_controllers::gains::{FluxLoopFile, GainFile, LoopGains, ModeGains};
use maglev_controllers::gate::coordinate_names;
use maglev_controllers::linear::{NonlinearBogie, COORDS, Y_INDEX};
use maglev_controllers::{Geometry, Mode};
use nalgebra::{Complex, DMatrix, DVector};

use crate::poles::{poles, Pole};
use crate::targets::{Pair, Targets};

/// Newton stops when every realized pole is this close to its target
/// (relative). Some poles of the loop (roll, twist) are ill-conditioned:
/// they move by ~3e-5 of their size under perturbations far below the
/// gains' last digit, so the solve aims no closer than that, and the
/// Jacobian's differences are taken over 1 % of each gain.
pub const TOLERANCE: f64 = 2e-4;
/// Gains whose poles are this close to the targets (relative) are kept.
pub const KEEP: f64 = 2e-3;
const STEP: f64 = 1e-2;

/// Poles above this |s| are not candidates for any target (rad/s).
pub const BAND_RAD_S: f64 = 6000.0;

/// One target pole and where it is looked for.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetPole {
    /// The gain-file field of the loop that places it.
    pub field: String,
    /// The plant coordinate it is among (`linear` order).
    pub coordinate: usize,
    /// The target in the s-plane (above the axis for a pair).
    pub s: Complex<f64>,
    pub is_pair: bool,
}

impl TargetPole {
    /// The relative distance |s - target| / |target|.
    pub fn error(&self, s: Complex<f64>) -> f64 {
        (s - self.s).norm() / self.s.norm()
    }
}

/// The realized pole matched to each target.
#[derive(Debug, Clone, PartialEq)]
pub struct Realized {
    pub target: TargetPole,
    pub pole: Pole,
}

/// A solved placement.
#[derive(Debug, Clone)]
pub struct Placement {
    /// The gain file, gains rounded to four significant digits.
    pub gains: GainFile,
    /// Each target with the pole the rounded gains realize.
    pub realized: Vec<Realized>,
    /// Every pole of the closed loop below [`BAND_RAD_S`].
    pub poles: Vec<Pole>,
    pub iterations: usize,
}

fn coordinate_index(params: &BogieParams, name: &str) -> Result<usize, String> {
    coordinate_names(params)
        .iter()
        .position(|n| n == name)
        .ok_or_else(|| format!("no plant coordinate named {name}"))
}

/// The target poles of a targets file, in unknowns' order.
pub fn target_poles(params: &BogieParams, t: &Targets) -> Result<Vec<TargetPole>, String> {
    let mut v = Vec::new();
    for (field, _, p) in t.pid_loops() {
        let on = coordinate_index(params, &p.on)?;
        let real_on = match &p.real_on {
            Some(r) => coordinate_index(params, r)?,
            None => on,
        };
        v.push(TargetPole {
            field: field.clone(),
            coordinate: real_on,
            s: Complex::new(p.real_rad_s, 0.0),
            is_pair: false,
        });
        v.push(TargetPole {
            field,
            coordinate: on,
            s: p.pair.s(),
            is_pair: true,
        });
    }
    if let Some(f) = &t.flux_loop {
        v.push(TargetPole {
            field: "flux_loop".into(),
            coordinate: coordinate_index(params, &f.on)?,
            s: f.pair.s(),
            is_pair: true,
        });
    }
    Ok(v)
}

/// Matches each target to a pole of its kind (real or complex), each pole
/// used once, cheapest first: the cost is the pole's distance from the
/// target's `reference` over |target|, plus 0.05 when the pole's
/// eigenvector moves another coordinate most. Nearly equal poles of
/// different coordinates (the centralized heave and roll pairs, both placed
/// at one frequency; the integrators of heave, roll and pitch) mix their
/// eigenvectors; the penalty keeps the labels where they are clear and lets
/// proximity decide where not. Returns indices into `poles`.
fn matching(
    targets: &[TargetPole],
    reference: &[Complex<f64>],
    poles: &[Pole],
) -> Vec<Option<usize>> {
    let mut costs: Vec<(f64, usize, usize)> = Vec::new();
    for (t, target) in targets.iter().enumerate() {
        for (k, p) in poles.iter().enumerate() {
            if p.is_real() != target.is_pair {
                let label = if p.coordinate == target.coordinate {
                    0.0
                } else {
                    0.05
                };
                let distance = (p.s - reference[t]).norm() / target.s.norm();
                costs.push((distance + label, t, k));
            }
        }
    }
    costs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![None; targets.len()];
    let mut used = vec![false; poles.len()];
    for (_, t, k) in costs {
        if out[t].is_none() && !used[k] {
            out[t] = Some(k);
            used[k] = true;
        }
    }
    out
}

/// Each target's pole: the [`matching`] around the targets themselves.
pub fn assign<'a>(targets: &[TargetPole], poles: &'a [Pole]) -> Vec<Option<&'a Pole>> {
    let at: Vec<Complex<f64>> = targets.iter().map(|t| t.s).collect();
    matching(targets, &at, poles)
        .into_iter()
        .map(|k| k.map(|k| &poles[k]))
        .collect()
}

/// The gain file of `t` with the gains `x` (in unknowns' order: kp, ki,
/// kd of each PID loop, then the flux loop's kp, ki).
pub fn gain_file(t: &Targets, x: &[f64]) -> GainFile {
    let mut k = 0;
    let mut next = || {
        k += 1;
        x[k - 1]
    };
    let mut pid = |p: &crate::targets::PidTargets| LoopGains {
        kp_per_s2: next(),
        ki_per_s3: next(),
        kd_per_s: next(),
        derivative_filter_s: p.derivative_filter_s,
        accel_limit_per_s2: p.accel_limit_per_s2,
    };
    let gap_loop = t.gap_loop.as_ref().map(&mut pid);
    let modes = t.modes.as_ref().map(|m| {
        let mut one = |o: &Option<crate::targets::PidTargets>| o.as_ref().map(&mut pid);
        ModeGains {
            heave: one(&m.heave),
            roll: one(&m.roll),
            pitch: one(&m.pitch),
            twist: one(&m.twist),
            lateral: one(&m.lateral),
            yaw: one(&m.yaw),
        }
    });
    let flux_loop = t.flux_loop.as_ref().map(|_| FluxLoopFile {
        kp_a_per_wb: next(),
        ki_a_per_wb_s: next(),
    });
    GainFile {
        scheme: t.scheme,
        magnets: t.magnets.clone(),
        stagger: t.stagger,
        current_limit_a: t.current_limit_a,
        setpoint_rate_m_s: t.setpoint_rate_m_s,
        filters: t.filters.clone(),
        gap_loop,
        modes,
        flux_loop,
        magnet_loss: t.magnet_loss,
    }
}

/// The gains of a gain file in unknowns' order (for a start from it).
pub fn unknowns_of(g: &GainFile) -> Vec<f64> {
    let mut x = Vec::new();
    let mut pid = |l: &LoopGains| x.extend([l.kp_per_s2, l.ki_per_s3, l.kd_per_s]);
    if let Some(l) = &g.gap_loop {
        pid(l);
    }
    if let Some(m) = &g.modes {
        for (_, l) in m.listed() {
            pid(&l);
        }
    }
    if let Some(f) = &g.flux_loop {
        x.extend([f.kp_a_per_wb, f.ki_a_per_wb_s]);
    }
    x
}

/// The design model's first guess (module doc). The spring a loop sees:
/// the decentralized gap loop without flux feedback the magnets' negative
/// spring per unit mass (the bogie's heave stiffness); with T3 or the flux
/// loop holding the force, none; the lateral loop the passive guidance;
/// the twist loop its structural stiffness. The flux loop: the PI's zero
/// on the coil pole and its crossover at 1.3 times the target pair's
/// frequency (`actuator.rs`).
pub fn initial_guess(params: &BogieParams, t: &Targets) -> Result<Vec<f64>, String> {
    let geometry = Geometry::new(params, &t.magnets, t.stagger)?;
    let z0 = params.gap.nominal_m;
    let bogie = NonlinearBogie::new(params, geometry.clone(), z0)?;
    let op = bogie.operating_point();
    let (a, _, _) = bogie.linearize(&op);
    let stiffness = |c: usize| a[(COORDS + c, c)];
    let names = coordinate_names(params);
    let mut x = Vec::new();
    for (_, mode, p) in t.pid_loops() {
        let spring = match mode {
            None if t.flux_loop.is_none() => stiffness(0),
            None => 0.0,
            Some(Mode::Lateral) => stiffness(Y_INDEX),
            Some(Mode::Twist) => {
                let twist = names.iter().position(|n| n == "twist").unwrap_or(3);
                let f = params.flexible_modes.modes[twist - 3].freq_hz;
                -(2.0 * std::f64::consts::PI * f).powi(2)
            }
            Some(_) => 0.0,
        };
        let (r, Pair { wn_rad_s: w, zeta }) = (-p.real_rad_s, p.pair);
        x.extend([
            w * w + 2.0 * zeta * w * r + spring,
            r * w * w,
            r + 2.0 * zeta * w,
        ]);
    }
    if let Some(f) = &t.flux_loop {
        let c = flux_plant(params, &geometry, z0).ok_or("no active magnet")?;
        let kp = 1.3 * f.pair.wn_rad_s * c.inductance_h / (c.amp_gain_v_per_a * c.wb_per_a);
        x.extend([kp, kp * c.coil_pole_rad_s()]);
    }
    Ok(x)
}

/// The closed loop of `gains` at the nominal gap.
pub fn nominal_model(params: &BogieParams, gains: &GainFile) -> Result<LoopModel, String> {
    loop_model(
        params,
        gains,
        params.gap.nominal_m,
        sensor_delay_samples(params),
    )
}

/// The realized poles of `gains` matched to `targets`.
pub fn realize(
    params: &BogieParams,
    gains: &GainFile,
    targets: &[TargetPole],
) -> Result<(Vec<Realized>, Vec<Pole>), String> {
    let model = nominal_model(params, gains)?;
    let all = poles(params, &model, BAND_RAD_S);
    let realized = targets
        .iter()
        .zip(assign(targets, &all))
        .map(|(t, p)| {
            p.map(|p| Realized {
                target: t.clone(),
                pole: p.clone(),
            })
            .ok_or_else(|| {
                format!(
                    "{}: the closed loop has no pole on {}",
                    t.field,
                    coordinate_names(params)[t.coordinate]
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((realized, all))
}

/// Rounds to four significant digits (what the gain file writes).
pub fn round4(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(3 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// The targets' poles followed by continuity through a small change of
/// the gains: the [`matching`] around where they were (`previous`).
fn tracked(targets: &[TargetPole], previous: &[Complex<f64>], all: &[Pole]) -> Vec<Complex<f64>> {
    matching(targets, previous, all)
        .into_iter()
        .zip(previous)
        .map(|(k, p)| k.map_or(*p, |k| all[k].s))
        .collect()
}

/// The residuals: per target, the realized pole less the target over
/// |target| (real and imaginary parts for a pair).
fn residuals_of(targets: &[TargetPole], s: &[Complex<f64>]) -> DVector<f64> {
    let mut r = Vec::new();
    for (t, s) in targets.iter().zip(s) {
        let d = (s - t.s) / t.s.norm();
        r.push(d.re);
        if t.is_pair {
            r.push(d.im);
        }
    }
    DVector::from_vec(r)
}

/// Solves the gains of `targets` from the gains `start` (unknowns' order).
pub fn place(params: &BogieParams, targets: &Targets, start: &[f64]) -> Result<Placement, String> {
    let wanted = target_poles(params, targets)?;
    let n = start.len();
    let poles_at = |ln_x: &DVector<f64>| -> Result<Vec<Pole>, String> {
        let x: Vec<f64> = ln_x.iter().map(|v| v.exp()).collect();
        let model = nominal_model(params, &gain_file(targets, &x))?;
        Ok(poles(params, &model, BAND_RAD_S))
    };
    let mut ln_x = DVector::from_iterator(n, start.iter().map(|v| v.ln()));
    // The start's poles matched by their coordinates, then followed.
    let first = poles_at(&ln_x)?;
    let mut s_now: Vec<Complex<f64>> = wanted
        .iter()
        .zip(assign(&wanted, &first))
        .map(|(t, p)| p.map_or(t.s, |p| p.s))
        .collect();
    let mut r = residuals_of(&wanted, &s_now);
    if r.len() != n {
        return Err(format!(
            "{} target values for {n} gains: each PID loop needs a real pole and a pair, the flux \
             loop a pair",
            r.len()
        ));
    }
    let mut iterations = 0;
    // Gains already this close are kept: the file rewritten from its own
    // targets is the file (its rounding would otherwise start a new solve).
    let settled = r.amax() <= KEEP;
    while !settled && r.amax() > TOLERANCE && iterations < 30 {
        iterations += 1;
        let mut jac = DMatrix::zeros(n, n);
        for k in 0..n {
            let mut p = ln_x.clone();
            p[k] += STEP;
            let sk = tracked(&wanted, &s_now, &poles_at(&p)?);
            jac.set_column(k, &((residuals_of(&wanted, &sk) - &r) / STEP));
        }
        let step = jac
            .lu()
            .solve(&(-&r))
            .ok_or("the poles do not depend on the gains (singular Jacobian)")?;
        let limit = (0.5 / step.amax()).min(1.0);
        let mut step = step * limit;
        let mut accepted = false;
        for _ in 0..8 {
            let trial = &ln_x + &step;
            if let Ok(all) = poles_at(&trial) {
                let st = tracked(&wanted, &s_now, &all);
                let rt = residuals_of(&wanted, &st);
                if rt.norm() < r.norm() {
                    ln_x = trial;
                    r = rt;
                    s_now = st;
                    accepted = true;
                    break;
                }
            }
            step *= 0.5;
        }
        if !accepted {
            break;
        }
    }
    if r.amax() > TOLERANCE.max(if settled { KEEP } else { 0.0 }) {
        return Err(format!(
            "no gains realize the targets: after {iterations} Newton steps a pole is still {:.3} % \
             off its target",
            100.0 * r.amax()
        ));
    }
    let x: Vec<f64> = if settled {
        start.to_vec()
    } else {
        ln_x.iter().map(|v| round4(v.exp())).collect()
    };
    let gains = gain_file(targets, &x);
    let (realized, poles) = realize(params, &gains, &wanted)?;
    Ok(Placement {
        gains,
        realized,
        poles,
        iterations,
    })
}

/// The gain file of a shipped configuration placed from its targets
/// (`calibration/gains/targets/NAME.toml`), Newton starting from the gain
/// file it rewrites when there is one (of the gains that realize the
/// targets it finds the nearest), else from the design model's guess.
/// Returns the file's text and the placement.
pub fn design_shipped(params: &BogieParams, name: &str) -> Result<(String, Placement), String> {
    let path = crate::targets::targets_path(name);
    let targets = Targets::load(&path, params)
        .map_err(|e| e.to_string())?
        .value;
    let gains_path = maglev_controllers::gain_file_path(name);
    let start = match GainFile::load(&gains_path, params) {
        Ok(g) => unknowns_of(&g.value),
        Err(_) => initial_guess(params, &targets)?,
    };
    let placement = place(params, &targets, &start).map_err(|e| format!("{name}: {e}"))?;
    let margins = nominal_model(params, &placement.gains)?.margins();
    let text = crate::writer::gain_file_text(params, name, &targets, &placement, &margins);
    Ok((text, placement))
}
