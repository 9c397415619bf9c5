//! Linear time-invariant models `x' = A x + B u, y = C x + D u` (or the
//! sampled `x+ = ...`): poles, transmission zeros, frequency responses,
//! ZOH discretization.

use maglev_controllers::analysis::discretize;
use nalgebra::{Complex, DMatrix};

pub type C64 = Complex<f64>;

/// A state-space model; `sample_s` is `None` for continuous time.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    pub sample_s: Option<f64>,
    /// Names of the states, inputs and outputs (for tables and figures).
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
}

fn complex(m: &DMatrix<f64>) -> DMatrix<C64> {
    m.map(|v| C64::new(v, 0.0))
}

impl StateSpace {
    /// A continuous model with D = 0.
    pub fn continuous(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        names: [Vec<String>; 3],
    ) -> Self {
        let d = DMatrix::zeros(c.nrows(), b.ncols());
        let [states, inputs, outputs] = names;
        Self {
            a,
            b,
            c,
            d,
            sample_s: None,
            states,
            inputs,
            outputs,
        }
    }

    /// The zero-order-hold equivalent at `sample_s`.
    pub fn discretized(&self, sample_s: f64) -> Self {
        let (a, b) = discretize(&self.a, &self.b, sample_s);
        Self {
            a,
            b,
            sample_s: Some(sample_s),
            ..self.clone()
        }
    }

    /// The poles (eigenvalues of A); for a sampled model, `ln z / Ts`.
    pub fn poles_s(&self) -> Vec<C64> {
        let e = self.a.complex_eigenvalues();
        match self.sample_s {
            None => e.iter().cloned().collect(),
            Some(ts) => e
                .iter()
                .filter(|z| z.norm() > 1e-12)
                .map(|z| z.ln() / ts)
                .collect(),
        }
    }

    /// The zeros of `det G(s)` times `det(sI - A)`: the transmission zeros
    /// of a minimal square model (and a pole where a mode is hidden from
    /// the inputs or outputs). The polynomial is interpolated at `n + 1`
    /// points on a circle of the poles' radius (its coefficients by an
    /// inverse DFT), its degree read where the scaled coefficients vanish,
    /// and its roots are the eigenvalues of its companion matrix. Only for
    /// continuous models of a few states (the 2-DOF pair).
    pub fn transmission_zeros(&self) -> Vec<C64> {
        let n = self.a.nrows();
        if self.b.ncols() != self.c.nrows() || self.sample_s.is_some() {
            return Vec::new();
        }
        let r = self
            .a
            .complex_eigenvalues()
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max)
            .max(1.0);
        let count = n + 1;
        let points: Vec<C64> = (0..count)
            .map(|k| C64::from_polar(r, 2.0 * std::f64::consts::PI * k as f64 / count as f64))
            .collect();
        let ac = complex(&self.a);
        let values: Vec<C64> = points
            .iter()
            .map(|&s| {
                let si = DMatrix::from_fn(
                    n,
                    n,
                    |i, j| {
                        if i == j {
                            s - ac[(i, j)]
                        } else {
                            -ac[(i, j)]
                        }
                    },
                );
                self.at(s).determinant() * si.determinant()
            })
            .collect();
        // Coefficients of the polynomial in s / r.
        let coef: Vec<C64> = (0..count)
            .map(|j| {
                values
                    .iter()
                    .enumerate()
                    .map(|(k, v)| {
                        v * C64::from_polar(
                            1.0,
                            -2.0 * std::f64::consts::PI * (j * k) as f64 / count as f64,
                        )
                    })
                    .sum::<C64>()
                    / count as f64
            })
            .collect();
        let big = coef.iter().map(|c| c.norm()).fold(0.0, f64::max);
        let Some(degree) = (0..count).rev().find(|&j| coef[j].norm() > 1e-9 * big) else {
            return Vec::new();
        };
        if degree == 0 {
            return Vec::new();
        }
        let lead = coef[degree];
        let companion = DMatrix::from_fn(degree, degree, |i, j| {
            if i == 0 {
                -coef[degree - 1 - j] / lead
            } else if i == j + 1 {
                C64::new(1.0, 0.0)
            } else {
                C64::new(0.0, 0.0)
            }
        });
        companion
            .eigenvalues()
            .map(|e| e.iter().map(|z| z * r).collect())
            .unwrap_or_default()
    }

    /// `G = C (sI - A)^-1 B + D` at `s` (continuous) or at `z = e^{s Ts}`.
    pub fn response(&self, w_rad_s: f64) -> DMatrix<C64> {
        self.at(C64::new(0.0, w_rad_s))
    }

    /// `G` at the Laplace variable `s`.
    pub fn at(&self, s: C64) -> DMatrix<C64> {
        let n = self.a.nrows();
        let x = match self.sample_s {
            None => s,
            Some(ts) => (s * ts).exp(),
        };
        let m = DMatrix::from_fn(n, n, |r, c| {
            let eye = if r == c { x } else { C64::new(0.0, 0.0) };
            eye - C64::new(self.a[(r, c)], 0.0)
        });
        let solved = m
            .lu()
            .solve(&complex(&self.b))
            .unwrap_or_else(|| DMatrix::from_element(n, self.b.ncols(), C64::new(f64::NAN, 0.0)));
        complex(&self.c) * solved + complex(&self.d)
    }

    /// The states whose names are in `keep`, in their order (a model
    /// reduced to the rows and columns kept; used to drop flexible modes).
    pub fn keep_states(&self, keep: &[usize]) -> Self {
        let pick = |m: &DMatrix<f64>, rows: bool, cols: bool| {
            let r: Vec<usize> = if rows {
                keep.to_vec()
            } else {
                (0..m.nrows()).collect()
            };
            let c: Vec<usize> = if cols {
                keep.to_vec()
            } else {
                (0..m.ncols()).collect()
            };
            DMatrix::from_fn(r.len(), c.len(), |i, j| m[(r[i], c[j])])
        };
        Self {
            a: pick(&self.a, true, true),
            b: pick(&self.b, true, false),
            c: pick(&self.c, false, true),
            d: self.d.clone(),
            sample_s: self.sample_s,
            states: keep.iter().map(|&k| self.states[k].clone()).collect(),
            inputs: self.inputs.clone(),
            outputs: self.outputs.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_order_lag_with_a_zero_has_that_zero_and_its_poles() {
        // G = (s + 3) / ((s + 1)(s + 2)): controllable canonical form.
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -2.0, -3.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 2, &[3.0, 1.0]);
        let names = [
            vec!["x1".into(), "x2".into()],
            vec!["u".into()],
            vec!["y".into()],
        ];
        let g = StateSpace::continuous(a, b, c, names);
        let z = g.transmission_zeros();
        assert_eq!(z.len(), 1, "{z:?}");
        assert!((z[0] - C64::new(-3.0, 0.0)).norm() < 1e-9);
        let dc = g.response(0.0)[(0, 0)];
        assert!((dc - C64::new(1.5, 0.0)).norm() < 1e-12);
        let d = g.discretized(0.01);
        let ddc = d.response(1e-6)[(0, 0)];
        assert!(
            (ddc - dc).norm() < 1e-5,
            "ZOH keeps the DC gain: {ddc} {dc}"
        );
        let mut p: Vec<f64> = d.poles_s().iter().map(|s| s.re).collect();
        p.sort_by(f64::total_cmp);
        assert!((p[0] + 2.0).abs() < 1e-9 && (p[1] + 1.0).abs() < 1e-9);
    }
}
