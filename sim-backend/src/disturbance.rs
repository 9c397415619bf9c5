//! Disturbances the plant can be subjected to: the 1-cosine lateral wind gust
//! (Sec. 3.5.3), a sinusoidal track gap variation (case 4), a payload step,
//! and a lateral offset held and then released (cases 2-a / 2-b).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::track::TrackConfig;

/// The parameter file's gust: a lateral force at the centre of gravity.
pub use maglev_calibration::params::WindGust;

/// The gust's lateral force at time `t` (N, +y): it rises and falls with
/// 1-cosine edges of `rise_s` (MIL-F-8785C shape) and holds its amplitude between.
pub fn gust_force_n(g: &WindGust, t: f64) -> f64 {
    let edge = |tau: f64| 0.5 * (1.0 - (PI * (tau / g.rise_s).clamp(0.0, 1.0)).cos());
    if t <= g.start_s || t >= g.end_s {
        0.0
    } else {
        g.amplitude_n * edge(t - g.start_s).min(edge(g.end_s - t))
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
    /// The bogie runs along the girder (chapter 5); none: the bench's rigid
    /// rail. Scenario files give it as their own `[track]` table.
    #[serde(skip)]
    pub track: Option<TrackConfig>,
}

impl Disturbances {
    pub fn wind_force_n(&self, t: f64) -> f64 {
        self.wind_gust.map_or(0.0, |g| gust_force_n(&g, t))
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
