//! The bogie linearized at an operating point (Eq. 2.14 generalized to the
//! whole bogie as in Eq. 3.2 and 4.16), in the simulator's coordinates, and
//! the nonlinear equations it comes from, so the two can be cross-checked
//! (ERRATA.md: every linearization against central finite differences).
//!
//! State `x` (24): positions `p = [z, phi, theta, q_1..q_4, y, psi]`, their
//! velocities, and the six coil currents. Input: the six current commands.
//! Outputs (14): six gaps, the two lasers, six Hall flux densities.
//!
//! Nonlinear model (the simulator's conventions; contacts and the bus
//! voltage limit left out, they are inactive at the operating point):
//! - `gap_i = z0 + z + phi y_i - theta x_i + sum_k shape_k,i q_k`,
//!   `u_i = y + psi x_i + s_i`;
//! - lift `F_i` (Eq. 2.20) and lateral force `Fy_i` (Eq. 2.21), weight
//!   shares `W_i`: `m z'' = sum (W_i - F_i)`, `Ixx phi'' = sum y_i (W_i -
//!   F_i)`, `Iyy theta'' = -sum x_i (W_i - F_i)`, `q_k'' + 2 zeta w_k q_k' +
//!   w_k^2 q_k = sum shape_k,i (W_i - F_i)` (Eq. 4.14), `m y'' = sum (Fy_i -
//!   c u_i')`, `Izz psi'' = sum x_i (Fy_i - c u_i')`;
//!   (The simulator puts the weight on heave alone and no gravity on the
//!   flexible modes, so its equilibrium carries a static bending of a few
//!   tens of micrometres; the Jacobians are the same.)
//! - currents `dI/dt = (K_A (Ic - I) - R I) / L(z, u) + I z'/z` (Eq. 2.7 and
//!   2.35; Eq. 2.34 and 4.22 print the wrong sign of the last term, ERRATA.md).

use std::f64::consts::PI;

use maglev_calibration::{BogieParams, MagnetModel};
use nalgebra::{DMatrix, DVector};

use crate::geometry::Geometry;
use crate::types::{LATERALS, MAGNETS};

/// Number of generalized coordinates: five rigid and four flexible.
pub const COORDS: usize = 9;
/// Number of plant states.
pub const STATES: usize = 2 * COORDS + MAGNETS;
/// Number of measured outputs.
pub const OUTPUTS: usize = 2 * MAGNETS + LATERALS;
/// Index of lateral y and yaw psi among the coordinates.
pub const Y_INDEX: usize = 7;
pub const PSI_INDEX: usize = 8;

/// Partial derivatives of the lateral force `Fy = -s(I, z) eps(z, u)`,
/// `s = c I^2 / z^2` (Eq. 2.21), in N/A, N/m, N/m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateralGradients {
    pub dcurrent_n_per_a: f64,
    pub dgap_n_per_m: f64,
    pub dlateral_n_per_m: f64,
}

/// Analytic derivatives of Eq. 2.21:
/// `d eps/dz = (2/(pi W)) (atan(u/z) - u z/(z^2+u^2))`,
/// `d eps/du = (2/(pi W)) z^2/(z^2+u^2)`.
pub fn lateral_gradients(
    m: &MagnetModel,
    current_a: f64,
    gap_m: f64,
    lateral_m: f64,
) -> LateralGradients {
    let (z, u) = (gap_m, lateral_m);
    let fy = m.lateral_force_n(current_a, z, u);
    let k = 2.0 / (PI * m.pole_width_m);
    let r2 = z * z + u * u;
    let eps = m.epsilon(z, u);
    // s = -fy / eps when eps != 0; compute it from the lift law instead.
    let s = m.lift_force_n(current_a, z, u) / m.rho(z, u);
    LateralGradients {
        dcurrent_n_per_a: if current_a != 0.0 {
            2.0 * fy / current_a
        } else {
            0.0
        },
        dgap_n_per_m: -(-2.0 * s / z * eps + s * k * ((u / z).atan() - u * z / r2)),
        dlateral_n_per_m: -s * k * z * z / r2,
    }
}

/// Partial derivatives of the flux density of Eq. 4.25, `B = b I (1/z +
/// (2/(pi W)) h(u/z))`, `h(v) = 1 + ln(1+v^2)/2 - v atan v`, `h'(v) = -atan v`.
pub fn flux_density_gradients(
    m: &MagnetModel,
    current_a: f64,
    gap_m: f64,
    lateral_m: f64,
) -> [f64; 3] {
    let (z, u) = (gap_m, lateral_m);
    let k = 2.0 / (PI * m.pole_width_m);
    let b_over_bracket = m.flux_density_t(1.0, z, u) / (1.0 / z + k * h_bracket(u / z));
    let v = u / z;
    [
        m.flux_density_t(1.0, z, u),
        b_over_bracket * current_a * (-1.0 / (z * z) + k * v.atan() * u / (z * z)),
        b_over_bracket * current_a * (-k * v.atan() / z),
    ]
}

fn h_bracket(v: f64) -> f64 {
    1.0 + 0.5 * (1.0 + v * v).ln() - v * v.atan()
}

/// Where the bogie is linearized: every gap at `gap_m`, no lateral offset
/// beyond the stagger, each active magnet carrying its weight share.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatingPoint {
    pub gap_m: f64,
    pub current_a: [f64; MAGNETS],
    pub current_command_a: [f64; MAGNETS],
    pub flux_density_t: [f64; MAGNETS],
    pub weight_n: [f64; MAGNETS],
}

/// The nonlinear bogie of the module doc, for one geometry.
#[derive(Debug, Clone)]
pub struct NonlinearBogie {
    pub geometry: Geometry,
    pub magnet: MagnetModel,
    /// `d gap_i / d p_j`.
    gap_rows: [[f64; COORDS]; MAGNETS],
    mass: [f64; COORDS],
    flex_omega: [f64; 4],
    flex_zeta: f64,
    eddy_n_s_per_m: f64,
    amp_gain_v_per_a: f64,
    resistance_ohm: f64,
    nominal_gap_m: f64,
}

impl NonlinearBogie {
    pub fn new(
        params: &BogieParams,
        geometry: Geometry,
        nominal_gap_m: f64,
    ) -> Result<Self, String> {
        let modes = &params.flexible_modes.modes;
        if modes.len() != 4 {
            return Err(format!(
                "the linear model has 4 flexible modes, the parameter file {}",
                modes.len()
            ));
        }
        let mut gap_rows = [[0.0; COORDS]; MAGNETS];
        for (i, row) in gap_rows.iter_mut().enumerate() {
            row[0] = 1.0;
            row[1] = geometry.y_m[i];
            row[2] = -geometry.x_m[i];
            for (k, mode) in modes.iter().enumerate() {
                row[3 + k] = mode.shape[i];
            }
        }
        let v = &params.vehicle;
        let mut flex_omega = [0.0; 4];
        for (k, mode) in modes.iter().enumerate() {
            flex_omega[k] = 2.0 * PI * mode.freq_hz;
        }
        Ok(Self {
            geometry,
            magnet: MagnetModel::new(&params.magnet),
            gap_rows,
            mass: [
                v.mass_kg,
                v.inertia_kg_m2.xx,
                v.inertia_kg_m2.yy,
                1.0,
                1.0,
                1.0,
                1.0,
                v.mass_kg,
                v.inertia_kg_m2.zz,
            ],
            flex_omega,
            flex_zeta: params.flexible_modes.damping_ratio,
            eddy_n_s_per_m: params.magnet.eddy_lateral_damping_n_s_per_m,
            amp_gain_v_per_a: params.amplifier.gain_v_per_a,
            resistance_ohm: params.magnet.coil_resistance_ohm,
            nominal_gap_m,
        })
    }

    pub fn gap_row(&self, i: usize) -> &[f64; COORDS] {
        &self.gap_rows[i]
    }

    /// The operating point with every gap at the nominal gap.
    pub fn operating_point(&self) -> OperatingPoint {
        let g = &self.geometry;
        let z = self.nominal_gap_m;
        let mut op = OperatingPoint {
            gap_m: z,
            current_a: [0.0; MAGNETS],
            current_command_a: [0.0; MAGNETS],
            flux_density_t: [0.0; MAGNETS],
            weight_n: [0.0; MAGNETS],
        };
        let ka = self.amp_gain_v_per_a;
        for i in g.active_indices() {
            op.weight_n[i] = g.mass_share_kg[i] * g.gravity_m_s2;
            op.current_a[i] = self
                .magnet
                .current_for_lift_a(op.weight_n[i], z, g.stagger_m[i]);
            op.current_command_a[i] = op.current_a[i] * (ka + self.resistance_ohm) / ka;
            op.flux_density_t[i] = self
                .magnet
                .flux_density_t(op.current_a[i], z, g.stagger_m[i]);
        }
        op
    }

    /// The equilibrium state (positions and velocities zero, currents at op).
    pub fn equilibrium_state(&self, op: &OperatingPoint) -> DVector<f64> {
        let mut x = DVector::zeros(STATES);
        for i in 0..MAGNETS {
            x[2 * COORDS + i] = op.current_a[i];
        }
        x
    }

    fn gap_and_offset(&self, x: &DVector<f64>, i: usize) -> (f64, f64, f64, f64) {
        let row = &self.gap_rows[i];
        let mut gap = self.nominal_gap_m;
        let mut gap_rate = 0.0;
        for j in 0..COORDS {
            gap += row[j] * x[j];
            gap_rate += row[j] * x[COORDS + j];
        }
        let xi = self.geometry.x_m[i];
        let u = x[Y_INDEX] + xi * x[PSI_INDEX] + self.geometry.stagger_m[i];
        let u_rate = x[COORDS + Y_INDEX] + xi * x[COORDS + PSI_INDEX];
        (gap, gap_rate, u, u_rate)
    }

    /// `dx/dt` for state `x` and current commands `ic`, with weight shares `w`.
    pub fn rhs(&self, x: &DVector<f64>, ic: &[f64; MAGNETS], w: &[f64; MAGNETS]) -> DVector<f64> {
        let mut dx = DVector::zeros(STATES);
        let mut q = [0.0; COORDS];
        for i in 0..MAGNETS {
            let (gap, gap_rate, u, u_rate) = self.gap_and_offset(x, i);
            let current = x[2 * COORDS + i];
            let lift = self.magnet.lift_force_n(current, gap, u);
            let lat = self.magnet.lateral_force_n(current, gap, u) - self.eddy_n_s_per_m * u_rate;
            for (qj, row) in q.iter_mut().zip(&self.gap_rows[i]).take(7) {
                *qj += row * (w[i] - lift);
            }
            q[Y_INDEX] += lat;
            q[PSI_INDEX] += self.geometry.x_m[i] * lat;
            let l = self.magnet.inductance_h(gap, u);
            dx[2 * COORDS + i] =
                (self.amp_gain_v_per_a * (ic[i] - current) - self.resistance_ohm * current) / l
                    + current * gap_rate / gap;
        }
        for j in 0..COORDS {
            dx[j] = x[COORDS + j];
            let mut acc = q[j] / self.mass[j];
            if (3..7).contains(&j) {
                let w = self.flex_omega[j - 3];
                acc -= 2.0 * self.flex_zeta * w * x[COORDS + j] + w * w * x[j];
            }
            dx[COORDS + j] = acc;
        }
        dx
    }

    /// The measured outputs for state `x`.
    pub fn outputs(&self, x: &DVector<f64>) -> DVector<f64> {
        let mut y = DVector::zeros(OUTPUTS);
        for i in 0..MAGNETS {
            let (gap, _, u, _) = self.gap_and_offset(x, i);
            y[i] = gap;
            y[MAGNETS + LATERALS + i] = self.magnet.flux_density_t(x[2 * COORDS + i], gap, u);
        }
        for l in 0..LATERALS {
            y[MAGNETS + l] = x[Y_INDEX] + self.geometry.laser_x_m[l] * x[PSI_INDEX];
        }
        y
    }

    /// The analytic linearization `(A, B, C)` at `op` (Eq. 2.12-2.14 with
    /// the lateral terms of Eq. 2.21 and 4.30-4.33, derived, not copied).
    pub fn linearize(&self, op: &OperatingPoint) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let n = STATES;
        let mut a = DMatrix::zeros(n, n);
        let mut b = DMatrix::zeros(n, MAGNETS);
        let mut c = DMatrix::zeros(OUTPUTS, n);
        let z = op.gap_m;
        let ka = self.amp_gain_v_per_a;
        for j in 0..COORDS {
            a[(j, COORDS + j)] = 1.0;
        }
        for k in 0..4 {
            let w = self.flex_omega[k];
            a[(COORDS + 3 + k, 3 + k)] -= w * w;
            a[(COORDS + 3 + k, COORDS + 3 + k)] -= 2.0 * self.flex_zeta * w;
        }
        for i in 0..MAGNETS {
            let s = self.geometry.stagger_m[i];
            let xi = self.geometry.x_m[i];
            let i0 = op.current_a[i];
            let lift = self.magnet.lift_gradients(i0, z, s);
            let lat = lateral_gradients(&self.magnet, i0, z, s);
            let row = &self.gap_rows[i];
            let mut u_row = [0.0; COORDS];
            u_row[Y_INDEX] = 1.0;
            u_row[PSI_INDEX] = xi;
            let ci = 2 * COORDS + i;
            let (ki, kz, ky) = if i0 > 0.0 {
                (
                    lift.dforce_dcurrent_n_per_a,
                    lift.dforce_dgap_n_per_m,
                    lift.dforce_dlateral_n_per_m,
                )
            } else {
                (0.0, 0.0, 0.0)
            };
            for j in 0..COORDS {
                // Generalized force from this magnet: -row^T dF + u_row^T dFy.
                let gen = |dz: f64, du: f64| -row[j] * dz + u_row[j] * du;
                for k in 0..COORDS {
                    let d_lift = kz * row[k] + ky * u_row[k];
                    let d_lat = lat.dgap_n_per_m * row[k] + lat.dlateral_n_per_m * u_row[k];
                    a[(COORDS + j, k)] += gen(d_lift, d_lat) / self.mass[j];
                    a[(COORDS + j, COORDS + k)] -=
                        u_row[j] * self.eddy_n_s_per_m * u_row[k] / self.mass[j];
                }
                a[(COORDS + j, ci)] += gen(ki, lat.dcurrent_n_per_a) / self.mass[j];
            }
            let l0 = self.magnet.inductance_h(z, s);
            a[(ci, ci)] = -(ka + self.resistance_ohm) / l0;
            b[(ci, i)] = ka / l0;
            for k in 0..COORDS {
                a[(ci, COORDS + k)] = i0 / z * row[k];
            }
            let db = flux_density_gradients(&self.magnet, i0, z, s);
            for k in 0..COORDS {
                c[(i, k)] = row[k];
                c[(MAGNETS + LATERALS + i, k)] = db[1] * row[k] + db[2] * u_row[k];
            }
            c[(MAGNETS + LATERALS + i, ci)] = db[0];
        }
        for l in 0..LATERALS {
            c[(MAGNETS + l, Y_INDEX)] = 1.0;
            c[(MAGNETS + l, PSI_INDEX)] = self.geometry.laser_x_m[l];
        }
        (a, b, c)
    }

    /// `(A, B, C)` by central differences of [`rhs`](Self::rhs) and
    /// [`outputs`](Self::outputs), for the cross-check.
    pub fn jacobians(&self, op: &OperatingPoint) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let x0 = self.equilibrium_state(op);
        let mut a = DMatrix::zeros(STATES, STATES);
        let mut c = DMatrix::zeros(OUTPUTS, STATES);
        for j in 0..STATES {
            let h = 1e-7 * x0[j].abs().max(1e-3);
            let mut xp = x0.clone();
            let mut xm = x0.clone();
            xp[j] += h;
            xm[j] -= h;
            let d = (self.rhs(&xp, &op.current_command_a, &op.weight_n)
                - self.rhs(&xm, &op.current_command_a, &op.weight_n))
                / (2.0 * h);
            a.set_column(j, &d);
            let dy = (self.outputs(&xp) - self.outputs(&xm)) / (2.0 * h);
            c.set_column(j, &dy);
        }
        let mut b = DMatrix::zeros(STATES, MAGNETS);
        for i in 0..MAGNETS {
            let h = 1e-6;
            let mut up = op.current_command_a;
            let mut um = op.current_command_a;
            up[i] += h;
            um[i] -= h;
            let d =
                (self.rhs(&x0, &up, &op.weight_n) - self.rhs(&x0, &um, &op.weight_n)) / (2.0 * h);
            b.set_column(i, &d);
        }
        (a, b, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bogie(staggered: bool, ids: &[usize]) -> NonlinearBogie {
        let p = BogieParams::odu_bogie().unwrap();
        let g = Geometry::new(&p, ids, staggered).unwrap();
        NonlinearBogie::new(&p, g, p.gap.nominal_m).unwrap()
    }

    fn central(f: &dyn Fn(f64) -> f64, x: f64, h: f64) -> f64 {
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    #[test]
    fn force_and_flux_gradients_match_central_differences_of_the_laws() {
        let p = BogieParams::odu_bogie().unwrap();
        let m = MagnetModel::new(&p.magnet);
        for &(i, z, u) in &[
            (12.33, 0.010, 0.0),
            (15.5, 0.010, 0.0075),
            (14.0, 0.012, -0.015),
            (20.0, 0.019, 0.002),
        ] {
            let lift = m.lift_gradients(i, z, u);
            let lat = lateral_gradients(&m, i, z, u);
            let b = flux_density_gradients(&m, i, z, u);
            let checks = [
                (
                    lift.dforce_dgap_n_per_m,
                    central(&|v| m.lift_force_n(i, v, u), z, 1e-7),
                ),
                (
                    lift.dforce_dcurrent_n_per_a,
                    central(&|v| m.lift_force_n(v, z, u), i, 1e-5),
                ),
                (
                    lift.dforce_dlateral_n_per_m,
                    central(&|v| m.lift_force_n(i, z, v), u, 1e-7),
                ),
                (
                    lat.dgap_n_per_m,
                    central(&|v| m.lateral_force_n(i, v, u), z, 1e-7),
                ),
                (
                    lat.dcurrent_n_per_a,
                    central(&|v| m.lateral_force_n(v, z, u), i, 1e-5),
                ),
                (
                    lat.dlateral_n_per_m,
                    central(&|v| m.lateral_force_n(i, z, v), u, 1e-7),
                ),
                (b[0], central(&|v| m.flux_density_t(v, z, u), i, 1e-5)),
                (b[1], central(&|v| m.flux_density_t(i, v, u), z, 1e-7)),
                (b[2], central(&|v| m.flux_density_t(i, z, v), u, 1e-7)),
            ];
            for (k, (analytic, numeric)) in checks.iter().enumerate() {
                let scale = analytic.abs().max(numeric.abs()).max(1e-9);
                assert!(
                    (analytic - numeric).abs() / scale < 1e-5,
                    "check {k} at ({i}, {z}, {u}): {analytic} vs {numeric}"
                );
            }
        }
    }

    #[test]
    fn analytic_linear_model_matches_jacobians_of_the_nonlinear_bogie() {
        for (staggered, ids) in [
            (false, &[1, 2, 3, 4, 5, 6][..]),
            (true, &[1, 2, 3, 4, 5, 6][..]),
            (true, &[1, 2, 5, 6][..]),
        ] {
            let b = bogie(staggered, ids);
            let op = b.operating_point();
            // The operating point is an equilibrium.
            let x0 = b.equilibrium_state(&op);
            let dx = b.rhs(&x0, &op.current_command_a, &op.weight_n);
            assert!(dx.amax() < 1e-9, "not an equilibrium: {}", dx.amax());
            let (a, bm, c) = b.linearize(&op);
            let (an, bn, cn) = b.jacobians(&op);
            for (name, x, y) in [("A", &a, &an), ("B", &bm, &bn), ("C", &c, &cn)] {
                let err = (x - y).amax();
                assert!(
                    err < 1e-4 * y.amax(),
                    "{name}: max error {err} of {}",
                    y.amax()
                );
            }
        }
    }

    #[test]
    fn open_loop_bogie_is_unstable_in_heave_with_the_pole_of_the_corrected_eq_2_16() {
        // Single magnet with its mass share: s^3 + alpha s^2 - alpha w^2 ... (ERRATA.md, Eq. 2.16).
        let b = bogie(false, &[1, 2, 3, 4, 5, 6]);
        let op = b.operating_point();
        let (a, _, _) = b.linearize(&op);
        let eig = a.complex_eigenvalues();
        let unstable: Vec<_> = eig.iter().filter(|e| e.re > 1e-6).collect();
        // Heave, roll and pitch are negative springs; the flexible modes stay stiff.
        assert_eq!(unstable.len(), 3, "{unstable:?}");
        for e in unstable {
            assert!(e.im.abs() < 1e-9 && e.re > 20.0 && e.re < 80.0, "{e}");
        }
    }
}
