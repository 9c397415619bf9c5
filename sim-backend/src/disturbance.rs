//! Disturbances the plant can be subjected to: the 1-cosine lateral wind gust
//! (Sec. 3.5.3), a sinusoidal track gap variation (case 4), a payload step,
//! and a lateral offset held and then released (cases 2-a / 2-b).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

/// A lateral force at the centre of gravity rising and falling with
/// 1-cosine edges (MIL-F-8785C shape) and holding its amplitude between.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindGust {
    pub amplitude_n: f64,
    pub start_s: f64,
    pub end_s: f64,
    pub rise_s: f64,
}

impl WindGust {
    pub fn from_params(p: &maglev_calibration::params::WindGust) -> Self {
        Self {
            amplitude_n: p.amplitude_n,
            start_s: p.start_s,
            end_s: p.end_s,
            rise_s: p.rise_s,
        }
    }

    /// The lateral force at time `t` (N, +y).
    pub fn force_n(&self, t: f64) -> f64 {
        let edge = |tau: f64| 0.5 * (1.0 - (PI * (tau / self.rise_s).clamp(0.0, 1.0)).cos());
        if t <= self.start_s || t >= self.end_s {
            0.0
        } else {
            self.amplitude_n * edge(t - self.start_s).min(edge(self.end_s - t))
        }
    }
}

/// The rail moving up and down under every magnet alike: `r(t) = A sin(2 pi f (t - t0))`
/// for `duration_s` from `start_s` (down positive: a lower rail closes the gaps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GapVariation {
    pub amplitude_m: f64,
    pub freq_hz: f64,
    pub start_s: f64,
    pub duration_s: f64,
}

impl GapVariation {
    /// The rail's downward displacement and its rate at `t`.
    pub fn rail_m(&self, t: f64) -> (f64, f64) {
        let tau = t - self.start_s;
        if tau <= 0.0 || tau >= self.duration_s {
            return (0.0, 0.0);
        }
        let w = 2.0 * PI * self.freq_hz;
        (
            self.amplitude_m * (w * tau).sin(),
            self.amplitude_m * w * (w * tau).cos(),
        )
    }
}

/// Extra mass set on the bogie's centre of gravity at `time_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadStep {
    pub time_s: f64,
    pub mass_kg: f64,
}

/// The bogie held at a lateral offset (yaw zero) until `release_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LateralRelease {
    pub offset_m: f64,
    pub release_s: f64,
}

/// Everything that acts on the plant besides its magnets.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    #[serde(default)]
    pub wind_gust: Option<WindGust>,
    #[serde(default)]
    pub gap_variation: Option<GapVariation>,
    #[serde(default)]
    pub payload_step: Option<PayloadStep>,
    #[serde(default)]
    pub lateral_release: Option<LateralRelease>,
}

impl Disturbances {
    pub fn wind_force_n(&self, t: f64) -> f64 {
        self.wind_gust.map_or(0.0, |g| g.force_n(t))
    }

    pub fn rail_m(&self, t: f64) -> (f64, f64) {
        self.gap_variation.map_or((0.0, 0.0), |g| g.rail_m(t))
    }

    pub fn payload_kg(&self, t: f64) -> f64 {
        self.payload_step
            .filter(|p| t >= p.time_s)
            .map_or(0.0, |p| p.mass_kg)
    }

    /// The lateral offset the bogie is held at, while it is held.
    pub fn lateral_hold_m(&self, t: f64) -> Option<f64> {
        self.lateral_release
            .filter(|r| t < r.release_s)
            .map(|r| r.offset_m)
    }
}
