//! Raw codes <-> volts by comedi's own rules, in Rust, so the tick converts
//! without crossing into libcomedi and without allocating.
//!
//! - [`LinearRange`] is `comedi_to_phys` / `comedi_from_phys` (comedilib's
//!   `lib/range.c`) operation for operation, so the results are bit-identical
//!   (`tests/comedi_convert.rs` checks every code of a 12-bit and a 16-bit
//!   range against libcomedi itself).
//! - [`Polynomial`] is `comedi_to_physical` / `comedi_from_physical`
//!   (comedilib's `lib/calib.c`) applied to the converter that
//!   `comedi_get_softcal_converter` returns from a board's calibration file.

use super::ffi::{comedi_polynomial_t, COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS};

/// A linear comedi range: `[min, max]` spread over codes `0..=maxdata`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearRange {
    pub min: f64,
    pub max: f64,
    pub maxdata: u32,
}

impl LinearRange {
    /// `comedi_to_phys(data, rng, maxdata)` with `COMEDI_OOR_NUMBER`: codes 0
    /// and `maxdata` give the rails (comedilib's default, `COMEDI_OOR_NAN`,
    /// would give NaN there; the sensor bands reject the rails either way).
    /// Returns NaN for `maxdata == 0`, as comedilib does.
    #[inline]
    pub fn to_phys(&self, data: u32) -> f64 {
        if self.maxdata == 0 {
            return f64::NAN;
        }
        let mut x = data as f64;
        x /= self.maxdata as f64;
        x *= self.max - self.min;
        x += self.min;
        x
    }

    /// `comedi_from_phys(volts, rng, maxdata)`: clips to `0..=maxdata` and
    /// rounds half up (`floor(s + 0.5)`). A non-finite input gives `None`
    /// (comedilib's result for NaN is undefined behaviour in C).
    #[inline]
    pub fn from_phys(&self, volts: f64) -> Option<u32> {
        if !volts.is_finite() {
            return None;
        }
        if self.maxdata == 0 {
            return Some(0);
        }
        let s = (volts - self.min) / (self.max - self.min) * self.maxdata as f64;
        if s < 0.0 {
            return Some(0);
        }
        if s > self.maxdata as f64 {
            return Some(self.maxdata);
        }
        Some((s + 0.5).floor() as u32)
    }

    /// One code step in volts.
    pub fn step_v(&self) -> f64 {
        (self.max - self.min) / self.maxdata as f64
    }
}

/// A soft-calibration polynomial (`comedi_polynomial_t`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polynomial {
    pub coefficients: [f64; COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS],
    pub expansion_origin: f64,
    pub order: u32,
}

impl From<comedi_polynomial_t> for Polynomial {
    fn from(p: comedi_polynomial_t) -> Self {
        Self {
            coefficients: p.coefficients,
            expansion_origin: p.expansion_origin,
            order: p.order,
        }
    }
}

impl From<Polynomial> for comedi_polynomial_t {
    fn from(p: Polynomial) -> Self {
        Self {
            coefficients: p.coefficients,
            expansion_origin: p.expansion_origin,
            order: p.order,
        }
    }
}

impl Polynomial {
    #[inline]
    fn eval(&self, x: f64) -> f64 {
        let mut value = 0.0;
        let mut term = 1.0;
        for i in 0..=self.order as usize {
            value += self.coefficients[i] * term;
            term *= x - self.expansion_origin;
        }
        value
    }

    /// `comedi_to_physical(data, poly)`: NaN for an order past the table.
    #[inline]
    pub fn to_physical(&self, data: u32) -> f64 {
        if self.order as usize >= COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS {
            return f64::NAN;
        }
        self.eval(data as f64)
    }

    /// `comedi_from_physical(volts, poly)`: the polynomial rounded to the
    /// nearest code, ties to even (`nearbyint`), then clipped to
    /// `0..=maxdata`. comedilib 0.11 does not clip: a negative value wraps
    /// to a huge code (which a driver masks to some arbitrary output), so the
    /// clip here is what keeps an AO command inside its range. A non-finite
    /// input gives `None`. (comedilib also asserts, aborting the process, on
    /// an order of 4 or more; this returns 0 / NaN instead.)
    #[inline]
    pub fn from_physical(&self, volts: f64, maxdata: u32) -> Option<u32> {
        if !volts.is_finite() {
            return None;
        }
        if self.order as usize >= COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS {
            return Some(0);
        }
        let value = self.eval(volts);
        if value.is_nan() || value < 0.0 {
            return Some(0);
        }
        let code = value.round_ties_even();
        Some(if code > maxdata as f64 {
            maxdata
        } else {
            code as u32
        })
    }
}

/// How one channel converts: by its range (comedi_to_phys) or by its soft
/// calibration (comedi_get_softcal_converter), chosen once at open.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Conversion {
    Linear(LinearRange),
    SoftCal {
        poly: Polynomial,
        /// The linear range, kept for clipping and reports.
        range: LinearRange,
    },
}

impl Conversion {
    /// Code -> volts.
    #[inline]
    pub fn to_volts(&self, code: u32) -> f64 {
        match self {
            Self::Linear(r) => r.to_phys(code),
            Self::SoftCal { poly, .. } => poly.to_physical(code),
        }
    }

    /// Volts -> code, clipped to the converter; `None` for a non-finite input.
    #[inline]
    pub fn to_code(&self, volts: f64) -> Option<u32> {
        match self {
            Self::Linear(r) => r.from_phys(volts),
            Self::SoftCal { poly, range } => poly.from_physical(volts, range.maxdata),
        }
    }

    /// The linear range underneath.
    pub fn range(&self) -> &LinearRange {
        match self {
            Self::Linear(r) | Self::SoftCal { range: r, .. } => r,
        }
    }

    /// Whether a soft calibration is in use.
    pub fn is_soft_calibrated(&self) -> bool {
        matches!(self, Self::SoftCal { .. })
    }
}
