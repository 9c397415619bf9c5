//! Coupling measures of a square transfer matrix (Sec. 2.4) and the MIMO
//! root loci over a gain scalar (Sec. 2.5).

use nalgebra::{Complex, DMatrix};

use crate::lti::{StateSpace, C64};

/// The relative gain array `G x (G^-1)^T` (Eq. 2.38), element by element;
/// `None` where G is singular.
pub fn rga(g: &DMatrix<C64>) -> Option<DMatrix<C64>> {
    let inv = g.clone().try_inverse()?;
    Some(g.component_mul(&inv.transpose()))
}

/// The frequency the DC measures are taken at (rad/s): a plant whose
/// negative spring T3 cancels is a double integrator in heave, so `G(0)`
/// is infinite while the RGA, invariant to scaling a row, has a limit.
pub const DC_RAD_S: f64 = 1e-4;

/// The coupling factor `K12 K21 / (K11 K22)` of the DC gains (Eq. 2.42).
pub fn coupling_factor(g0: &DMatrix<C64>) -> f64 {
    (g0[(0, 1)] * g0[(1, 0)] / (g0[(0, 0)] * g0[(1, 1)])).re
}

/// The Niederlinski index `det G(0) / prod g_ii(0)` (Eq. 2.44).
pub fn niederlinski(g0: &DMatrix<C64>) -> f64 {
    let diag: C64 = (0..g0.nrows()).map(|i| g0[(i, i)]).product();
    (g0.determinant() / diag).re
}

/// The DC measures of a square model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DcMeasures {
    /// RGA at DC, real parts, row-major.
    pub rga: Vec<Vec<f64>>,
    pub coupling_factor: f64,
    pub niederlinski_index: f64,
}

pub fn dc_measures(ss: &StateSpace) -> Option<DcMeasures> {
    let g0 = ss.response(DC_RAD_S);
    let r = rga(&g0)?;
    Some(DcMeasures {
        rga: (0..r.nrows())
            .map(|i| (0..r.ncols()).map(|j| r[(i, j)].re).collect())
            .collect(),
        coupling_factor: coupling_factor(&g0),
        niederlinski_index: niederlinski(&g0),
    })
}

/// |RGA(jw)| of a 2x2 model over `w_rad_s`: (w, |lambda_11|, |lambda_12|).
pub fn rga_over_frequency(ss: &StateSpace, w_rad_s: &[f64]) -> Vec<(f64, f64, f64)> {
    w_rad_s
        .iter()
        .filter_map(|&w| {
            let r = rga(&ss.response(w))?;
            Some((w, r[(0, 0)].norm(), r[(0, 1)].norm()))
        })
        .collect()
}

/// Log-spaced frequencies from `lo` to `hi` (rad/s).
pub fn log_space(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| lo * (hi / lo).powf(k as f64 / (n - 1).max(1) as f64))
        .collect()
}

/// MIMO root loci (Eq. 2.45-2.46): the eigenvalues of `A + k B K C` for
/// each gain scalar `k` (the feedback sign is in K).
pub fn root_loci(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
    c: &DMatrix<f64>,
    gains: &[f64],
) -> Vec<(f64, Vec<Complex<f64>>)> {
    let bkc = b * k * c;
    gains
        .iter()
        .map(|&g| {
            let m = a + &bkc * g;
            (g, m.complex_eigenvalues().iter().cloned().collect())
        })
        .collect()
}

/// The gain scalars a locus is drawn over: 0, then log-spaced to `k_max`.
pub fn locus_gains(k_max: f64, n: usize) -> Vec<f64> {
    let mut v = vec![0.0];
    v.extend(log_space(1e-3 * k_max, k_max, n));
    v
}
