//! The track the bogie runs along (chapter 5, Sec. 6.2): how it moves, the
//! rail's irregularities (ISO 8608 random profiles and the span joints'
//! steps and kinks) and a crosswind that varies along the track. The girder
//! that carries the rail is [`crate::girder`].
//!
//! Track coordinate `s` (m): forward along the track, the joint between spans
//! `k - 1` and `k` at `s = k P` with `P = span_m + column_rigid_length_m`
//! (the middle of column k's rigid part, Fig. 5.3). Beam k runs from joint k
//! to joint k + 1; its flexible part is `[k P + L_s / 2, (k + 1) P - L_s / 2]`.

use std::f64::consts::PI;
use std::path::Path;

use maglev_calibration::params::Girder;
use maglev_calibration::{Checker, FileError};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// A run along the girder: in scenario files and the procedures' `[track]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackConfig {
    /// The bogie's speed along the track while it moves (m/s, Sec. 5.8: 10, 20, 30).
    pub speed_m_s: f64,
    /// How many spans it runs over; then it stops (over joint `spans`, a column).
    pub spans: u32,
    /// Where its centre of gravity stands before it moves (m; 0: over
    /// joint 0, a column; `P / 2`: at mid-span of beam 0).
    #[serde(default)]
    pub start_m: f64,
    /// When it starts to move (plant time, s). Procedures set it from the
    /// hold's planned start and their `[track] start_s`.
    #[serde(default)]
    pub start_s: f64,
    /// Sec. 6.2: the girder's lateral and roll modes as well as its heave modes.
    #[serde(default)]
    pub roll_lateral: bool,
    /// The joints' random steps and kinks (the parameter file's rms values).
    #[serde(default)]
    pub joint_misalignment: bool,
    /// A random rail profile of an ISO 8608 class.
    #[serde(default)]
    pub roughness: Option<Roughness>,
    /// A lateral wind force on the bogie that varies along the track.
    #[serde(default)]
    pub crosswind: Option<Crosswind>,
    /// The seed of the random profiles (joints, roughness, crosswind).
    #[serde(default = "default_seed")]
    pub seed: u64,
}

fn default_seed() -> u64 {
    1
}

/// ISO 8608's classes of the displacement PSD `G_d(n) = G_d(n0) (n / n0)^-2`,
/// `n0 = 0.1` cycles/m, for spatial frequencies 0.011 to 2.83 cycles/m.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Iso8608Class {
    A,
    B,
    C,
    D,
    E,
    F,
    G,
    H,
}

impl Iso8608Class {
    /// The class's geometric mean `G_d(n0)` (m^3): 16e-6 for A, four times
    /// more for each class after it (ISO 8608, Table 1).
    pub fn gd_n0_m3(self) -> f64 {
        16e-6 * 4f64.powi(self as i32)
    }
}

/// A random rail profile: ISO 8608's class, scaled (a maglev guideway is far
/// smoother than a road of class A: `scale` multiplies the PSD).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Roughness {
    pub class: Iso8608Class,
    #[serde(default = "unit_scale")]
    pub scale: f64,
}

fn unit_scale() -> f64 {
    1.0
}

/// The crosswind's lateral force on the bogie (N, +y): its mean, and a
/// random part of rms `rms_n` whose correlation along the track decays as
/// `exp(-ds / correlation_length_m)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Crosswind {
    pub mean_n: f64,
    pub rms_n: f64,
    pub correlation_length_m: f64,
}

/// ISO 8608's band of spatial frequencies (cycles/m) and its reference.
const ISO_N0: f64 = 0.1;
const ISO_N_MIN: f64 = 0.011;
const ISO_N_MAX: f64 = 2.83;
/// The rail profile's grid (m, at most): 14 points on ISO 8608's shortest wave.
const PROFILE_STEP_M: f64 = 0.02;
/// The crosswind's grid (m).
const WIND_STEP_M: f64 = 0.5;
/// How far the tables reach beyond the bogie's run at either end (m).
const MARGIN_M: f64 = 10.0;
/// The longest run a track may have (spans): its tables stay under ~40 MB.
pub const MAX_SPANS: u32 = 1000;

impl TrackConfig {
    /// One span and its column (m).
    pub fn period_m(g: &Girder) -> f64 {
        g.span_m + g.column_rigid_length_m
    }

    /// How long the run along the spans takes (s).
    pub fn run_s(&self, g: &Girder) -> f64 {
        f64::from(self.spans) * Self::period_m(g) / self.speed_m_s
    }

    /// The centre of gravity's place along the track at time `t` (m) and its speed (m/s).
    #[inline(always)]
    pub fn position(&self, run_s: f64, t: f64) -> (f64, f64) {
        let tau = t - self.start_s;
        let moving = tau > 0.0 && tau < run_s;
        (
            self.speed_m_s.mul_add(tau.clamp(0.0, run_s), self.start_m),
            if moving { self.speed_m_s } else { 0.0 },
        )
    }

    /// Every rule; errors name `prefix.field` in `file`.
    pub fn check(&self, c: &mut Checker, prefix: &str) {
        let f = |name: &str| format!("{prefix}.{name}");
        c.require(
            self.speed_m_s.is_finite() && self.speed_m_s > 0.0 && self.speed_m_s <= 150.0,
            &f("speed_m_s"),
            self.speed_m_s,
            "must be above 0 and at most 150 m/s",
        );
        c.require(
            (1..=MAX_SPANS).contains(&self.spans),
            &f("spans"),
            self.spans,
            &format!("must be from 1 to {MAX_SPANS}"),
        );
        c.non_negative(&f("start_s"), self.start_s);
        c.require(
            self.start_m.is_finite() && self.start_m.abs() <= 1e5,
            &f("start_m"),
            self.start_m,
            "must be a finite place within 100 km of joint 0",
        );
        if let Some(r) = &self.roughness {
            c.require(
                r.scale.is_finite() && r.scale > 0.0 && r.scale <= 1.0,
                &f("roughness.scale"),
                r.scale,
                "must be above 0 and at most 1 (the class's own PSD)",
            );
        }
        if let Some(w) = &self.crosswind {
            c.require(
                w.mean_n.is_finite() && w.mean_n.abs() <= 5000.0,
                &f("crosswind.mean_n"),
                w.mean_n,
                "must be a finite force of at most 5000 N",
            );
            c.require(
                w.rms_n.is_finite() && (0.0..=5000.0).contains(&w.rms_n),
                &f("crosswind.rms_n"),
                w.rms_n,
                "must be from 0 to 5000 N",
            );
            c.require(
                w.correlation_length_m.is_finite()
                    && (1.0..=10_000.0).contains(&w.correlation_length_m),
                &f("crosswind.correlation_length_m"),
                w.correlation_length_m,
                "must be from 1 to 10000 m",
            );
        }
    }

    /// [`Self::check`] alone, for a file whose only track is this one.
    pub fn validate(&self, file: &Path, prefix: &str) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        self.check(&mut c, prefix);
        c.finish()
    }
}

/// The rail's irregularity along the track (down positive, m): the joints'
/// misalignment and a random ISO 8608 profile, piecewise linear on a grid
/// whose points include every joint. A magnet feels the mean of the profile
/// over its pole face, `(R(b) - R(a)) / L_m` with `R` the profile's integral,
/// which a cell holds exactly: `R_j`, the profile at the cell's start and its slope.
#[derive(Debug, Clone)]
pub struct RailProfile {
    start_m: f64,
    step_m: f64,
    inv_step: f64,
    /// Per cell: `[R at its start, r at its start (right limit), dr/ds]`.
    cells: Vec<[f64; 3]>,
}

impl RailProfile {
    /// The profile for `track` on the girder of `p`, covering its run.
    pub fn new(g: &Girder, track: &TrackConfig) -> Option<Self> {
        if !track.joint_misalignment && track.roughness.is_none() {
            return None;
        }
        let period = TrackConfig::period_m(g);
        let cells_per_span = (period / PROFILE_STEP_M).ceil();
        let step_m = period / cells_per_span;
        let first_joint = ((track.start_m - MARGIN_M) / period).floor();
        let start_m = first_joint * period;
        let end_m = track.start_m + f64::from(track.spans) * period + MARGIN_M;
        let spans = ((end_m - start_m) / period).ceil() as usize;
        let cells = spans * cells_per_span as usize;
        let mut rng = Pcg64Mcg::seed_from_u64(track.seed ^ 0x6a01_57e9);
        // The random profile at the grid points (cells + 1 of them).
        let mut random = vec![0.0; cells + 1];
        if let Some(r) = &track.roughness {
            random = iso8608_profile(r.class.gd_n0_m3() * r.scale, step_m, cells + 1, &mut rng);
        }
        // The joints: column heights c_k, steps h_k; beam k straight from
        // c_k + h_k at joint k to c_{k+1} at joint k + 1.
        let (sigma_c, sigma_h) = if track.joint_misalignment {
            (
                g.joint_kink_rms_rad * period / 6f64.sqrt(),
                g.joint_step_rms_m,
            )
        } else {
            (0.0, 0.0)
        };
        let mut normal = || -> f64 { rng.sample(StandardNormal) };
        let columns: Vec<f64> = (0..=spans).map(|_| sigma_c * normal()).collect();
        let steps: Vec<f64> = (0..=spans).map(|_| sigma_h * normal()).collect();
        let mut table = Vec::with_capacity(cells);
        let mut integral = 0.0;
        let per_span = cells_per_span as usize;
        for j in 0..cells {
            let (beam, within) = (j / per_span, j % per_span);
            let beam_start = columns[beam] + steps[beam];
            let beam_slope = (columns[beam + 1] - beam_start) / period;
            let at = beam_start + beam_slope * within as f64 * step_m;
            let value = at + random[j];
            let slope = beam_slope + (random[j + 1] - random[j]) / step_m;
            table.push([integral, value, slope]);
            integral += step_m * (value + 0.5 * slope * step_m);
        }
        Some(Self {
            start_m,
            step_m,
            inv_step: 1.0 / step_m,
            cells: table,
        })
    }

    /// The profile's integral `R(s)` and the profile `r(s)` (m m, m).
    #[inline(always)]
    pub fn integral_and_value(&self, s: f64) -> (f64, f64) {
        let from = (s - self.start_m) * self.inv_step;
        let j = (from.max(0.0) as usize).min(self.cells.len() - 1);
        let [integral, value, slope] = self.cells[j];
        let tau = s - (self.start_m + j as f64 * self.step_m);
        (
            tau.mul_add((0.5 * slope).mul_add(tau, value), integral),
            slope.mul_add(tau, value),
        )
    }

    /// The profile's mean over `[s - half, s + half]` and its rate at speed `v`.
    #[inline(always)]
    pub fn patch_mean(&self, s: f64, half_m: f64, inv_length: f64, v: f64) -> (f64, f64) {
        let (ra, va) = self.integral_and_value(s - half_m);
        let (rb, vb) = self.integral_and_value(s + half_m);
        ((rb - ra) * inv_length, v * (vb - va) * inv_length)
    }
}

/// A profile of displacement PSD `G_d(n) = gd_n0 (n / n0)^-2` over ISO 8608's
/// band, at `points` grid points `step_m` apart: a sum of cosines of random
/// phase and amplitude `sqrt(2 G_d(n_k) dn)` (ISO 8608 Annex C's method), by
/// an inverse FFT.
fn iso8608_profile(gd_n0: f64, step_m: f64, points: usize, rng: &mut Pcg64Mcg) -> Vec<f64> {
    use rustfft::num_complex::Complex;
    let n = points.next_power_of_two() * 2;
    let dn = 1.0 / (n as f64 * step_m);
    let mut spectrum = vec![Complex::new(0.0, 0.0); n];
    for k in 1..n / 2 {
        let nk = k as f64 * dn;
        if !(ISO_N_MIN..=ISO_N_MAX).contains(&nk) {
            continue;
        }
        let amplitude = (2.0 * gd_n0 * (nk / ISO_N0).powi(-2) * dn).sqrt();
        let phase = 2.0 * PI * rng.gen::<f64>();
        spectrum[k] = Complex::from_polar(0.5 * amplitude, phase);
        spectrum[n - k] = spectrum[k].conj();
    }
    rustfft::FftPlanner::new()
        .plan_fft_inverse(n)
        .process(&mut spectrum);
    spectrum.iter().take(points).map(|c| c.re).collect()
}

/// The crosswind's force along the track, linear between grid points.
#[derive(Debug, Clone)]
pub struct CrosswindProfile {
    start_m: f64,
    inv_step: f64,
    force_n: Vec<f64>,
}

impl CrosswindProfile {
    pub fn new(g: &Girder, track: &TrackConfig) -> Option<Self> {
        let w = track.crosswind?;
        let start_m = track.start_m - MARGIN_M;
        let end_m = track.start_m + f64::from(track.spans) * TrackConfig::period_m(g) + MARGIN_M;
        let points = ((end_m - start_m) / WIND_STEP_M).ceil() as usize + 2;
        let mut rng = Pcg64Mcg::seed_from_u64(track.seed ^ 0x000c_0a57_3a1d);
        let rho = (-WIND_STEP_M / w.correlation_length_m).exp();
        let innovation = (1.0 - rho * rho).sqrt();
        let mut xi: f64 = rng.sample(StandardNormal);
        let mut force_n = Vec::with_capacity(points);
        for _ in 0..points {
            force_n.push(w.rms_n.mul_add(xi, w.mean_n));
            let e: f64 = rng.sample(StandardNormal);
            xi = rho.mul_add(xi, innovation * e);
        }
        Some(Self {
            start_m,
            inv_step: 1.0 / WIND_STEP_M,
            force_n,
        })
    }

    /// The force at track position `s` (N, +y).
    #[inline(always)]
    pub fn force_n(&self, s: f64) -> f64 {
        let from = ((s - self.start_m) * self.inv_step).max(0.0);
        let j = (from as usize).min(self.force_n.len() - 2);
        let tau = from - j as f64;
        let (a, b) = (self.force_n[j], self.force_n[j + 1]);
        tau.mul_add(b - a, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use maglev_calibration::BogieParams;

    fn track() -> TrackConfig {
        TrackConfig {
            speed_m_s: 30.0,
            spans: 40,
            start_m: 0.0,
            start_s: 0.0,
            roll_lateral: false,
            joint_misalignment: false,
            roughness: None,
            crosswind: None,
            seed: 3,
        }
    }

    /// A profile of class A has ISO 8608's variance: the integral of its PSD
    /// over the band, `G_d(n0) n0^2 (1 / n_min - 1 / n_max)` (within the
    /// scatter of one realization over a finite length).
    #[test]
    fn a_class_a_profile_has_the_standards_variance() {
        let p = BogieParams::odu_bogie().unwrap();
        let t = TrackConfig {
            roughness: Some(Roughness {
                class: Iso8608Class::A,
                scale: 1.0,
            }),
            ..track()
        };
        let profile = RailProfile::new(&p.girder, &t).unwrap();
        let values: Vec<f64> = (0..40_000)
            .map(|k| profile.integral_and_value(k as f64 * 0.025).1)
            .collect();
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64;
        let want = 16e-6 * ISO_N0 * ISO_N0 * (1.0 / ISO_N_MIN - 1.0 / ISO_N_MAX);
        println!(
            "class A: rms {:.2} mm, ISO 8608 {:.2} mm",
            var.sqrt() * 1e3,
            want.sqrt() * 1e3
        );
        assert!((0.6..1.6).contains(&(var / want)), "{var} vs {want}");
    }

    /// The joints: the rail steps at every joint by about the parameter
    /// file's rms, and a patch's mean is continuous across them.
    #[test]
    fn joints_step_and_a_magnets_mean_ramps_across_them() {
        let p = BogieParams::odu_bogie().unwrap();
        let t = TrackConfig {
            joint_misalignment: true,
            spans: MAX_SPANS,
            ..track()
        };
        let profile = RailProfile::new(&p.girder, &t).unwrap();
        let period = TrackConfig::period_m(&p.girder);
        let steps: Vec<f64> = (1..MAX_SPANS)
            .map(|k| {
                let s = f64::from(k) * period;
                profile.integral_and_value(s + 1e-9).1 - profile.integral_and_value(s - 1e-9).1
            })
            .collect();
        let rms = (steps.iter().map(|h| h * h).sum::<f64>() / steps.len() as f64).sqrt();
        assert!((rms / p.girder.joint_step_rms_m - 1.0).abs() < 0.1, "{rms}");
        let half = 0.5 * p.magnet.pole_length_m;
        let (a, _) = profile.patch_mean(period - 1e-6, half, 1.0 / (2.0 * half), 0.0);
        let (b, _) = profile.patch_mean(period + 1e-6, half, 1.0 / (2.0 * half), 0.0);
        assert!((a - b).abs() < 1e-8, "{a} {b}");
    }
}
