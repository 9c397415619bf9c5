//! The LQR-based gradient-like search for MIMO PID gains (Sec. 3.5,
//! Eq. 3.45-3.53), on the bogie's decentralized PID.
//!
//! - The plant is the continuous linear bogie (`linear`: rigid and flexible
//!   coordinates, coils behind their amplifiers) with the six gaps'
//!   integrals appended (Eq. 3.47: `A_bar = [A 0; C 0]`, `B_bar = [B; 0]`)
//!   and, beyond the dissertation, each gap through a first-order lag of
//!   the sensor delay plus the derivative filter's time constant: without
//!   it the delay-free model rewards ever larger gains (the search drove kp
//!   from 6700 to 44000, which the sampled loop with its 300 us delay
//!   cannot hold). Scaled coordinates (1 mm, 10 mm/s, 1 A, 1 mm s) make the
//!   initial-state average of Eq. 3.45 weigh every state in its own unit.
//! - The PID is a static feedback `u = G x_bar` of that state: each
//!   magnet's current command `g_i (kp gap_i + kd gap_i' + ki int gap_i)`,
//!   `g_i` its mass share over `dF/dI` times the amplifier's static
//!   inverse, so `G = kp E_p + ki E_i + kd E_d` has the sparse structure of
//!   Eq. 3.52 and the search runs over the gain file's three gains.
//! - `J = trace F`, `A_i^T F + F A_i + sigma + G^T Lambda G = 0` (Eq.
//!   3.45-3.48), `dJ/dG = 2 (Lambda G + B^T F) W` (Eq. 3.51) with W from
//!   `A_i W + W A_i^T + I = 0`: ERRATA.md's correction of Eq. 3.49, whose
//!   printed `A_i^T W + W A_i + I = 0` gives a gradient off by one to two
//!   orders of magnitude ([`Gradient::Printed`] keeps it for the check).
//! - Each step (Eq. 3.50) moves the logarithms of the gains along the
//!   gradient, halving the step until J falls with the loop stable; the
//!   integral gain is kept at least its starting value (the constraint that
//!   keeps integral action, so the steady gap error stays bounded as before).

use maglev_calibration::BogieParams;
use maglev_controllers::analysis::sensor_delay_samples;
use maglev_controllers::gains::{GainFile, LoopGains};
use maglev_controllers::linear::{NonlinearBogie, COORDS, STATES};
use maglev_controllers::{Geometry, MAGNETS};
use nalgebra::{DMatrix, DVector};

/// Solves `a^T X + X a + q = 0` for symmetric X (q symmetric) through the
/// n(n+1)/2 unknowns of X's upper triangle.
pub fn lyapunov(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let idx = |i: usize, j: usize| {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        i * n - i * (i + 1) / 2 + j
    };
    let m = n * (n + 1) / 2;
    let mut big = DMatrix::zeros(m, m);
    let mut rhs = DVector::zeros(m);
    for i in 0..n {
        for j in i..n {
            let row = idx(i, j);
            rhs[row] = -q[(i, j)];
            for k in 0..n {
                big[(row, idx(k, j))] += a[(k, i)];
                big[(row, idx(i, k))] += a[(k, j)];
            }
        }
    }
    let x = big.lu().solve(&rhs)?;
    Some(DMatrix::from_fn(n, n, |i, j| x[idx(i, j)]))
}

/// Which Lyapunov equation W comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gradient {
    /// `A_i W + W A_i^T + I = 0` (ERRATA.md).
    Corrected,
    /// `A_i^T W + W A_i + I = 0`, as Eq. 3.49 prints it.
    Printed,
}

/// The search problem in scaled coordinates.
#[derive(Debug, Clone)]
pub struct Problem {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub sigma: DMatrix<f64>,
    pub lambda: DMatrix<f64>,
    /// `G = sum theta_k basis_k` (scaled).
    pub basis: Vec<DMatrix<f64>>,
    pub names: [&'static str; 3],
}

/// One iteration of the search.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Iteration {
    pub iteration: usize,
    pub j: f64,
    /// kp (1/s^2), ki (1/s^3), kd (1/s).
    pub gains: [f64; 3],
}

impl Problem {
    /// The decentralized PID of `gains` on the bogie at its nominal gap:
    /// gaps weighted 1 per mm^2 and their integrals 1 per (mm s)^2, the
    /// current commands `current_weight` per A^2.
    pub fn decentralized(
        params: &BogieParams,
        gains: &GainFile,
        current_weight: f64,
    ) -> Result<Self, String> {
        let geometry = Geometry::new(params, &gains.magnets, gains.stagger)?;
        let bogie = NonlinearBogie::new(params, geometry.clone(), params.gap.nominal_m)?;
        let op = bogie.operating_point();
        let (a, b, _) = bogie.linearize(&op);
        // x_bar = [plant, gaps through the sensor lag, gaps' integrals].
        let (lag0, int0) = (STATES, STATES + MAGNETS);
        let nb = STATES + 2 * MAGNETS;
        let tau = sensor_delay_samples(params) as f64 / params.sensors.sample_rate_hz
            + gains.gap_loop.map_or(0.0, |g| g.derivative_filter_s);
        // Scales: 1 mm (gap-equivalent) positions, 10 mm/s rates, 1 A, 1 mm, 1 mm s.
        let reach = maglev_controllers::gate::coordinate_reach(params);
        let mut s = vec![1.0; nb];
        for j in 0..COORDS {
            s[j] = 1e-3 / reach[j].max(1e-9);
            s[COORDS + j] = 1e-2 / reach[j].max(1e-9);
        }
        for v in s.iter_mut().skip(lag0) {
            *v = 1e-3;
        }
        let mut abar = DMatrix::zeros(nb, nb);
        abar.view_mut((0, 0), (STATES, STATES)).copy_from(&a);
        let mut bbar = DMatrix::zeros(nb, MAGNETS);
        bbar.view_mut((0, 0), (STATES, MAGNETS)).copy_from(&b);
        let mut cgap = DMatrix::zeros(MAGNETS, nb);
        for i in geometry.active_indices() {
            let row = bogie.gap_row(i);
            for j in 0..COORDS {
                abar[(int0 + i, j)] = row[j];
                abar[(lag0 + i, j)] = row[j] / tau;
                cgap[(i, j)] = row[j];
            }
            abar[(lag0 + i, lag0 + i)] = -1.0 / tau;
        }
        // The static feedback's structure (Eq. 3.52): kp and kd on the
        // lagged gap (its rate is (gap - lagged) / tau), ki on the integral.
        let amp = (params.amplifier.gain_v_per_a + params.magnet.coil_resistance_ohm)
            / params.amplifier.gain_v_per_a;
        let mut basis = vec![DMatrix::zeros(MAGNETS, nb); 3];
        for i in geometry.active_indices() {
            let lift =
                bogie
                    .magnet
                    .lift_gradients(op.current_a[i], op.gap_m, geometry.stagger_m[i]);
            let g = geometry.mass_share_kg[i] * amp / lift.dforce_dcurrent_n_per_a;
            let row = bogie.gap_row(i);
            basis[0][(i, lag0 + i)] = g;
            for j in 0..COORDS {
                basis[2][(i, j)] = g * row[j] / tau;
            }
            basis[2][(i, lag0 + i)] = -g / tau;
            basis[1][(i, int0 + i)] = g;
        }
        let sd = DMatrix::from_diagonal(&DVector::from_vec(s.clone()));
        let sinv = DMatrix::from_diagonal(&DVector::from_iterator(nb, s.iter().map(|v| 1.0 / v)));
        let mut sigma = DMatrix::zeros(nb, nb);
        let gaps_mm = &cgap * 1e3;
        sigma += gaps_mm.transpose() * &gaps_mm;
        for i in geometry.active_indices() {
            sigma[(int0 + i, int0 + i)] += 1e6;
        }
        Ok(Self {
            a: &sinv * abar * &sd,
            b: &sinv * bbar,
            sigma: &sd * sigma * &sd,
            lambda: DMatrix::identity(MAGNETS, MAGNETS) * current_weight,
            basis: basis.into_iter().map(|e| e * &sd).collect(),
            names: ["kp_per_s2", "ki_per_s3", "kd_per_s"],
        })
    }

    /// `G` for the gains `theta` (kp, ki, kd).
    pub fn feedback(&self, theta: &[f64; 3]) -> DMatrix<f64> {
        let mut g = &self.basis[0] * theta[0];
        g += &self.basis[1] * theta[1];
        g += &self.basis[2] * theta[2];
        g
    }

    fn closed(&self, theta: &[f64; 3]) -> (DMatrix<f64>, DMatrix<f64>) {
        let g = self.feedback(theta);
        (&self.a + &self.b * &g, g)
    }

    /// The slowest closed-loop pole's real part.
    pub fn slowest_re(&self, theta: &[f64; 3]) -> f64 {
        self.closed(theta)
            .0
            .complex_eigenvalues()
            .iter()
            .map(|e| e.re)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// J (Eq. 3.45), None when the closed loop is not stable.
    pub fn cost(&self, theta: &[f64; 3]) -> Option<f64> {
        self.cost_and_f(theta).map(|(j, _)| j)
    }

    fn cost_and_f(&self, theta: &[f64; 3]) -> Option<(f64, DMatrix<f64>)> {
        if self.slowest_re(theta) >= 0.0 {
            return None;
        }
        let (ai, g) = self.closed(theta);
        let q = &self.sigma + g.transpose() * &self.lambda * &g;
        let f = lyapunov(&ai, &q)?;
        Some((f.trace(), f))
    }

    /// dJ/dtheta from Eq. 3.51 projected on the gains' structure.
    pub fn gradient(&self, theta: &[f64; 3], which: Gradient) -> Option<[f64; 3]> {
        let (_, f) = self.cost_and_f(theta)?;
        let (ai, g) = self.closed(theta);
        let identity = DMatrix::identity(ai.nrows(), ai.ncols());
        let w = match which {
            Gradient::Corrected => lyapunov(&ai.transpose(), &identity)?,
            Gradient::Printed => lyapunov(&ai, &identity)?,
        };
        let dj_dg = (&self.lambda * &g + self.b.transpose() * &f) * &w * 2.0;
        let mut out = [0.0; 3];
        for (k, e) in self.basis.iter().enumerate() {
            out[k] = dj_dg.component_mul(e).sum();
        }
        Some(out)
    }

    /// dJ/dtheta by central differences of J (the check of Eq. 3.51).
    pub fn gradient_by_differences(&self, theta: &[f64; 3]) -> Option<[f64; 3]> {
        let mut out = [0.0; 3];
        for k in 0..3 {
            let h = 1e-4 * theta[k].abs().max(1e-6);
            let (mut p, mut m) = (*theta, *theta);
            p[k] += h;
            m[k] -= h;
            out[k] = (self.cost(&p)? - self.cost(&m)?) / (2.0 * h);
        }
        Some(out)
    }

    /// The search from `start`: `iterations` steps of Eq. 3.50 on the
    /// gains' logarithms, the step `xi` halved until J falls with `keep`
    /// true of the new gains (grown by a half after a success), ki held at
    /// `ki_min` or more. `keep` guards what the delay-free model cannot see
    /// (the CLI: the sampled loop's margins).
    pub fn search(
        &self,
        start: [f64; 3],
        ki_min: f64,
        iterations: usize,
        mut xi: f64,
        keep: &dyn Fn(&[f64; 3]) -> bool,
    ) -> Result<Vec<Iteration>, String> {
        let mut theta = start;
        let mut j = self
            .cost(&theta)
            .ok_or("the starting gains do not stabilize the continuous loop")?;
        let record = |k: usize, j: f64, t: &[f64; 3]| Iteration {
            iteration: k,
            j,
            gains: *t,
        };
        let mut out = vec![record(0, j, &theta)];
        for k in 1..=iterations {
            let grad = self
                .gradient(&theta, Gradient::Corrected)
                .ok_or("the Lyapunov equations have no solution")?;
            // d J / d ln theta = theta dJ/dtheta, normalized to a unit step.
            let scaled: Vec<f64> = (0..3).map(|i| theta[i] * grad[i]).collect();
            let norm = scaled.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
            let mut accepted = false;
            for _ in 0..20 {
                let mut trial = theta;
                for i in 0..3 {
                    trial[i] *= (-xi * scaled[i] / norm).exp();
                }
                trial[1] = trial[1].max(ki_min);
                if let Some(jt) = self.cost(&trial) {
                    if jt < j && keep(&trial) {
                        theta = trial;
                        j = jt;
                        accepted = true;
                        xi *= 1.5;
                        break;
                    }
                }
                xi *= 0.5;
            }
            out.push(record(k, j, &theta));
            if !accepted {
                break;
            }
        }
        Ok(out)
    }
}

/// The gain file's loop with the gains the search found.
pub fn with_gains(loop_gains: &LoopGains, theta: [f64; 3]) -> LoopGains {
    LoopGains {
        kp_per_s2: crate::place::round4(theta[0]),
        ki_per_s3: crate::place::round4(theta[1]),
        kd_per_s: crate::place::round4(theta[2]),
        ..*loop_gains
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lyapunov_solution_satisfies_its_equation() {
        let a = DMatrix::from_row_slice(3, 3, &[-1.0, 2.0, 0.0, -0.5, -3.0, 1.0, 0.2, 0.0, -2.0]);
        let q = DMatrix::from_row_slice(3, 3, &[2.0, 0.1, 0.0, 0.1, 1.0, 0.3, 0.0, 0.3, 4.0]);
        let x = lyapunov(&a, &q).unwrap();
        let r = a.transpose() * &x + &x * &a + &q;
        assert!(r.amax() < 1e-12, "{r}");
    }
}
