//! Filters on the measured signals (Sec. 4.6.3): a second-order Butterworth
//! low-pass against noise and a notch at the track's first bending mode
//! (57 Hz), each optional. Both are analog prototypes mapped to the sample
//! rate by the bilinear transform with pre-warping at their characteristic
//! frequency, so the corner and the notch sit exactly where configured.

use std::f64::consts::PI;

/// A biquad in direct form II transposed: `y = b0 x + s1`,
/// `s1' = b1 x - a1 y + s2`, `s2' = b2 x - a2 y`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    s: [f64; 2],
}

impl Biquad {
    /// The bilinear map of `(n2 s^2 + n1 s + n0) / (s^2 + d1 s + d0)` with the
    /// frequency warped so the response at `warp_rad_s` is exact.
    fn bilinear(num: [f64; 3], den: [f64; 2], warp_rad_s: f64, sample_s: f64) -> Self {
        // s = c (1 - z^-1) / (1 + z^-1), c = w / tan(w Ts / 2).
        let c = warp_rad_s / (warp_rad_s * sample_s / 2.0).tan();
        let [n2, n1, n0] = num;
        let [d1, d0] = den;
        let c2 = c * c;
        let a0 = c2 + d1 * c + d0;
        Self {
            b: [
                (n2 * c2 + n1 * c + n0) / a0,
                (2.0 * n0 - 2.0 * n2 * c2) / a0,
                (n2 * c2 - n1 * c + n0) / a0,
            ],
            a: [(2.0 * d0 - 2.0 * c2) / a0, (c2 - d1 * c + d0) / a0],
            s: [0.0; 2],
        }
    }

    /// Second-order Butterworth low-pass with its corner at `corner_hz`.
    pub fn lowpass(corner_hz: f64, sample_s: f64) -> Self {
        let w = 2.0 * PI * corner_hz;
        Self::bilinear(
            [0.0, 0.0, w * w],
            [std::f64::consts::SQRT_2 * w, w * w],
            w,
            sample_s,
        )
    }

    /// Notch `(s^2 + w^2) / (s^2 + (w/q) s + w^2)` at `notch_hz`; `q` is the
    /// centre frequency over the -3 dB width.
    pub fn notch(notch_hz: f64, q: f64, sample_s: f64) -> Self {
        let w = 2.0 * PI * notch_hz;
        Self::bilinear([1.0, 0.0, w * w], [w / q, w * w], w, sample_s)
    }

    /// The gain at zero frequency.
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }

    /// Sets the state to the steady state for a constant input `x`.
    pub fn settle(&mut self, x: f64) {
        let y = self.dc_gain() * x;
        self.s[1] = self.b[2] * x - self.a[1] * y;
        self.s[0] = self.b[1] * x - self.a[0] * y + self.s[1];
    }

    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.s[0];
        self.s[0] = self.b[1] * x - self.a[0] * y + self.s[1];
        self.s[1] = self.b[2] * x - self.a[1] * y;
        y
    }

    /// The response at `w_ts` rad per sample.
    pub fn response(&self, w_ts: f64) -> nalgebra::Complex<f64> {
        let zi = nalgebra::Complex::from_polar(1.0, -w_ts);
        let num = self.b[0] + zi * (self.b[1] + zi * self.b[2]);
        let den = 1.0 + zi * (self.a[0] + zi * self.a[1]);
        num / den
    }

    /// |H| at `freq_hz` (for tests and documentation).
    pub fn gain_at(&self, freq_hz: f64, sample_s: f64) -> f64 {
        let w = 2.0 * PI * freq_hz * sample_s;
        let (z1r, z1i) = (w.cos(), -w.sin()); // z^-1
        let (z2r, z2i) = ((2.0 * w).cos(), -(2.0 * w).sin());
        let nr = self.b[0] + self.b[1] * z1r + self.b[2] * z2r;
        let ni = self.b[1] * z1i + self.b[2] * z2i;
        let dr = 1.0 + self.a[0] * z1r + self.a[1] * z2r;
        let di = self.a[0] * z1i + self.a[1] * z2i;
        ((nr * nr + ni * ni) / (dr * dr + di * di)).sqrt()
    }

    pub fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        f(&mut self.s[0]);
        f(&mut self.s[1]);
    }
}

/// The configuration of one signal's filter chain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterSpec {
    /// Low-pass corner (Hz), or none.
    pub lowpass_hz: Option<f64>,
    /// Notch centre (Hz) and quality, or none.
    pub notch: Option<(f64, f64)>,
}

/// Low-pass then notch, each optional.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalFilter {
    lowpass: Option<Biquad>,
    notch: Option<Biquad>,
    output: f64,
}

impl SignalFilter {
    pub fn new(spec: &FilterSpec, sample_s: f64) -> Self {
        Self {
            lowpass: spec.lowpass_hz.map(|f| Biquad::lowpass(f, sample_s)),
            notch: spec.notch.map(|(f, q)| Biquad::notch(f, q, sample_s)),
            output: 0.0,
        }
    }

    /// Steady state at the constant input `x` (no bump when the loop starts).
    pub fn settle(&mut self, x: f64) {
        if let Some(b) = &mut self.lowpass {
            b.settle(x);
        }
        if let Some(b) = &mut self.notch {
            b.settle(x);
        }
        self.output = x;
    }

    /// Filters a valid sample, or holds the last output for an invalid one.
    pub fn step(&mut self, x: f64, valid: bool) -> f64 {
        if valid && x.is_finite() {
            let mut y = x;
            if let Some(b) = &mut self.lowpass {
                y = b.step(y);
            }
            if let Some(b) = &mut self.notch {
                y = b.step(y);
            }
            self.output = y;
        }
        self.output
    }

    pub fn output(&self) -> f64 {
        self.output
    }

    pub fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        if let Some(b) = &mut self.lowpass {
            b.visit_state(f);
        }
        if let Some(b) = &mut self.notch {
            b.visit_state(f);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const TS: f64 = 1e-4;

    #[test]
    fn notch_removes_the_track_bending_mode_and_passes_the_suspension_band() {
        let n = Biquad::notch(57.0, 2.0, TS);
        assert!(n.gain_at(57.0, TS) < 1e-9);
        assert!((n.dc_gain() - 1.0).abs() < 1e-12);
        assert!(n.gain_at(5.0, TS) > 0.99);
        assert!(n.gain_at(1000.0, TS) > 0.99);
    }

    #[test]
    fn lowpass_is_minus_3_db_at_its_corner() {
        let lp = Biquad::lowpass(500.0, TS);
        assert!((lp.gain_at(500.0, TS) - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9);
        assert!((lp.dc_gain() - 1.0).abs() < 1e-12);
        assert!(lp.gain_at(4000.0, TS) < 0.05);
    }

    #[test]
    fn a_sinusoid_at_57_hz_dies_out_in_the_notch() {
        let mut f = SignalFilter::new(
            &FilterSpec {
                lowpass_hz: None,
                notch: Some((57.0, 2.0)),
            },
            TS,
        );
        f.settle(0.01);
        let mut peak: f64 = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * TS;
            let y = f.step(0.01 + 1e-3 * (2.0 * PI * 57.0 * t).sin(), true);
            if k > 15_000 {
                peak = peak.max((y - 0.01).abs());
            }
        }
        assert!(peak < 1e-6, "residual {peak}");
    }

    #[test]
    fn settled_filter_passes_a_constant_without_a_bump_and_holds_invalid_samples() {
        let mut f = SignalFilter::new(
            &FilterSpec {
                lowpass_hz: Some(300.0),
                notch: Some((57.0, 2.0)),
            },
            TS,
        );
        f.settle(0.019);
        for _ in 0..100 {
            assert!((f.step(0.019, true) - 0.019).abs() < 1e-12);
        }
        assert_eq!(f.step(f64::NAN, true), f.output());
        assert!((f.step(5.0, false) - 0.019).abs() < 1e-12);
    }
}
