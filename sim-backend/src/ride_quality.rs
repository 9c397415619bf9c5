//! Ride quality (Sec. 5.5, 5.8): the dissertation's measure, the peaks of the
//! single-sided amplitude spectrum of the bogie's heave acceleration against
//! 0.315 m/s^2 (Table 5.1), and ISO 2631-1's frequency-weighted RMS
//! accelerations with its comfort bands: `W_k` for vertical, `W_d` for
//! lateral vibration (ISO 2631-1:1997, Annex A, Table A.2), each the product
//! of a band limit (high-pass at 0.4 Hz and low-pass at 100 Hz, two-pole
//! Butterworths), an acceleration-velocity transition and, for `W_k`, an
//! upward step. The analog filters are made digital by the bilinear
//! transform with the corners pre-warped, one biquad per factor.
//!
//! These work on recorded series, after a run or beside it, never in the
//! loop.

use std::f64::consts::PI;

use rustfft::num_complex::Complex;

/// ISO 2631-1's principal weightings for comfort.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Weighting {
    /// Vertical (z) acceleration, seated, standing or recumbent.
    Wk,
    /// Horizontal (x, y) acceleration.
    Wd,
}

/// The analog weighting's factors, Annex A: `(f3, f4, Q4)` of the
/// acceleration-velocity transition and, for `W_k`, `(f5, Q5, f6, Q6)` of
/// the upward step. Band limits: f1 = 0.4 Hz, f2 = 100 Hz, Q = 1 / sqrt(2).
const F1_HZ: f64 = 0.4;
const F2_HZ: f64 = 100.0;

impl Weighting {
    fn transition(self) -> (f64, f64, f64) {
        match self {
            Weighting::Wk => (12.5, 12.5, 0.63),
            Weighting::Wd => (2.0, 2.0, 0.63),
        }
    }

    fn step(self) -> Option<(f64, f64, f64, f64)> {
        match self {
            Weighting::Wk => Some((2.37, 0.91, 3.35, 0.91)),
            Weighting::Wd => None,
        }
    }

    /// The analog weighting's gain at `f_hz` (Annex A's `|H(j 2 pi f)|`).
    pub fn analog_gain(self, f_hz: f64) -> f64 {
        let s = Complex::new(0.0, 2.0 * PI * f_hz);
        let w = |f: f64| 2.0 * PI * f;
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let (w1, w2) = (w(F1_HZ), w(F2_HZ));
        let high = s * s / (s * s + s * w1 / q + w1 * w1);
        let low = w2 * w2 / (s * s + s * w2 / q + w2 * w2);
        let (f3, f4, q4) = self.transition();
        let (w3, w4) = (w(f3), w(f4));
        let transition = (1.0 + s / w3) / (1.0 + s / (q4 * w4) + s * s / (w4 * w4));
        let step = self
            .step()
            .map_or(Complex::new(1.0, 0.0), |(f5, q5, f6, q6)| {
                let (w5, w6) = (w(f5), w(f6));
                (s * s + s * w5 / q5 + w5 * w5) / (s * s + s * w6 / q6 + w6 * w6)
            });
        (high * low * transition * step).norm()
    }

    /// The weighting as digital biquads at `rate_hz`.
    pub fn filter(self, rate_hz: f64) -> WeightingFilter {
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let mut sections = vec![
            // s^2 / (s^2 + w1 s / q + w1^2)
            Biquad::from_analog([1.0, 0.0, 0.0], F1_HZ, [1.0, 1.0 / q, 1.0], rate_hz),
            // w2^2 / (s^2 + w2 s / q + w2^2)
            Biquad::from_analog([0.0, 0.0, 1.0], F2_HZ, [1.0, 1.0 / q, 1.0], rate_hz),
        ];
        let (f3, f4, q4) = self.transition();
        // (1 + s / w3) / (1 + s / (q4 w4) + s^2 / w4^2), in units of w4.
        sections.push(Biquad::from_analog(
            [0.0, f4 / f3, 1.0],
            f4,
            [1.0, 1.0 / q4, 1.0],
            rate_hz,
        ));
        if let Some((f5, q5, f6, q6)) = self.step() {
            // (s^2 + w5 s / q5 + w5^2) / (s^2 + w6 s / q6 + w6^2), in units of w6:
            // (w5 / w6)^2 below f5, 1 above f6 (Table 3's factor of about 2).
            let r = f5 / f6;
            sections.push(Biquad::from_analog(
                [1.0, r / q5, r * r],
                f6,
                [1.0, 1.0 / q6, 1.0],
                rate_hz,
            ));
        }
        WeightingFilter { sections }
    }
}

/// One second-order section `(b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
    state: [f64; 2],
}

impl Biquad {
    /// `(n0 p^2 + n1 p + n2) / (d0 p^2 + d1 p + d2)` with `p = s / (2 pi f0)`,
    /// by the bilinear transform with `f0` pre-warped.
    fn from_analog(n: [f64; 3], f0_hz: f64, d: [f64; 3], rate_hz: f64) -> Self {
        // p = c (1 - z^-1) / (1 + z^-1), c = 1 / tan(pi f0 / fs).
        let c = 1.0 / (PI * f0_hz / rate_hz).tan();
        let c2 = c * c;
        let num = [
            n[0] * c2 + n[1] * c + n[2],
            2.0 * (n[2] - n[0] * c2),
            n[0] * c2 - n[1] * c + n[2],
        ];
        let den = [
            d[0] * c2 + d[1] * c + d[2],
            2.0 * (d[2] - d[0] * c2),
            d[0] * c2 - d[1] * c + d[2],
        ];
        Self {
            b: num.map(|v| v / den[0]),
            a: [den[1] / den[0], den[2] / den[0]],
            state: [0.0; 2],
        }
    }

    /// Transposed direct form II.
    fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0].mul_add(x, self.state[0]);
        self.state[0] = self.b[1].mul_add(x, (-self.a[0]).mul_add(y, self.state[1]));
        self.state[1] = self.b[2].mul_add(x, -self.a[1] * y);
        y
    }

    fn response(&self, f_hz: f64, rate_hz: f64) -> Complex<f64> {
        let z1 = Complex::from_polar(1.0, -2.0 * PI * f_hz / rate_hz);
        let z2 = z1 * z1;
        (self.b[0] + self.b[1] * z1 + self.b[2] * z2) / (1.0 + self.a[0] * z1 + self.a[1] * z2)
    }
}

/// A weighting as a cascade of biquads.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightingFilter {
    sections: Vec<Biquad>,
}

impl WeightingFilter {
    pub fn step(&mut self, x: f64) -> f64 {
        self.sections.iter_mut().fold(x, |v, s| s.step(v))
    }

    /// The digital filter's gain at `f_hz`.
    pub fn gain(&self, f_hz: f64, rate_hz: f64) -> f64 {
        self.sections
            .iter()
            .map(|s| s.response(f_hz, rate_hz))
            .product::<Complex<f64>>()
            .norm()
    }
}

/// ISO 2631-1 Annex C.2.3's comfort reactions (public transport) to a
/// weighted RMS acceleration; the bands overlap, and the milder reaction is named.
pub fn comfort(a_m_s2: f64) -> &'static str {
    match a_m_s2 {
        a if a < 0.315 => "not uncomfortable",
        a if a < 0.63 => "a little uncomfortable",
        a if a < 1.0 => "fairly uncomfortable",
        a if a < 1.6 => "uncomfortable",
        a if a < 2.5 => "very uncomfortable",
        _ => "extremely uncomfortable",
    }
}

/// The weighted RMS of `accel_m_s2` sampled at `rate_hz` (the filter run
/// over the series twice, the first pass only to settle its state).
pub fn weighted_rms(weighting: Weighting, accel_m_s2: &[f64], rate_hz: f64) -> f64 {
    let mut f = weighting.filter(rate_hz);
    for &a in accel_m_s2 {
        f.step(a);
    }
    let sum: f64 = accel_m_s2.iter().map(|&a| f.step(a).powi(2)).sum();
    (sum / accel_m_s2.len().max(1) as f64).sqrt()
}

/// The single-sided amplitude spectrum of `x` (its mean removed): the
/// amplitude of each bin's sinusoid, `2 |X_k| / N`, at `k rate / N` Hz.
pub fn amplitude_spectrum(x: &[f64], rate_hz: f64) -> Vec<(f64, f64)> {
    let n = x.len();
    let mean = x.iter().sum::<f64>() / n.max(1) as f64;
    let mut buf: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(v - mean, 0.0)).collect();
    rustfft::FftPlanner::new()
        .plan_fft_forward(n)
        .process(&mut buf);
    (1..n / 2)
        .map(|k| {
            (
                k as f64 * rate_hz / n as f64,
                2.0 * buf[k].norm() / n as f64,
            )
        })
        .collect()
}

/// A spectral line: its frequency and amplitude.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Line {
    pub freq_hz: f64,
    pub amplitude_m_s2: f64,
}

/// Ride quality of one run: the dissertation's measure and ISO 2631-1's.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RideQuality {
    /// The span of the series (s).
    pub duration_s: f64,
    /// The heave acceleration spectrum's largest lines in 0.5-80 Hz, largest first.
    pub heave_peaks: Vec<Line>,
    /// `W_k`-weighted RMS of the heave acceleration (m/s^2).
    pub vertical_wk_rms_m_s2: f64,
    /// `W_d`-weighted RMS of the lateral acceleration (m/s^2).
    pub lateral_wd_rms_m_s2: f64,
    /// ISO 2631-1's total value, `sqrt((1.4 a_wy)^2 + a_wz^2)` (seated, k_y = 1.4).
    pub total_m_s2: f64,
    pub comfort: &'static str,
    /// The dissertation's threshold (Table 5.1).
    pub threshold_m_s2: f64,
}

/// The band of Sec. 5.5 ("0.5-20 Hz" of the body's resonances) widened to
/// ISO 2631-1's comfort range, 0.5 to 80 Hz.
pub const BAND_HZ: (f64, f64) = (0.5, 80.0);

impl RideQuality {
    /// From the heave and lateral accelerations at `rate_hz` (m/s^2).
    pub fn of(heave_m_s2: &[f64], lateral_m_s2: &[f64], rate_hz: f64, threshold_m_s2: f64) -> Self {
        let vertical = weighted_rms(Weighting::Wk, heave_m_s2, rate_hz);
        let lateral = weighted_rms(Weighting::Wd, lateral_m_s2, rate_hz);
        let total = (1.4 * lateral).hypot(vertical);
        Self {
            duration_s: heave_m_s2.len() as f64 / rate_hz,
            heave_peaks: peaks(&amplitude_spectrum(heave_m_s2, rate_hz), 5),
            vertical_wk_rms_m_s2: vertical,
            lateral_wd_rms_m_s2: lateral,
            total_m_s2: total,
            comfort: comfort(total),
            threshold_m_s2,
        }
    }

    /// The largest line's amplitude (m/s^2), the figure Sec. 5.8 compares with 0.315.
    pub fn peak_m_s2(&self) -> f64 {
        self.heave_peaks.first().map_or(0.0, |l| l.amplitude_m_s2)
    }

    /// One line for a run summary.
    pub fn summary(&self) -> String {
        let peaks: Vec<String> = self
            .heave_peaks
            .iter()
            .take(3)
            .map(|l| format!("{:.4} at {:.2} Hz", l.amplitude_m_s2, l.freq_hz))
            .collect();
        format!(
            "heave spectrum peaks {} m/s^2 (Sec. 5.8: below {} m/s^2: {}); ISO 2631-1 a_wz (W_k) {:.4}, a_wy (W_d) {:.4}, total {:.4} m/s^2: {} (over {:.2} s)",
            peaks.join(", "),
            self.threshold_m_s2,
            if self.peak_m_s2() < self.threshold_m_s2 { "met" } else { "NOT MET" },
            self.vertical_wk_rms_m_s2,
            self.lateral_wd_rms_m_s2,
            self.total_m_s2,
            self.comfort,
            self.duration_s,
        )
    }
}

/// The `count` largest local maxima of `spectrum` in [`BAND_HZ`], largest first.
pub fn peaks(spectrum: &[(f64, f64)], count: usize) -> Vec<Line> {
    let mut lines: Vec<Line> = spectrum
        .windows(3)
        .filter(|w| w[1].1 > w[0].1 && w[1].1 >= w[2].1)
        .filter(|w| (BAND_HZ.0..=BAND_HZ.1).contains(&w[1].0))
        .map(|w| Line {
            freq_hz: w[1].0,
            amplitude_m_s2: w[1].1,
        })
        .collect();
    lines.sort_by(|a, b| b.amplitude_m_s2.total_cmp(&a.amplitude_m_s2));
    lines.truncate(count);
    lines
}
