//! The 2-DOF staggered magnet pair under an inverted-U rail (Sec. 2.3,
//! Eq. 2.22-2.36): heave `z` and lateral `y` of a mass carried by two
//! magnets staggered by `+-Delta`, each behind its amplifier, optionally
//! with one flexible mode (a secondary mass on a spring, Fig. 2.13, Eq.
//! 2.36). The forces, the inductance and the flux are those of the
//! simulator (`MagnetModel`); the linear model is the Jacobian of these
//! equations by central differences (Eq. 3.1), so it needs no
//! transcription of Eq. 3.3-3.18 (ERRATA.md: several typos there).
//!
//! Two input sets, as the dissertation compares them:
//! - decentralized (Sec. 3.3): the two current commands `Ic1, Ic2`;
//! - centralized (Sec. 3.4): the modal forces `F_h, F_l` through T2's
//!   inverse (Eq. 3.28, with this pair's lateral row `r_i = Fy_i / Fz_i`)
//!   and T3, the force law inverted at the measured gap and offset
//!   (Eq. 3.31, linearized), which cancels the negative spring (Eq. 3.34).
//!
//! Outputs: `z` and `y` (Eq. 3.2's C), or with their rates for PD loops.

use maglev_calibration::{BogieParams, MagnetModel};
use nalgebra::{DMatrix, DVector};

use crate::lti::StateSpace;

/// The pair's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairConfig {
    /// Total mass (kg): 1000 kg in Sec. 3.5.3.
    pub mass_kg: f64,
    /// The flexible case: the secondary mass as a fraction of the total,
    /// on a spring tuned to `flex_freq_hz` (Sec. 3.3.3: one tenth of the
    /// primary, so 1/11 of the total; Sec. 3.5.3: 200 of 1000 kg).
    pub secondary_fraction: Option<f64>,
    pub flex_freq_hz: f64,
    pub flex_damping_ratio: f64,
    /// Stagger `Delta` (m): magnet 1 at `+Delta`, magnet 2 at `-Delta`.
    pub stagger_m: f64,
    /// Operating point: gap and lateral offset (m).
    pub gap_m: f64,
    pub lateral_m: f64,
}

impl PairConfig {
    /// The dissertation's pair (Sec. 3.5.3) with the bogie's magnets, at
    /// its nominal gap, rigid; `stagger_m` as given.
    pub fn dissertation(params: &BogieParams, stagger_m: f64) -> Self {
        let twist = params.flexible_modes.modes.first();
        Self {
            mass_kg: 1000.0,
            secondary_fraction: None,
            flex_freq_hz: twist.map_or(12.19, |m| m.freq_hz),
            flex_damping_ratio: params.flexible_modes.damping_ratio,
            stagger_m,
            gap_m: params.gap.nominal_m,
            lateral_m: 0.0,
        }
    }

    pub fn flexible(self, secondary_fraction: f64) -> Self {
        Self {
            secondary_fraction: Some(secondary_fraction),
            ..self
        }
    }
}

/// Which inputs the model takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairScheme {
    Decentralized,
    Centralized,
}

/// The nonlinear pair.
#[derive(Debug, Clone)]
pub struct Pair {
    pub config: PairConfig,
    magnet: MagnetModel,
    gravity: f64,
    amp_gain: f64,
    resistance: f64,
    eddy: f64,
    /// Operating currents of magnets 1 and 2 (A).
    pub current_a: [f64; 2],
}

const Z: usize = 0;
const ZD: usize = 1;
const Y: usize = 2;
const YD: usize = 3;
const I1: usize = 4;

impl Pair {
    pub fn new(params: &BogieParams, config: PairConfig) -> Self {
        let magnet = MagnetModel::new(&params.magnet);
        let g = params.vehicle.gravity_m_s2;
        let share = config.mass_kg * g / 2.0;
        let offsets = [
            config.lateral_m + config.stagger_m,
            config.lateral_m - config.stagger_m,
        ];
        let current_a = offsets.map(|u| magnet.current_for_lift_a(share, config.gap_m, u));
        Self {
            config,
            magnet,
            gravity: g,
            amp_gain: params.amplifier.gain_v_per_a,
            resistance: params.magnet.coil_resistance_ohm,
            eddy: params.magnet.eddy_lateral_damping_n_s_per_m,
            current_a,
        }
    }

    pub fn is_flexible(&self) -> bool {
        self.config.secondary_fraction.is_some()
    }

    pub fn states(&self) -> usize {
        if self.is_flexible() {
            8
        } else {
            6
        }
    }

    fn state_names(&self) -> Vec<String> {
        let mut v: Vec<String> = ["z", "z'", "y", "y'", "I1", "I2"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        if self.is_flexible() {
            v.extend(["q".to_string(), "q'".to_string()]);
        }
        v
    }

    /// The operating point's current commands.
    pub fn command_a(&self) -> [f64; 2] {
        let k = (self.amp_gain + self.resistance) / self.amp_gain;
        self.current_a.map(|i| i * k)
    }

    /// The magnets' offsets from their rail for lateral deviation `dy`.
    fn offsets(&self, dy: f64) -> [f64; 2] {
        let y = self.config.lateral_m + dy;
        [y + self.config.stagger_m, y - self.config.stagger_m]
    }

    /// `dx/dt` (x: deviations from the operating point but the currents,
    /// which are absolute) for current commands `ic` (Eq. 2.35-2.36 with
    /// ERRATA's `+I z'/z`).
    pub fn rhs(&self, x: &DVector<f64>, ic: [f64; 2]) -> DVector<f64> {
        let c = &self.config;
        let m = &self.magnet;
        let z = c.gap_m + x[Z];
        let u = self.offsets(x[Y]);
        let mut dx = DVector::zeros(self.states());
        let (mut lift, mut lateral) = (0.0, 0.0);
        for k in 0..2 {
            let i = x[I1 + k];
            lift += m.lift_force_n(i, z, u[k]);
            lateral += m.lateral_force_n(i, z, u[k]) - self.eddy * x[YD];
            dx[I1 + k] = (self.amp_gain * (ic[k] - i) - self.resistance * i)
                / m.inductance_h(z, u[k])
                + i * x[ZD] / z;
        }
        dx[Z] = x[ZD];
        dx[Y] = x[YD];
        dx[YD] = lateral / c.mass_kg;
        match c.secondary_fraction {
            None => dx[ZD] = self.gravity - lift / c.mass_kg,
            Some(f) => {
                let (m1, m2) = (f * c.mass_kg, (1.0 - f) * c.mass_kg);
                let w = 2.0 * std::f64::consts::PI * c.flex_freq_hz;
                let (kappa, damping) = (m1 * w * w, 2.0 * c.flex_damping_ratio * m1 * w);
                // The spring carries the secondary's weight at rest.
                let spring = m1 * self.gravity + kappa * (x[6] - x[Z]) + damping * (x[7] - x[ZD]);
                dx[ZD] = (m2 * self.gravity - lift + spring) / m2;
                dx[6] = x[7];
                dx[7] = (m1 * self.gravity - spring) / m1;
            }
        }
        dx
    }

    fn equilibrium(&self) -> DVector<f64> {
        let mut x = DVector::zeros(self.states());
        x[I1] = self.current_a[0];
        x[I1 + 1] = self.current_a[1];
        x
    }

    /// `(A, B)` with the current commands as inputs, by central differences.
    pub fn jacobians(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.states();
        let x0 = self.equilibrium();
        let ic0 = self.command_a();
        let mut a = DMatrix::zeros(n, n);
        for j in 0..n {
            let h = 1e-6 * x0[j].abs().max(1e-3);
            let (mut xp, mut xm) = (x0.clone(), x0.clone());
            xp[j] += h;
            xm[j] -= h;
            a.set_column(j, &((self.rhs(&xp, ic0) - self.rhs(&xm, ic0)) / (2.0 * h)));
        }
        let mut b = DMatrix::zeros(n, 2);
        for k in 0..2 {
            let (mut up, mut um) = (ic0, ic0);
            up[k] += 1e-4;
            um[k] -= 1e-4;
            b.set_column(k, &((self.rhs(&x0, up) - self.rhs(&x0, um)) / 2e-4));
        }
        (a, b)
    }

    /// T2 of the pair: magnet lift forces to (heave force, lateral force).
    pub fn t2(&self) -> DMatrix<f64> {
        let u = self.offsets(0.0);
        let z = self.config.gap_m;
        let r: Vec<f64> = (0..2)
            .map(|k| {
                let i = self.current_a[k];
                self.magnet.lateral_force_n(i, z, u[k]) / self.magnet.lift_force_n(i, z, u[k])
            })
            .collect();
        DMatrix::from_row_slice(2, 2, &[1.0, 1.0, r[0], r[1]])
    }

    /// The linear model: `with_rates` adds z' and y' to the outputs.
    pub fn model(&self, scheme: PairScheme, with_rates: bool) -> StateSpace {
        let (mut a, b) = self.jacobians();
        let n = self.states();
        let outs: &[usize] = if with_rates { &[Z, ZD, Y, YD] } else { &[Z, Y] };
        let c = DMatrix::from_fn(
            outs.len(),
            n,
            |r, col| if col == outs[r] { 1.0 } else { 0.0 },
        );
        let out_names = outs
            .iter()
            .map(|&k| self.state_names()[k].clone())
            .collect();
        let b = match scheme {
            PairScheme::Decentralized => b,
            PairScheme::Centralized => {
                // T3 linearized: dIc_i = (K_A+R)/K_A (df_i - kz_i dz - ku_i dy) / ki_i.
                let amp = (self.amp_gain + self.resistance) / self.amp_gain;
                let u = self.offsets(0.0);
                let mut feedback = DMatrix::zeros(2, n);
                let mut scale = DMatrix::zeros(2, 2);
                for k in 0..2 {
                    let g = self
                        .magnet
                        .lift_gradients(self.current_a[k], self.config.gap_m, u[k]);
                    let per_force = amp / g.dforce_dcurrent_n_per_a;
                    scale[(k, k)] = per_force;
                    feedback[(k, Z)] = -per_force * g.dforce_dgap_n_per_m;
                    feedback[(k, Y)] = -per_force * g.dforce_dlateral_n_per_m;
                }
                a += &b * feedback;
                let t2_inv = self
                    .t2()
                    .try_inverse()
                    .unwrap_or_else(|| DMatrix::zeros(2, 2));
                &b * scale * t2_inv
            }
        };
        let inputs = match scheme {
            PairScheme::Decentralized => vec!["Ic1".to_string(), "Ic2".to_string()],
            PairScheme::Centralized => vec!["F_h".to_string(), "F_l".to_string()],
        };
        StateSpace::continuous(a, b, c, [self.state_names(), inputs, out_names])
    }

    /// PD gains (per unit mass: `kp` 1/s^2, `kd` 1/s) for heave and lateral
    /// and the output feedback `u = K [z, z', y, y']` of `scheme` (Eq. 3.20
    /// and 3.33), as the MIMO root loci scale it (Eq. 2.45).
    pub fn pd_feedback(
        &self,
        scheme: PairScheme,
        heave: [f64; 2],
        lateral: [f64; 2],
    ) -> DMatrix<f64> {
        let m = self.config.mass_kg;
        match scheme {
            PairScheme::Decentralized => {
                // Each magnet's current from the gap (Eq. 3.20): half the
                // mass per magnet, force to current by the linearized law.
                let amp = (self.amp_gain + self.resistance) / self.amp_gain;
                let u = self.offsets(0.0);
                let mut k = DMatrix::zeros(2, 4);
                for i in 0..2 {
                    let g = self
                        .magnet
                        .lift_gradients(self.current_a[i], self.config.gap_m, u[i]);
                    let per_accel = amp * 0.5 * m / g.dforce_dcurrent_n_per_a;
                    k[(i, 0)] = per_accel * heave[0];
                    k[(i, 1)] = per_accel * heave[1];
                }
                k
            }
            PairScheme::Centralized => DMatrix::from_row_slice(
                2,
                4,
                &[
                    m * heave[0],
                    m * heave[1],
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    -m * lateral[0],
                    -m * lateral[1],
                ],
            ),
        }
    }
}
