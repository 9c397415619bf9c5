//! Linear algebra the analysis needs beyond nalgebra's: eigenvectors of a
//! general real matrix for a known eigenvalue (inverse iteration), and the
//! response `C (zI - M)^-1 B` at many `z` from one Hessenberg reduction.
//!
//! nalgebra gives the eigenvalues of a non-symmetric matrix (Schur), not its
//! eigenvectors; one complex LU per wanted eigenvector is cheap for the few
//! poles the analysis names.

use nalgebra::{Complex, DMatrix, DVector};

type C64 = Complex<f64>;

/// The right eigenvector of `m` for the eigenvalue `lambda` (unit norm), by
/// two steps of inverse iteration with a shift a hair off `lambda`.
pub fn right_eigenvector(m: &DMatrix<f64>, lambda: C64) -> DVector<C64> {
    let n = m.nrows();
    let scale = m.amax().max(1.0);
    let shift = lambda + C64::new(1e-10 * scale, 1e-10 * scale);
    let shifted = DMatrix::from_fn(n, n, |r, c| {
        let diagonal = if r == c { shift } else { C64::new(0.0, 0.0) };
        C64::new(m[(r, c)], 0.0) - diagonal
    });
    let lu = shifted.lu();
    let mut v = DVector::from_fn(n, |k, _| C64::new(1.0 + 0.1 * k as f64, 0.0));
    for _ in 0..3 {
        match lu.solve(&v) {
            Some(next) => {
                let norm = next.norm();
                if !(norm > 0.0 && norm.is_finite()) {
                    break;
                }
                v = next / C64::new(norm, 0.0);
            }
            None => break,
        }
    }
    v
}

/// The left eigenvector `u` (`u^H m = lambda u^H`) of `m` for `lambda`.
pub fn left_eigenvector(m: &DMatrix<f64>, lambda: C64) -> DVector<C64> {
    // u^H m = lambda u^H  <=>  m^T conj(u) = lambda conj(u).
    right_eigenvector(&m.transpose(), lambda).map(|x| x.conj())
}

/// Every eigenvalue of `m` with its right eigenvector (unit norm), from
/// one real Schur decomposition `m = Q T Q^T`: the eigenvector of the
/// quasi-triangular `T` by back substitution (O(n^2) each), times `Q`.
/// Where two eigenvalues coincide the substitution's pivot is floored at
/// `1e-14 |T|`, which gives a vector of their common eigenspace.
pub fn eigenpairs(m: &DMatrix<f64>) -> Vec<(C64, DVector<C64>)> {
    let n = m.nrows();
    if n == 0 {
        return Vec::new();
    }
    let (q, t) = m.clone().schur().unpack();
    let tiny = 1e-14 * t.amax().max(f64::MIN_POSITIVE);
    let tc = |r: usize, c: usize| C64::new(t[(r, c)], 0.0);
    let second_of_block = |i: usize| i > 0 && t[(i, i - 1)] != 0.0;
    let floor = |d: C64| {
        if d.norm() < tiny {
            C64::new(tiny, 0.0)
        } else {
            d
        }
    };
    // The diagonal blocks: (start, size).
    let mut blocks = Vec::new();
    let mut k = 0;
    while k < n {
        let size = if k + 1 < n && t[(k + 1, k)] != 0.0 {
            2
        } else {
            1
        };
        blocks.push((k, size));
        k += size;
    }
    let mut out = Vec::with_capacity(n);
    for &(start, size) in &blocks {
        let lambdas: Vec<C64> = if size == 1 {
            vec![tc(start, start)]
        } else {
            let (a, b, c, d) = (
                t[(start, start)],
                t[(start, start + 1)],
                t[(start + 1, start)],
                t[(start + 1, start + 1)],
            );
            let half_trace = 0.5 * (a + d);
            let val = 0.5 * (a - d);
            let im = (-(b * c + val * val)).max(0.0).sqrt();
            vec![C64::new(half_trace, im), C64::new(half_trace, -im)]
        };
        for lambda in lambdas {
            let mut y = vec![C64::new(0.0, 0.0); n];
            let last = start + size - 1;
            if size == 1 {
                y[start] = C64::new(1.0, 0.0);
            } else {
                let (a, b) = (tc(start, start) - lambda, tc(start, start + 1));
                let (c, d) = (tc(start + 1, start), tc(start + 1, start + 1) - lambda);
                if a.norm() + b.norm() >= c.norm() + d.norm() {
                    y[start] = b;
                    y[start + 1] = -a;
                } else {
                    y[start] = -d;
                    y[start + 1] = c;
                }
            }
            let rhs = |y: &[C64], i: usize| -> C64 {
                y.iter()
                    .enumerate()
                    .take(last + 1)
                    .skip(i + 1)
                    .map(|(j, yj)| -tc(i, j) * yj)
                    .sum()
            };
            let mut i = start;
            while i > 0 {
                let r = i - 1;
                if second_of_block(r) {
                    // A 2x2 block at rows r-1, r: solve it jointly.
                    let p = r - 1;
                    let (a, b) = (tc(p, p) - lambda, tc(p, r));
                    let (c, d) = (tc(r, p), tc(r, r) - lambda);
                    // y_r is still zero, so rhs(p) sums over the rows below the block only.
                    let (e, f) = (rhs(&y, p), rhs(&y, r));
                    let det = floor(a * d - b * c);
                    y[p] = (e * d - b * f) / det;
                    y[r] = (a * f - c * e) / det;
                    i = p;
                } else {
                    y[r] = rhs(&y, r) / floor(tc(r, r) - lambda);
                    i = r;
                }
            }
            let yv = DVector::from_vec(y);
            let mut v = q.map(|x| C64::new(x, 0.0)) * yv;
            let norm = v.norm();
            if norm > 0.0 {
                v /= C64::new(norm, 0.0);
            }
            out.push((lambda, v));
        }
    }
    out
}

/// `C (zI - M)^-1 B` for many `z`: `M = Q H Q^T` once, then each `z` costs
/// a Gaussian elimination of the Hessenberg `zI - H` and one back
/// substitution per column of `B` (O(n^2) each).
pub struct Resolvent {
    n: usize,
    /// `H`, column-major.
    h: Vec<f64>,
    /// `Q^T B`, column-major (n x k).
    qtb: Vec<f64>,
    k: usize,
    /// `C Q` (p x n).
    cq: DMatrix<f64>,
}

impl Resolvent {
    pub fn new(m: &DMatrix<f64>, b: &DMatrix<f64>, c: &DMatrix<f64>) -> Self {
        let (q, h) = m.clone().hessenberg().unpack();
        let qtb = q.transpose() * b;
        Self {
            n: h.nrows(),
            h: h.as_slice().to_vec(),
            k: qtb.ncols(),
            qtb: qtb.as_slice().to_vec(),
            cq: c * q,
        }
    }

    /// `C (zI - M)^-1 B` at `z`.
    pub fn at(&self, z: C64) -> DMatrix<C64> {
        let (n, k) = (self.n, self.k);
        // a = zI - H, row-major, so a row operation walks memory in order.
        let mut a = vec![C64::new(0.0, 0.0); n * n];
        for c in 0..n {
            for r in 0..n.min(c + 2) {
                a[r * n + c] = C64::new(-self.h[c * n + r], 0.0);
            }
            a[c * n + c] += z;
        }
        // x = Q^T B, row-major (n x k).
        let mut x = vec![C64::new(0.0, 0.0); n * k];
        for c in 0..k {
            for r in 0..n {
                x[r * k + c] = C64::new(self.qtb[c * n + r], 0.0);
            }
        }
        // Elimination below the diagonal: only the subdiagonal is non-zero.
        for col in 0..n.saturating_sub(1) {
            let (top, next) = (col * n, (col + 1) * n);
            if a[next + col].norm_sqr() > a[top + col].norm_sqr() {
                for c in col..n {
                    a.swap(top + c, next + c);
                }
                for c in 0..k {
                    x.swap(col * k + c, (col + 1) * k + c);
                }
            }
            let pivot = a[top + col];
            let below = a[next + col];
            if pivot.norm_sqr() == 0.0 || below.norm_sqr() == 0.0 {
                continue;
            }
            let f = below / pivot;
            for c in col..n {
                let v = a[top + c];
                a[next + c] -= f * v;
            }
            for c in 0..k {
                let v = x[col * k + c];
                x[(col + 1) * k + c] -= f * v;
            }
        }
        // Back substitution, every column of x at once.
        for r in (0..n).rev() {
            let inv = C64::new(1.0, 0.0) / a[r * n + r];
            for j in r + 1..n {
                let arj = a[r * n + j];
                if arj.norm_sqr() == 0.0 {
                    continue;
                }
                for c in 0..k {
                    let v = x[j * k + c];
                    x[r * k + c] -= arj * v;
                }
            }
            for c in 0..k {
                x[r * k + c] *= inv;
            }
        }
        let p = self.cq.nrows();
        DMatrix::from_fn(p, k, |i, c| {
            let mut s = C64::new(0.0, 0.0);
            for r in 0..n {
                s += x[r * k + c] * self.cq[(i, r)];
            }
            s
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> DMatrix<f64> {
        DMatrix::from_row_slice(
            4,
            4,
            &[
                0.9, 0.2, 0.0, 0.1, -0.3, 0.8, 0.05, 0.0, 0.0, 0.1, 0.5, 0.2, 0.2, 0.0, -0.1, 0.7,
            ],
        )
    }

    #[test]
    fn eigenvectors_satisfy_their_equations() {
        let m = sample();
        let mc = m.map(|v| C64::new(v, 0.0));
        for lambda in m.complex_eigenvalues().iter() {
            let v = right_eigenvector(&m, *lambda);
            let r = &mc * &v - &v * *lambda;
            assert!(r.norm() < 1e-9, "right residual {} at {lambda}", r.norm());
            let u = left_eigenvector(&m, *lambda);
            let l = u.adjoint() * &mc - u.adjoint() * *lambda;
            assert!(l.norm() < 1e-9, "left residual {} at {lambda}", l.norm());
        }
    }

    #[test]
    fn schur_eigenpairs_satisfy_their_equations() {
        // A 6x6 with two complex pairs and a repeated real eigenvalue.
        let mut m = DMatrix::zeros(6, 6);
        m.view_mut((0, 0), (4, 4)).copy_from(&sample());
        m[(4, 4)] = 0.3;
        m[(5, 5)] = 0.3;
        m[(4, 1)] = 0.2;
        m[(0, 5)] = -0.4;
        m[(5, 2)] = 0.1;
        let mc = m.map(|v| C64::new(v, 0.0));
        let pairs = eigenpairs(&m);
        assert_eq!(pairs.len(), 6);
        for (lambda, v) in pairs {
            let r = &mc * &v - &v * lambda;
            assert!(r.norm() < 1e-9, "residual {} at {lambda}", r.norm());
        }
    }

    #[test]
    fn the_hessenberg_resolvent_matches_a_direct_solve() {
        let m = sample();
        let b = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.5, 1.0, 0.0, -1.0, 2.0, 0.3]);
        let c = DMatrix::from_row_slice(1, 4, &[0.3, -1.0, 0.0, 2.0]);
        let res = Resolvent::new(&m, &b, &c);
        for z in [
            C64::new(1.0, 0.0),
            C64::from_polar(1.0, 0.7),
            C64::new(-0.2, 0.4),
        ] {
            let direct = DMatrix::from_fn(4, 4, |r, c| {
                let identity = if r == c { z } else { C64::new(0.0, 0.0) };
                identity - C64::new(m[(r, c)], 0.0)
            })
            .lu()
            .solve(&b.map(|v| C64::new(v, 0.0)))
            .unwrap();
            let direct = c.map(|v| C64::new(v, 0.0)) * direct;
            assert!((res.at(z) - direct).norm() < 1e-12);
        }
    }
}
