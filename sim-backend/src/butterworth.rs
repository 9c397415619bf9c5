//! A Butterworth low-pass as a cascade of biquads, discretized by the
//! bilinear transform with the corner prewarped: the simulator's model of the
//! DAQ's analog anti-aliasing filter, run at the scan rate.

use std::f64::consts::PI;

/// The most second-order sections a filter has (order 12).
pub const MAX_SECTIONS: usize = 6;

/// Coefficients of one section (a0 = 1).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Section {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
}

/// The design: `order / 2` sections with unit DC gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Butterworth {
    sections: [Section; MAX_SECTIONS],
    count: usize,
}

impl Butterworth {
    /// An even `order` (2..=12) low-pass with its -3 dB corner at `cutoff_hz`,
    /// sampled at `sample_hz` (cutoff below Nyquist; the parameter file's
    /// validation guarantees both).
    pub fn low_pass(order: usize, cutoff_hz: f64, sample_hz: f64) -> Self {
        let count = (order / 2).clamp(1, MAX_SECTIONS);
        let k = (PI * cutoff_hz / sample_hz).tan();
        let mut sections = [Section::default(); MAX_SECTIONS];
        for (j, s) in sections.iter_mut().enumerate().take(count) {
            // Pole pair j of the analog prototype: Q = 1 / (2 cos((2j + 1) pi / (2n))).
            let q = 1.0 / (2.0 * ((2 * j + 1) as f64 * PI / (2 * 2 * count) as f64).cos());
            let norm = 1.0 / (1.0 + k / q + k * k);
            s.b0 = k * k * norm;
            s.b1 = 2.0 * s.b0;
            s.b2 = s.b0;
            s.a1 = 2.0 * (k * k - 1.0) * norm;
            s.a2 = (1.0 - k / q + k * k) * norm;
        }
        Self { sections, count }
    }

    /// The gain at `freq_hz` (for tests and documentation).
    pub fn gain_at(&self, freq_hz: f64, sample_hz: f64) -> f64 {
        let w = 2.0 * PI * freq_hz / sample_hz;
        let (c1, s1, c2, s2) = (w.cos(), -w.sin(), (2.0 * w).cos(), -(2.0 * w).sin());
        self.sections[..self.count].iter().fold(1.0, |g, s| {
            let num = (s.b0 + s.b1 * c1 + s.b2 * c2, s.b1 * s1 + s.b2 * s2);
            let den = (1.0 + s.a1 * c1 + s.a2 * c2, s.a1 * s1 + s.a2 * s2);
            g * (num.0.hypot(num.1) / den.0.hypot(den.1))
        })
    }
}

/// The running state of one filter on each of `N` channels (transposed
/// direct form II), stored section by section so one pass over the channels
/// is a straight vectorizable loop; aligned to a cache line (`aligned.rs`).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub struct FilterBank<const N: usize> {
    z1: [[f64; N]; MAX_SECTIONS],
    z2: [[f64; N]; MAX_SECTIONS],
}

impl<const N: usize> Default for FilterBank<N> {
    fn default() -> Self {
        Self {
            z1: [[0.0; N]; MAX_SECTIONS],
            z2: [[0.0; N]; MAX_SECTIONS],
        }
    }
}

impl<const N: usize> FilterBank<N> {
    /// A state that has seen `values` forever (no start-up transient).
    pub fn settled_at(filter: &Butterworth, values: &[f64; N]) -> Self {
        let mut bank = Self::default();
        for (j, s) in filter.sections[..filter.count].iter().enumerate() {
            for c in 0..N {
                // At DC each section's input and output equal the value.
                let v = values[c];
                bank.z2[j][c] = s.b2 * v - s.a2 * v;
                bank.z1[j][c] = s.b1 * v - s.a1 * v + bank.z2[j][c];
            }
        }
        bank
    }

    /// Filters one sample of every channel, in place.
    #[inline(always)]
    pub fn filter(&mut self, f: &Butterworth, samples: &mut [f64; N]) {
        for (j, s) in f.sections[..f.count].iter().enumerate() {
            let (z1, z2) = (&mut self.z1[j], &mut self.z2[j]);
            for c in 0..N {
                // Fused multiply-adds, the input's terms first: each
                // section's output is one operation after its input.
                let x = samples[c];
                let y = s.b0.mul_add(x, z1[c]);
                z1[c] = (-s.a1).mul_add(y, s.b1.mul_add(x, z2[c]));
                z2[c] = (-s.a2).mul_add(y, s.b2 * x);
                samples[c] = y;
            }
        }
    }
}
