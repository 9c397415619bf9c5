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

/// The running state of one channel's filter (transposed direct form II).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FilterState {
    z: [[f64; 2]; MAX_SECTIONS],
}

impl FilterState {
    /// A state that has seen `value` forever (no start-up transient).
    pub fn settled_at(filter: &Butterworth, value: f64) -> Self {
        let mut state = Self::default();
        for (j, s) in filter.sections[..filter.count].iter().enumerate() {
            // At DC the section's input and output equal `value`.
            state.z[j][1] = s.b2 * value - s.a2 * value;
            state.z[j][0] = s.b1 * value - s.a1 * value + state.z[j][1];
        }
        state
    }

    pub fn filter(&mut self, f: &Butterworth, input: f64) -> f64 {
        let mut x = input;
        for (s, z) in f.sections[..f.count].iter().zip(self.z.iter_mut()) {
            let y = s.b0 * x + z[0];
            z[0] = s.b1 * x - s.a1 * y + z[1];
            z[1] = s.b2 * x - s.a2 * y;
            x = y;
        }
        x
    }
}
