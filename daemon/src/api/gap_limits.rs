//! The gaps an operator's `set_gap` may ask of a run's hold: not only the
//! loop's safe band ([`crate::rt::Plan::set_gap_range`], the interlock
//! limits less the hold's tolerance) but what the hold can actually reach
//! and leave again. A set of six gap setpoints is reachable when the
//! bogie can sit there in static equilibrium with every magnet in its
//! limits:
//!
//! - **the shape**: any heave, roll and pitch costs no force, but a
//!   pattern that is not a rigid displacement bends the frame, and the
//!   magnets must hold the bend against the flexible modes' stiffness
//!   (Eq. 4.14, mass-normalized: `omega_k^2 q_k = phi_k . dF`) with no net
//!   force or torque (`R^T dF = 0`, R the rigid gap patterns). Solved
//!   exactly (six gaps, three rigid and four flexible coordinates, six
//!   forces: as many equations as unknowns; four magnets likewise), each
//!   magnet's force is its static share (Sec. 4.6.4) plus its `dF`; it
//!   must keep at least [`FORCE_FLOOR`] of its share (a magnet only pulls,
//!   and a controller needs room on both sides). The frame is stiff: one
//!   corner a tenth of a millimetre off the others already takes a third
//!   of a magnet's share.
//! - **the skids**: each magnet's band, its setpoint +- `hold.max_gap_error_m`,
//!   stays above the skids (below `gap.resting_m`): nearer, the bogie may
//!   sit on its skids inside the hold's tolerance;
//! - **the coils**: at the worst gap of that band each magnet's force
//!   needs a current (Eq. 2.20-2.21 inverted) within the coil's
//!   continuous rating (`coil_thermal`), [`CURRENT_HEADROOM_A`] below the
//!   over-current trip and below the controller's `current_limit_a`;
//! - **the flux**: at both ends of that band, below `flux_over_limit` (Eq. 4.25);
//! - **the landing**: the landing ramps each setpoint from where it is to
//!   `gap.resting_m + land.beyond_resting_m` in `land.duration_s`; that
//!   ramp must keep the limits the procedure's own landing is validated
//!   against (the gain file's `setpoint_rate_m_s`, `lift.max_jerk_m_s3`).
//!
//! Gaps are on a grid of whole micrometres, and the ends are inclusive.

use maglev_calibration::MagnetModel;
use maglev_controllers::Geometry;
use nalgebra::{DMatrix, DVector};

use crate::profile::Ramp;
use crate::rt::{InterlockLimits, Plan};
use crate::run::Prepared;
use crate::sample::MAGNETS;

/// The current kept in hand below the over-current trip and the
/// controller's limit at the hold's worst tolerated gap (A).
pub const CURRENT_HEADROOM_A: f64 = 5.0;

/// The least share of its static load a magnet must keep carrying in a
/// bent pattern. A magnet only pulls; and the decentralized PIDs, each
/// chasing its own gap, fight the frame with far more current than the
/// static bend needs (`tests/set_gap.rs`: a corner 0.5 mm off the others
/// takes a coil to 34.4 A, 0.6 A from the trip). At 70 % a corner may go
/// 93 um off the others, a middle magnet 52 um, and the hold's peak
/// current stays at 29 A.
pub const FORCE_FLOOR: f64 = 0.7;

/// The grid of the range: the ends are whole micrometres.
const STEPS_PER_M: f64 = 1e6;

/// A gap rounded to the grid: the nearest double to a whole number of
/// micrometres, so an end is the value the operator types (0.0205).
pub fn on_grid(gap_m: f64) -> f64 {
    (gap_m * STEPS_PER_M).round() / STEPS_PER_M
}

/// What every magnet moving together may ask for.
#[derive(Debug, Clone, PartialEq)]
pub struct GapRange {
    pub lo_m: f64,
    pub hi_m: f64,
    /// What sets each end.
    pub lo_why: String,
    pub hi_why: String,
}

impl GapRange {
    /// Inclusive of both ends (a documented edge, typed as printed, is in).
    pub fn contains(&self, gap_m: f64) -> bool {
        gap_m >= self.lo_m - 0.5e-9 && gap_m <= self.hi_m + 0.5e-9
    }
}

/// One run's hold, as far as `set_gap` is concerned.
#[derive(Debug, Clone)]
pub struct Reach {
    active: [bool; MAGNETS],
    /// Each active magnet's static share of the weight (N) and stagger (m).
    share_n: [f64; MAGNETS],
    stagger_m: [f64; MAGNETS],
    /// Gap pattern -> force changes, solved once (active magnets only).
    bend: Option<DMatrix<f64>>,
    magnet: MagnetModel,
    margin_m: f64,
    band: (f64, f64),
    min_safe_m: f64,
    max_safe_m: f64,
    resting_m: f64,
    current_max_a: f64,
    current_text: String,
    flux_max_t: f64,
    land_to_m: f64,
    land_s: f64,
    setpoint_rate_m_s: f64,
    max_jerk_m_s3: f64,
    pub nominal_m: f64,
    /// Every magnet together.
    pub uniform: GapRange,
}

impl Reach {
    /// The reach of a prepared run's hold, or why its gap cannot move.
    pub fn new(p: &Prepared) -> Result<Self, String> {
        let params = &p.params;
        let file = &p.procedure.file.value;
        let gains = &p.procedure.gains.value;
        let geometry = Geometry::new(params, &gains.magnets, gains.stagger)?;
        let limits = InterlockLimits::new(
            &p.config.interlocks,
            params,
            geometry.active_count(),
            1.0 / p.config.rt_loop.rate_hz,
        );
        let plan = Plan::new(file, params);
        let current_max_a = limits
            .continuous_current_a
            .min(limits.peak_current_a - CURRENT_HEADROOM_A)
            .min(gains.current_limit_a - CURRENT_HEADROOM_A);
        let mut share_n = [0.0; MAGNETS];
        for (i, s) in share_n.iter_mut().enumerate() {
            *s = geometry.mass_share_kg[i] * geometry.gravity_m_s2;
        }
        let mut reach = Self {
            active: geometry.active,
            share_n,
            stagger_m: geometry.stagger_m,
            bend: bend_matrix(params, &geometry),
            magnet: MagnetModel::new(&params.magnet),
            margin_m: file.hold.max_gap_error_m,
            band: plan.set_gap_range(),
            min_safe_m: plan.min_safe_m,
            max_safe_m: plan.max_safe_m,
            resting_m: params.gap.resting_m,
            current_max_a,
            current_text: format!(
                "{current_max_a:.2} A (the continuous rating {} A, and {CURRENT_HEADROOM_A} A below the trip {} A and the gain file's current_limit_a {} A)",
                limits.continuous_current_a, limits.peak_current_a, gains.current_limit_a
            ),
            flux_max_t: limits.flux_max_t,
            land_to_m: params.gap.resting_m + file.land.beyond_resting_m,
            land_s: file.land.duration_s,
            setpoint_rate_m_s: gains.setpoint_rate_m_s,
            max_jerk_m_s3: file.lift.max_jerk_m_s3,
            nominal_m: on_grid(params.gap.nominal_m),
            uniform: GapRange {
                lo_m: 0.0,
                hi_m: 0.0,
                lo_why: String::new(),
                hi_why: String::new(),
            },
        };
        if let Err(why) = reach.check(&[reach.nominal_m; MAGNETS]) {
            return Err(format!(
                "the hold cannot move its gap at all: the nominal gap {} m already breaks {why}",
                reach.nominal_m
            ));
        }
        let walk = |dir: f64| {
            let mut k = 0.0;
            loop {
                let next = on_grid(reach.nominal_m + dir * (k + 1.0) / STEPS_PER_M);
                if let Err(why) = reach.check(&[next; MAGNETS]) {
                    return (on_grid(reach.nominal_m + dir * k / STEPS_PER_M), why);
                }
                k += 1.0;
            }
        };
        let (lo_m, lo_why) = walk(-1.0);
        let (hi_m, hi_why) = walk(1.0);
        reach.uniform = GapRange {
            lo_m,
            hi_m,
            lo_why,
            hi_why,
        };
        Ok(reach)
    }

    /// Whether the hold can sit at `setpoints_m` (inactive magnets are
    /// ignored), or the first limit it breaks, as a sentence.
    pub fn check(&self, setpoints_m: &[f64; MAGNETS]) -> Result<(), String> {
        let e = self.margin_m;
        let idx: Vec<usize> = (0..MAGNETS).filter(|&i| self.active[i]).collect();
        for &i in &idx {
            let g = setpoints_m[i];
            let m = i + 1;
            if !g.is_finite() || g < self.band.0 - 0.5e-9 || g > self.band.1 + 0.5e-9 {
                return Err(format!(
                    "the loop's band for magnet {m} at {g} m: gap.min_safe_m {} + hold.max_gap_error_m {e} .. gap.max_safe_m {} - hold.max_gap_error_m {e}",
                    self.min_safe_m, self.max_safe_m
                ));
            }
            if g + e > self.resting_m + 0.5e-9 {
                return Err(format!(
                    "the skids for magnet {m} at {g} m: at most gap.resting_m {} - hold.max_gap_error_m {e} (nearer, the bogie may sit on its skids inside the hold's tolerance)",
                    self.resting_m
                ));
            }
            let ramp = Ramp {
                from: g,
                to: self.land_to_m,
                duration_s: self.land_s,
            };
            if ramp.peak_rate() > self.setpoint_rate_m_s {
                return Err(format!(
                    "the landing from magnet {m}'s {g} m: land.duration_s {} s to {} m would move its setpoint at {:.5} m/s, above the gain file's setpoint_rate_m_s {}",
                    self.land_s, self.land_to_m, ramp.peak_rate(), self.setpoint_rate_m_s
                ));
            }
            if ramp.peak_jerk() > self.max_jerk_m_s3 {
                return Err(format!(
                    "the landing from magnet {m}'s {g} m: land.duration_s {} s to {} m has a peak jerk of {:.4} m/s^3, above lift.max_jerk_m_s3 {}",
                    self.land_s, self.land_to_m, ramp.peak_jerk(), self.max_jerk_m_s3
                ));
            }
        }
        let force = self.forces(setpoints_m, &idx)?;
        for (&i, &f) in idx.iter().zip(&force) {
            let m = i + 1;
            let share = self.share_n[i];
            if f < FORCE_FLOOR * share {
                return Err(format!(
                    "the frame's stiffness: holding this bend leaves magnet {m} {f:.0} N of its {share:.0} N share, below {:.0} % of it (the flexible modes, Eq. 4.14)",
                    FORCE_FLOOR * 100.0
                ));
            }
            for z in [setpoints_m[i] - e, setpoints_m[i] + e] {
                let y = self.stagger_m[i];
                let current = self.magnet.current_for_lift_a(f, z, y);
                if current > self.current_max_a {
                    return Err(format!(
                        "the coils: at {z:.6} m (magnet {m}'s setpoint +- hold.max_gap_error_m) it needs {current:.2} A for {f:.0} N, above {}",
                        self.current_text
                    ));
                }
                let b = self.magnet.flux_density_t(current, z, y).abs();
                if b > self.flux_max_t {
                    return Err(format!(
                        "the flux: at {z:.6} m magnet {m}'s flux density is {b:.3} T, above flux_over_limit {} T",
                        self.flux_max_t
                    ));
                }
            }
        }
        Ok(())
    }

    /// Each active magnet's static force (N) holding `setpoints_m`.
    fn forces(&self, setpoints_m: &[f64; MAGNETS], idx: &[usize]) -> Result<Vec<f64>, String> {
        let Some(bend) = &self.bend else {
            let first = setpoints_m[idx[0]];
            return if idx.iter().all(|&i| (setpoints_m[i] - first).abs() < 0.5e-9) {
                Ok(idx.iter().map(|&i| self.share_n[i]).collect())
            } else {
                Err("the frame's stiffness: its flexible modes are unknown, so only every magnet together may move".into())
            };
        };
        let dg = DVector::from_iterator(
            idx.len(),
            idx.iter().map(|&i| setpoints_m[i] - self.nominal_m),
        );
        let df = bend * dg;
        Ok(idx
            .iter()
            .zip(df.iter())
            .map(|(&i, d)| self.share_n[i] + d)
            .collect())
    }
}

/// The static force changes of the active magnets that hold a gap
/// pattern (a map from their gap changes), or `None` when the equations
/// have no single solution. Unknowns: the rigid coordinates c (heave,
/// roll, pitch), the flexible q, the forces dF; equations: the gaps
/// `dg = -(R c + Phi q)` (a magnet's gap closes as the bogie rises there),
/// no net force or torque `R^T dF = 0`, each flexible mode's statics
/// `omega^2 q = Phi^T dF` (mass-normalized shapes, lift up).
fn bend_matrix(params: &maglev_calibration::BogieParams, g: &Geometry) -> Option<DMatrix<f64>> {
    let idx: Vec<usize> = (0..MAGNETS).filter(|&i| g.active[i]).collect();
    let n = idx.len();
    let modes = &params.flexible_modes.modes;
    let k = modes.len();
    // Columns: c (3), q (k), dF (n); rows: n gaps, 3 rigid equilibria, k flexible statics.
    let size = 3 + k + n;
    let mut a = DMatrix::<f64>::zeros(size, size);
    for (r, &i) in idx.iter().enumerate() {
        let rigid = [1.0, g.y_m[i], g.x_m[i]];
        for (c, v) in rigid.iter().enumerate() {
            a[(r, c)] = *v;
            a[(n + c, 3 + k + r)] = *v;
        }
        for (m, mode) in modes.iter().enumerate() {
            let phi = *mode.shape.get(i)?;
            a[(r, 3 + m)] = phi;
            a[(n + 3 + m, 3 + k + r)] = phi;
        }
    }
    for (m, mode) in modes.iter().enumerate() {
        let w = 2.0 * std::f64::consts::PI * mode.freq_hz;
        a[(n + 3 + m, 3 + m)] = -w * w;
    }
    let inv = a.try_inverse()?;
    // dF = rows 3+k.. of inv, applied to rhs [-dg; 0; 0].
    let mut map = DMatrix::<f64>::zeros(n, n);
    for r in 0..n {
        for c in 0..n {
            map[(r, c)] = -inv[(3 + k + r, c)];
        }
    }
    Some(map)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reach(procedure: &str) -> (Prepared, Reach) {
        let p = crate::run::prepare(&crate::RunOptions::new(procedure)).expect("prepare");
        let r = Reach::new(&p).expect("a reach");
        (p, r)
    }

    #[test]
    fn every_magnet_together_stays_off_the_skids_inside_the_loops_band() {
        for name in ["six-centralized", "six-decentralized", "four-centralized"] {
            let (p, r) = reach(name);
            let u = &r.uniform;
            let e = p.procedure.file.value.hold.max_gap_error_m;
            println!(
                "{name}: set_gap {} .. {} m\n  low end: {}\n  high end: {}",
                u.lo_m, u.hi_m, u.lo_why, u.hi_why
            );
            assert!(
                u.hi_m + e <= p.params.gap.resting_m + 1e-12,
                "{name}: {u:?}"
            );
            assert!(
                u.lo_m - e >= p.params.gap.min_safe_m - 1e-12,
                "{name}: {u:?}"
            );
            assert!(u.hi_why.contains("skids"), "{u:?}");
            // The ends are whole micrometres, inclusive, typed as printed.
            for end in [u.lo_m, u.hi_m] {
                assert!(u.contains(end));
                let typed: f64 = format!("{end}").parse().unwrap();
                assert_eq!(typed, end);
            }
            assert!(!u.contains(u.lo_m - 1e-6) && !u.contains(u.hi_m + 1e-6));
        }
    }

    #[test]
    fn a_rigid_tilt_costs_no_force_but_one_corner_off_the_others_bends_the_frame() {
        let (_, r) = reach("six-decentralized");
        let idx: Vec<usize> = (0..MAGNETS).collect();
        // Pitch: front 0.5 mm closed, rear 0.5 mm open, middle at nominal.
        let x = [1.2, 1.2, 0.0, 0.0, -1.2, -1.2];
        let pitched: [f64; MAGNETS] = std::array::from_fn(|i| r.nominal_m - 0.0005 * x[i] / 1.2);
        let f = r.forces(&pitched, &idx).unwrap();
        for (i, f) in f.iter().enumerate() {
            assert!(
                (f - r.share_n[i]).abs() < 1e-6 * r.share_n[i],
                "magnet {}: {f}",
                i + 1
            );
        }
        assert!(r.check(&pitched).is_ok());
        let mut corner = [r.nominal_m; MAGNETS];
        corner[0] += 0.0001;
        let f = r.forces(&corner, &idx).unwrap();
        let worst = f
            .iter()
            .zip(&r.share_n)
            .map(|(f, s)| (f - s).abs() / s)
            .fold(0.0, f64::max);
        println!(
            "one corner 0.1 mm off: the largest force change is {:.0} % of a share",
            worst * 100.0
        );
        assert!(worst > 0.3, "{f:?}");
        corner[0] += 0.0004;
        let e = r.check(&corner).unwrap_err();
        assert!(e.contains("stiffness"), "{e}");
    }
}
