//! Centralized (modal) control (Sec. 2.7.2, 3.4, 4.7).
//!
//! - T1 (Eq. 4.26-4.27): the filtered gaps of the active magnets and the two
//!   lateral lasers -> the controlled modes, by least squares over the
//!   modes' sensitivities (`Geometry::observation`), so six gaps give
//!   heave, roll, pitch and twist in the best fit and four gaps give them
//!   exactly.
//! - Modal PIDs (Eq. 4.35) with outputs per unit modal inertia. Lift modes
//!   (heave, roll, pitch, twist) face the magnets' negative spring and their
//!   modal force is a lift that reduces the coordinate: `tau = +J PID(e)`
//!   with `e` measured minus command (the dissertation's positive feedback
//!   with `e = Theta_c - Theta`). Lateral and yaw are stable and their modal
//!   force acts along the coordinate: `tau = -J PID(e)`, ordinary negative
//!   feedback (Sec. 3.4.4, 4.7.1). The heave channel adds the weight.
//! - T2 (Eq. 4.28-4.29) from the geometry and the stagger; the magnet forces
//!   are its pseudo-inverse times the modal forces (least norm).
//! - T3 (Eq. 4.30-4.34): each force to a current by the exact inversion of
//!   Eq. 2.20 at the magnet's *measured* gap and lateral offset `u_i = y +
//!   psi x_i + s_i` (from the lasers). Inverting at the measured gap cancels
//!   the negative spring inside the loop (Eq. 3.34), so the modal loops see
//!   nearly pure inertia. With the flux loop, the force becomes a flux
//!   command at the same gap (`actuator`).
//!
//! The gap setpoints become mode commands through the same T1, and the
//! lateral and yaw setpoints add to them. While `Setpoints::lateral_held`
//! the lateral and yaw loops track their measurement and output nothing
//! (`Pid::track`): released, they ramp from where the bogie was held.

// Loops run over magnet and mode indices on purpose: the index is the magnet or mode.
#![allow(clippy::needless_range_loop)]
use nalgebra::DMatrix;

use crate::actuator::Actuator;
use crate::controller::{Controller, FrontEnd, LoopId, Loss};
use crate::geometry::{Geometry, Mode};
use crate::pid::{LoopTap, Pid};
use crate::types::{Commands, Measurements, Setpoints, LATERALS, MAGNETS};

/// Measurements T1 reads: six gaps (zero columns for inactive magnets) and
/// the two lasers.
pub const T1_INPUTS: usize = MAGNETS + LATERALS;

pub struct Centralized {
    geometry: Geometry,
    front: FrontEnd,
    modes: [Mode; 6],
    mode_count: usize,
    /// T1, one row per controlled mode.
    t1: [[f64; T1_INPUTS]; 6],
    /// T2's pseudo-inverse: magnet force per modal force (rows: magnets).
    t2_pinv: [[f64; 6]; MAGNETS],
    /// Least squares of lateral and yaw from the two lasers (for T3's offset).
    lateral_fit: [[f64; LATERALS]; 2],
    /// +1 for lift modes, -1 for lateral and yaw, times the modal inertia.
    signed_inertia: [f64; 6],
    pids: [Pid; 6],
    actuators: [Actuator; MAGNETS],
    /// How the bogie is carried on what is left when magnets are lost.
    loss_plans: LossPlans,
    /// The lost magnets (bits) and the magnets whose gap reading is lost.
    lost: u8,
    lost_gap_readings: u8,
    /// Which controlled modes are still commanded.
    mode_on: [bool; 6],
}

/// Sets of magnets, one bit each (bit i: magnet i, 0-based).
const MASKS: usize = 1 << MAGNETS;

/// The controller's configuration for every set of lost magnets, worked
/// out at construction so that a loss in the loop is a copy.
///
/// Lost actuators (a dead coil or amplifier): T2's pseudo-inverse over the
/// magnets left. Lateral and yaw are then left to the passive guidance of
/// the magnets' reluctance (Eq. 2.21): their modal forces come from the
/// stagger's small lateral share of each lift (`r_i`), and T2 without one
/// magnet turns them into large opposing lifts. Twist is dropped too when
/// the magnets left cannot command it with heave, roll and pitch (three
/// of the four corners). Lost gap readings: T1 refitted without them, so
/// the modes are estimated from the gaps that are still believed.
struct LossPlans {
    /// By lost actuators: T2's pseudo-inverse, and the modes it commands.
    allocation: Box<[[[f64; 6]; MAGNETS]; MASKS]>,
    mode_on: Box<[[bool; 6]; MASKS]>,
    /// By lost gap readings: T1, and the modes it observes.
    t1: Box<[[[f64; T1_INPUTS]; 6]; MASKS]>,
    observed: Box<[[bool; 6]; MASKS]>,
}

/// Below this ratio of smallest to largest singular value a set of modes
/// is taken as not commandable (or observable) by the magnets left.
const MIN_SINGULAR_RATIO: f64 = 1e-6;

/// Whether `m` (rows x columns) has full row rank, judged by its singular values.
fn full_row_rank(m: &DMatrix<f64>) -> bool {
    if m.nrows() == 0 || m.ncols() < m.nrows() {
        return m.nrows() == 0;
    }
    let sv = m.clone().svd(false, false).singular_values;
    let max = sv.max();
    max > 0.0 && sv.min() / max > MIN_SINGULAR_RATIO
}

impl LossPlans {
    /// `t2` over the active magnets (`active`, in order) for `modes`; `obs`
    /// the measurements' sensitivities (T1's inverse) over the same.
    fn new(
        geometry: &Geometry,
        t2: &DMatrix<f64>,
        obs: &DMatrix<f64>,
        modes: &[Mode],
        active: &[usize],
        intact_allocation: [[f64; 6]; MAGNETS],
        intact_t1: [[f64; T1_INPUTS]; 6],
    ) -> Self {
        let n = modes.len();
        let mut plans = Self {
            allocation: Box::new([[[0.0; 6]; MAGNETS]; MASKS]),
            mode_on: Box::new([[false; 6]; MASKS]),
            t1: Box::new([[[0.0; T1_INPUTS]; 6]; MASKS]),
            observed: Box::new([[false; 6]; MASKS]),
        };
        for mask in 0..MASKS {
            let lost = |i: usize| mask & (1 << i) != 0;
            if mask == 0 {
                plans.allocation[0] = intact_allocation;
                plans.t1[0] = intact_t1;
                plans.mode_on[0][..n].fill(true);
                plans.observed[0][..n].fill(true);
                continue;
            }
            let left: Vec<usize> = (0..active.len()).filter(|&k| !lost(active[k])).collect();
            // Actuators: the rigid lift modes only.
            let keep: Vec<usize> = (0..n).filter(|&m| modes[m].is_rigid_lift_mode()).collect();
            let rows = |keep: &[usize]| {
                DMatrix::from_fn(keep.len(), left.len(), |r, c| t2[(keep[r], left[c])])
            };
            let sub = rows(&keep);
            let carried = (full_row_rank(&sub) && geometry.shares_the_weight_without(mask as u8))
                .then(|| sub.pseudo_inverse(1e-12).ok())
                .flatten();
            match carried {
                Some(pinv) => {
                    for (c, &k) in left.iter().enumerate() {
                        for (r, &m) in keep.iter().enumerate() {
                            plans.allocation[mask][active[k]][m] = pinv[(c, r)];
                        }
                    }
                    for &m in &keep {
                        plans.mode_on[mask][m] = true;
                    }
                }
                // The magnets left cannot share the weight (three of the
                // four corners): the daemon safes off on such a loss
                // (`unlandable_loss`); the intact allocation without the
                // lost magnets is only what this controller would do.
                None => {
                    plans.allocation[mask] = intact_allocation;
                    for (i, row) in plans.allocation[mask].iter_mut().enumerate() {
                        if lost(i) {
                            *row = [0.0; 6];
                        }
                    }
                    plans.mode_on[mask][..n].fill(true);
                }
            }
            // Readings: the gaps left and both lasers, every controlled mode
            // they still observe (the lasers always observe lateral and yaw).
            let readings: Vec<usize> = left
                .iter()
                .copied()
                .chain(active.len()..active.len() + LATERALS)
                .collect();
            let mut seen: Vec<usize> = (0..n).collect();
            let obs_of = |seen: &[usize]| {
                DMatrix::from_fn(readings.len(), seen.len(), |r, c| {
                    obs[(readings[r], seen[c])]
                })
            };
            if !full_row_rank(&obs_of(&seen).transpose()) {
                seen.retain(|&m| modes[m] != Mode::Twist);
            }
            if let Ok(pinv) = obs_of(&seen).pseudo_inverse(1e-12) {
                for &m in &seen {
                    plans.observed[mask][m] = true;
                }
                for (r, &m) in seen.iter().enumerate() {
                    for (c, &k) in readings.iter().enumerate() {
                        let slot = if k < active.len() {
                            active[k]
                        } else {
                            MAGNETS + k - active.len()
                        };
                        plans.t1[mask][m][slot] = pinv[(r, c)];
                    }
                }
            }
        }
        plans
    }
}

/// Copies a small nalgebra matrix into a fixed array, zero-padded.
fn to_array<const R: usize, const C: usize>(m: &DMatrix<f64>) -> [[f64; C]; R] {
    let mut a = [[0.0; C]; R];
    for r in 0..m.nrows().min(R) {
        for c in 0..m.ncols().min(C) {
            a[r][c] = m[(r, c)];
        }
    }
    a
}

impl Centralized {
    /// `t2` is T2 over the active magnets for `modes`; the caller has
    /// checked (gain-file validation) that both T1 and T2 have full rank.
    pub(crate) fn new(
        geometry: Geometry,
        front: FrontEnd,
        modes: &[Mode],
        pids: &[Pid],
        t2: DMatrix<f64>,
        actuator: Actuator,
    ) -> Result<Self, String> {
        let n = modes.len();
        let obs = geometry.observation(modes);
        let t1_active = obs
            .clone()
            .pseudo_inverse(1e-12)
            .map_err(|e| e.to_string())?;
        // Spread T1's gap columns back onto the six magnet slots.
        let active: Vec<usize> = geometry.active_indices().collect();
        let mut t1 = [[0.0; T1_INPUTS]; 6];
        for (m, row) in t1.iter_mut().enumerate().take(n) {
            for (k, &i) in active.iter().enumerate() {
                row[i] = t1_active[(m, k)];
            }
            for l in 0..LATERALS {
                row[MAGNETS + l] = t1_active[(m, active.len() + l)];
            }
        }
        let pinv = t2
            .clone()
            .pseudo_inverse(1e-12)
            .map_err(|e| e.to_string())?;
        let mut t2_pinv = [[0.0; 6]; MAGNETS];
        for (k, &i) in active.iter().enumerate() {
            for m in 0..n {
                t2_pinv[i][m] = pinv[(k, m)];
            }
        }
        let loss_plans = LossPlans::new(&geometry, &t2, &obs, modes, &active, t2_pinv, t1);
        let lasers = DMatrix::from_fn(LATERALS, 2, |l, c| {
            if c == 0 {
                1.0
            } else {
                geometry.laser_x_m[l]
            }
        });
        let lateral_fit =
            to_array::<2, LATERALS>(&lasers.pseudo_inverse(1e-12).map_err(|e| e.to_string())?);
        let mut mode_arr = [Mode::Heave; 6];
        let mut signed_inertia = [0.0; 6];
        let mut pid_arr = [pids[0]; 6];
        for (m, &mode) in modes.iter().enumerate() {
            mode_arr[m] = mode;
            let sign = if mode.is_lift_mode() { 1.0 } else { -1.0 };
            signed_inertia[m] = sign * geometry.inertia(mode);
            pid_arr[m] = pids[m];
        }
        Ok(Self {
            geometry,
            front,
            modes: mode_arr,
            mode_count: n,
            t1,
            t2_pinv,
            lateral_fit,
            signed_inertia,
            pids: pid_arr,
            actuators: [actuator; MAGNETS],
            loss_plans,
            lost: 0,
            lost_gap_readings: 0,
            mode_on: [true; 6],
        })
    }

    /// The controlled modes from the filtered measurements (T1).
    fn measured_modes(&self, out: &mut [f64; 6]) {
        let f = &self.front;
        for (m, row) in self.t1.iter().enumerate().take(self.mode_count) {
            let mut v = 0.0;
            for i in 0..MAGNETS {
                v += row[i] * f.gap_m[i];
            }
            for l in 0..LATERALS {
                v += row[MAGNETS + l] * f.lateral_m[l];
            }
            out[m] = v;
        }
    }

    /// The mode commands: the gap setpoints through T1, plus the lateral
    /// and yaw setpoints.
    fn commanded_modes(&self, sp: &Setpoints, out: &mut [f64; 6]) {
        for m in 0..self.mode_count {
            let mut v = 0.0;
            for i in 0..MAGNETS {
                v += self.t1[m][i] * sp.gap_m[i];
            }
            v += match self.modes[m] {
                Mode::Lateral => sp.lateral_m,
                Mode::Yaw => sp.yaw_rad,
                _ => 0.0,
            };
            out[m] = v;
        }
    }

    /// The bogie's lateral displacement and yaw from the lasers.
    fn lateral_and_yaw(&self) -> (f64, f64) {
        let l = &self.front.lateral_m;
        let fit = &self.lateral_fit;
        (
            fit[0][0] * l[0] + fit[0][1] * l[1],
            fit[1][0] * l[0] + fit[1][1] * l[1],
        )
    }
}

impl Controller for Centralized {
    fn reset(&mut self, m: &Measurements, _sp: &Setpoints) {
        self.front.reset(m);
        let mut measured = [0.0; 6];
        self.measured_modes(&mut measured);
        for k in 0..self.mode_count {
            self.pids[k].reset(measured[k], measured[k], 0.0);
        }
        for i in 0..MAGNETS {
            self.actuators[i].reset(self.front.flux_wb[i]);
        }
    }

    fn step(&mut self, m: &Measurements, sp: &Setpoints) -> Commands {
        self.front.step(m);
        let mut measured = [0.0; 6];
        let mut commanded = [0.0; 6];
        self.measured_modes(&mut measured);
        self.commanded_modes(sp, &mut commanded);
        let g = &self.geometry;
        let mut modal_force = [0.0; 6];
        for k in 0..self.mode_count {
            if !self.mode_on[k] {
                continue;
            }
            let held = sp.lateral_held && !self.modes[k].is_lift_mode();
            let accel = if held {
                self.pids[k].track(measured[k])
            } else {
                self.pids[k].step(measured[k], commanded[k])
            };
            modal_force[k] = self.signed_inertia[k] * accel;
            if self.modes[k] == Mode::Heave {
                modal_force[k] += g.mass_kg * g.gravity_m_s2;
            }
        }
        let (lateral_m, yaw_rad) = self.lateral_and_yaw();
        let mut out = Commands::default();
        for i in 0..MAGNETS {
            if !g.active[i] || self.lost & (1 << i) != 0 {
                continue;
            }
            let mut force_n = 0.0;
            for k in 0..self.mode_count {
                force_n += self.t2_pinv[i][k] * modal_force[k];
            }
            let offset_m = lateral_m + yaw_rad * g.x_m[i] + g.stagger_m[i];
            out.current_command_a[i] = self.actuators[i].current_command_a(
                force_n,
                self.front.gap_m[i],
                offset_m,
                self.front.flux_wb[i],
            );
        }
        out
    }

    fn active(&self) -> [bool; MAGNETS] {
        self.geometry.active
    }

    fn has_flux_loop(&self) -> bool {
        (0..MAGNETS).any(|i| self.geometry.active[i] && self.actuators[i].has_flux_loop())
    }

    /// The magnets left carry the modes they can still command and the
    /// gaps left observe ([`LossPlans`]); a new fit of the modes rebases
    /// each PID on its estimate (no kick).
    fn lose(&mut self, i: usize, loss: Loss) {
        if i >= MAGNETS || !self.geometry.active[i] {
            return;
        }
        let bit = 1u8 << i;
        match loss {
            Loss::FluxReading => {
                self.actuators[i].drop_flux_loop();
                return;
            }
            Loss::Actuator if self.lost & bit == 0 => {
                self.lost |= bit;
                self.t2_pinv = self.loss_plans.allocation[self.lost as usize];
            }
            Loss::GapReading if self.lost_gap_readings & bit == 0 => {
                self.lost_gap_readings |= bit;
                self.t1 = self.loss_plans.t1[self.lost_gap_readings as usize];
                let mut measured = [0.0; 6];
                self.measured_modes(&mut measured);
                for k in 0..self.mode_count {
                    self.pids[k].rebase(measured[k]);
                }
            }
            _ => return,
        }
        let plans = &self.loss_plans;
        for k in 0..self.mode_count {
            self.mode_on[k] = plans.mode_on[self.lost as usize][k]
                && plans.observed[self.lost_gap_readings as usize][k];
        }
    }

    fn drop_flux_loop(&mut self) {
        for a in &mut self.actuators {
            a.drop_flux_loop();
        }
    }

    fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        self.front.visit_state(f);
        for p in self.pids.iter_mut().take(self.mode_count) {
            p.visit_state(f);
        }
        for i in 0..MAGNETS {
            if self.geometry.active[i] {
                self.actuators[i].visit_state(f);
            }
        }
    }

    fn visit_loops(&mut self, f: &mut dyn FnMut(LoopId, &mut LoopTap)) {
        for k in 0..self.mode_count {
            f(LoopId::Mode(self.modes[k]), self.pids[k].tap());
        }
        for i in 0..MAGNETS {
            if self.geometry.active[i] {
                if let Some(tap) = self.actuators[i].flux_tap() {
                    f(LoopId::Flux(i), tap);
                }
            }
        }
    }
}
