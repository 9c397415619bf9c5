//! Fitting sensor calibrations from static sweeps: least squares with
//! nalgebra's SVD on volts scaled to [-1, 1] (so the Vandermonde matrix stays
//! well conditioned), the polynomial order chosen by the Bayesian information
//! criterion, and refusals with a reason when the data cannot make a
//! trustworthy curve.
//!
//! Order criterion: among orders 1..=`max_order` that leave enough points
//! (n >= order + 3) and whose curve is monotonic over the swept volts, the one
//! with the least BIC = n ln(RSS / n) + (order + 1) ln n. BIC charges each
//! extra coefficient ln n, so an order that only follows the noise loses.

use nalgebra::{DMatrix, DVector};

use crate::sensor_cal::{is_monotonic, polynomial};

/// One point of a sweep: the sensor's output and the reference value (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepPoint {
    pub volts: f64,
    pub reference_si: f64,
}

/// What a fit must achieve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitLimits {
    pub max_order: usize,
    pub min_points: usize,
    /// The largest residual allowed (SI).
    pub residual_max_si: f64,
}

/// A fitted curve, `si = sum coefficients[k] v^k` over `valid_v`.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub coefficients: Vec<f64>,
    pub valid_v: [f64; 2],
    pub residual_rms_si: f64,
    pub residual_max_si: f64,
    pub order: usize,
    /// BIC of every order tried, for the report.
    pub bic_by_order: Vec<(usize, f64)>,
}

/// Why a sweep was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("{found} points are too few: at least {needed} are needed")]
    TooFewPoints { found: usize, needed: usize },
    #[error("point {row} is not a finite number")]
    NotFinite { row: usize },
    #[error(
        "the volts are not monotonic in the reference at point {row} ({volts} V at {reference_si}): one reading would stand for two values"
    )]
    NotMonotonic {
        row: usize,
        volts: f64,
        reference_si: f64,
    },
    #[error("no polynomial of order 1 to {max_order} is monotonic over the swept volts")]
    NoMonotonicFit { max_order: usize },
    #[error("the best fit (order {order}) leaves a residual of {residual_max_si:e}, over the limit of {limit:e}")]
    ResidualOverLimit {
        order: usize,
        residual_max_si: f64,
        limit: f64,
    },
}

/// Least squares of order `order` on scaled volts; returns the coefficients
/// in unscaled volts.
fn least_squares(points: &[SweepPoint], order: usize, scale_v: f64) -> Option<Vec<f64>> {
    let n = points.len();
    let a = DMatrix::from_fn(n, order + 1, |i, k| {
        (points[i].volts / scale_v).powi(k as i32)
    });
    let b = DVector::from_iterator(n, points.iter().map(|p| p.reference_si));
    let scaled = a.svd(true, true).solve(&b, 1e-12).ok()?;
    Some(
        (0..=order)
            .map(|k| scaled[k] / scale_v.powi(k as i32))
            .collect(),
    )
}

fn residuals(points: &[SweepPoint], coefficients: &[f64]) -> (f64, f64, f64) {
    let mut rss = 0.0;
    let mut max: f64 = 0.0;
    for p in points {
        let r = polynomial(coefficients, p.volts) - p.reference_si;
        rss += r * r;
        max = max.max(r.abs());
    }
    (rss, (rss / points.len() as f64).sqrt(), max)
}

/// Checks the sweep: enough finite points, volts strictly monotonic in the reference.
fn check_sweep(
    points: &[SweepPoint],
    limits: &FitLimits,
    needed: usize,
) -> Result<Vec<SweepPoint>, FitError> {
    let needed = needed.max(limits.min_points);
    if points.len() < needed {
        return Err(FitError::TooFewPoints {
            found: points.len(),
            needed,
        });
    }
    if let Some(row) = points
        .iter()
        .position(|p| !p.volts.is_finite() || !p.reference_si.is_finite())
    {
        return Err(FitError::NotFinite { row: row + 1 });
    }
    let mut sorted = points.to_vec();
    sorted.sort_by(|a, b| a.reference_si.total_cmp(&b.reference_si));
    let rising = sorted[sorted.len() - 1].volts > sorted[0].volts;
    for w in 1..sorted.len() {
        let (a, b) = (sorted[w - 1], sorted[w]);
        if (b.volts > a.volts) != rising || b.volts == a.volts || b.reference_si == a.reference_si {
            let row = points.iter().position(|p| *p == b).map_or(w + 1, |r| r + 1);
            return Err(FitError::NotMonotonic {
                row,
                volts: b.volts,
                reference_si: b.reference_si,
            });
        }
    }
    Ok(sorted)
}

/// Fits a gap sensor's polynomial (reference gaps from gauge blocks).
pub fn fit_polynomial(points: &[SweepPoint], limits: &FitLimits) -> Result<Fit, FitError> {
    let sorted = check_sweep(points, limits, 4)?;
    let valid_v = {
        let (a, b) = (sorted[0].volts, sorted[sorted.len() - 1].volts);
        [a.min(b), a.max(b)]
    };
    let scale_v = valid_v[0]
        .abs()
        .max(valid_v[1].abs())
        .max(f64::MIN_POSITIVE);
    let n = sorted.len() as f64;
    let mut best: Option<(f64, usize, Vec<f64>)> = None;
    let mut bic_by_order = Vec::new();
    for order in 1..=limits.max_order {
        if sorted.len() < order + 3 {
            break;
        }
        let Some(c) = least_squares(&sorted, order, scale_v) else {
            continue;
        };
        if !is_monotonic(&c, valid_v) {
            continue;
        }
        let (rss, _, _) = residuals(&sorted, &c);
        let bic = n * (rss / n).max(1e-300).ln() + (order as f64 + 1.0) * n.ln();
        bic_by_order.push((order, bic));
        if best.as_ref().is_none_or(|(b, _, _)| bic < *b) {
            best = Some((bic, order, c));
        }
    }
    let (_, order, coefficients) = best.ok_or(FitError::NoMonotonicFit {
        max_order: limits.max_order,
    })?;
    finish(&sorted, coefficients, order, valid_v, limits, bic_by_order)
}

/// Fits an offset and a gain (Hall sensors, accelerometers, lasers, current monitors).
pub fn fit_linear(points: &[SweepPoint], limits: &FitLimits) -> Result<Fit, FitError> {
    let sorted = check_sweep(points, limits, 3)?;
    let valid_v = {
        let (a, b) = (sorted[0].volts, sorted[sorted.len() - 1].volts);
        [a.min(b), a.max(b)]
    };
    let scale_v = valid_v[0]
        .abs()
        .max(valid_v[1].abs())
        .max(f64::MIN_POSITIVE);
    let coefficients =
        least_squares(&sorted, 1, scale_v).ok_or(FitError::NoMonotonicFit { max_order: 1 })?;
    finish(&sorted, coefficients, 1, valid_v, limits, Vec::new())
}

fn finish(
    points: &[SweepPoint],
    coefficients: Vec<f64>,
    order: usize,
    valid_v: [f64; 2],
    limits: &FitLimits,
    bic_by_order: Vec<(usize, f64)>,
) -> Result<Fit, FitError> {
    let (_, rms, max) = residuals(points, &coefficients);
    if max > limits.residual_max_si {
        return Err(FitError::ResidualOverLimit {
            order,
            residual_max_si: max,
            limit: limits.residual_max_si,
        });
    }
    Ok(Fit {
        coefficients,
        valid_v,
        residual_rms_si: rms,
        residual_max_si: max,
        order,
        bic_by_order,
    })
}

/// Reads a sweep CSV (the `csv` crate): a header row naming the columns,
/// `volts` and `reference_<unit>` in `unit` (SI: `m`, `t`, `m_s2`, `a`), in
/// any order, other columns ignored; then one point per row. A line that
/// starts with `#` is a comment, and so is the rest of a line after `#`.
/// A reference column in another unit (`reference_mm`) is refused, naming
/// the unit expected. Errors name the line.
pub fn parse_sweep_csv(text: &str, unit: &str) -> Result<Vec<SweepPoint>, (usize, String)> {
    // Comments off first: the csv crate knows whole-line comments only.
    let text: String = text
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n");
    let mut rd = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(text.as_bytes());
    let want = format!("reference_{unit}");
    let headers = rd
        .headers()
        .map_err(|e| (1, format!("the header row: {e}")))?
        .clone();
    let col = |name: &str| headers.iter().position(|h| h == name);
    let (Some(r), Some(v)) = (col(&want), col("volts")) else {
        let other = headers
            .iter()
            .find(|h| h.starts_with("reference_") && *h != want);
        return Err((
            1,
            match other {
                Some(h) => format!(
                    "the reference column is `{h}`: the sweep must be in SI, a `{want}` column"
                ),
                None => format!(
                    "the header row `{}` must name a `{want}` and a `volts` column",
                    headers.iter().collect::<Vec<_>>().join(",")
                ),
            },
        ));
    };
    let mut points = Vec::new();
    for row in rd.records() {
        let row = row.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() as usize);
            (line, e.to_string())
        })?;
        let line = row.position().map_or(0, |p| p.line() as usize);
        if row.iter().all(str::is_empty) {
            continue;
        }
        let number = |k: usize| -> Result<f64, (usize, String)> {
            let cell = row.get(k).unwrap_or("");
            cell.parse::<f64>()
                .map_err(|e| (line, format!("`{cell}`: {e}")))
        };
        points.push(SweepPoint {
            reference_si: number(r)?,
            volts: number(v)?,
        });
    }
    Ok(points)
}
