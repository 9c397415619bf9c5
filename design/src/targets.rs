//! Targets files (`calibration/gains/targets/<configuration>.toml`): a gain
//! file's every setting but its designed gains, and for each designed loop
//! the closed-loop poles it must realize. `place` solves the gains and
//! `writer` writes the gain file.
//!
//! The poles are those of the whole discrete closed loop at the nominal
//! gap (`maglev_controllers::analysis::loop_model`: the sampled bogie with
//! its coils, flexible modes and sensor delay, and the controller code
//! that runs, with its filters), in the s-plane (`s = ln z / Ts`), each
//! found among the poles whose eigenvector moves the named plant
//! coordinate most (`poles`).

use std::path::{Path, PathBuf};

use maglev_calibration::{read_toml, BogieParams, Checker, FileError, Loaded};
use maglev_controllers::gains::{Filters, MagnetLoss, Scheme};
use maglev_controllers::Mode;
use serde::Deserialize;

/// One targets file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Targets {
    /// The gain file's first comment lines.
    pub title: Vec<String>,
    pub scheme: Scheme,
    pub magnets: Vec<usize>,
    pub stagger: bool,
    pub current_limit_a: f64,
    pub setpoint_rate_m_s: f64,
    /// Comment lines above the filters.
    #[serde(default)]
    pub filters_note: Vec<String>,
    pub filters: Filters,
    /// Decentralized: the gap loop of every magnet.
    #[serde(default)]
    pub gap_loop: Option<PidTargets>,
    /// Centralized: the modal loops.
    #[serde(default)]
    pub modes: Option<ModeTargets>,
    #[serde(default)]
    pub flux_loop: Option<FluxTargets>,
    /// Comment lines at the end of the file.
    #[serde(default)]
    pub closing_note: Vec<String>,
    /// What the configuration does on losing a magnet (issue 21), after
    /// its comment lines.
    #[serde(default)]
    pub magnet_loss_note: Vec<String>,
    #[serde(default)]
    pub magnet_loss: Option<MagnetLoss>,
}

/// A pole's place in the s-plane: a real pole or a complex pair.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pair {
    pub wn_rad_s: f64,
    pub zeta: f64,
}

impl Pair {
    /// The pole above the real axis.
    pub fn s(&self) -> nalgebra::Complex<f64> {
        let z = self.zeta;
        nalgebra::Complex::new(-z * self.wn_rad_s, self.wn_rad_s * (1.0 - z * z).sqrt())
    }
}

/// The targets of one PID loop: one real pole and one complex pair, each
/// among the poles of a plant coordinate.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidTargets {
    /// The plant coordinate (`heave`, `roll`, ..., a flexible mode's name,
    /// `lateral`, `yaw`) whose poles the targets are.
    pub on: String,
    /// The real pole (rad/s, negative).
    pub real_rad_s: f64,
    /// The coordinate the real pole moves most, when not `on` (the twist
    /// loop's integrator moves yaw: T2's yaw row is its row, Sec. 4.7.1).
    #[serde(default)]
    pub real_on: Option<String>,
    pub pair: Pair,
    pub derivative_filter_s: f64,
    pub accel_limit_per_s2: f64,
    /// Comment lines above the loop's table.
    #[serde(default)]
    pub note: Vec<String>,
}

/// The modal loops of the centralized scheme.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeTargets {
    #[serde(default)]
    pub heave: Option<PidTargets>,
    #[serde(default)]
    pub roll: Option<PidTargets>,
    #[serde(default)]
    pub pitch: Option<PidTargets>,
    #[serde(default)]
    pub twist: Option<PidTargets>,
    #[serde(default)]
    pub lateral: Option<PidTargets>,
    #[serde(default)]
    pub yaw: Option<PidTargets>,
}

impl ModeTargets {
    pub fn listed(&self) -> Vec<(Mode, &PidTargets)> {
        let all = [
            &self.heave,
            &self.roll,
            &self.pitch,
            &self.twist,
            &self.lateral,
            &self.yaw,
        ];
        Mode::ALL
            .iter()
            .zip(all)
            .filter_map(|(m, t)| t.as_ref().map(|t| (*m, t)))
            .collect()
    }
}

/// The flux inner loop's target: the complex pair it forms on the heave
/// pattern of the whole loop (with the sensors' delay and the flux filter).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluxTargets {
    pub on: String,
    pub pair: Pair,
    #[serde(default)]
    pub note: Vec<String>,
}

/// The folder of the shipped targets files.
pub fn targets_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/gains/targets")
}

/// The targets file of a shipped configuration.
pub fn targets_path(name: &str) -> PathBuf {
    targets_dir().join(format!("{name}.toml"))
}

impl Targets {
    /// Reads and validates a targets file.
    pub fn load(path: &Path, params: &BogieParams) -> Result<Loaded<Self>, FileError> {
        let loaded: Loaded<Self> = read_toml(path)?;
        loaded.value.validate(params, path)?;
        Ok(loaded)
    }

    /// Every loop's targets, with the field that holds them.
    pub fn pid_loops(&self) -> Vec<(String, Option<Mode>, &PidTargets)> {
        let mut v = Vec::new();
        if let Some(g) = &self.gap_loop {
            v.push(("gap_loop".to_string(), None, g));
        }
        if let Some(m) = &self.modes {
            for (mode, t) in m.listed() {
                v.push((format!("modes.{}", mode.name()), Some(mode), t));
            }
        }
        v
    }

    pub fn validate(&self, params: &BogieParams, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let names = maglev_controllers::gate::coordinate_names(params);
        let known = |n: &str| names.iter().any(|k| k == n);
        let coordinate = |c: &mut Checker, field: &str, name: &str| {
            c.require(
                known(name),
                field,
                name,
                &format!("must name a plant coordinate: {}", names.join(", ")),
            )
        };
        let pair = |c: &mut Checker, field: &str, p: &Pair| {
            c.positive(&format!("{field}.wn_rad_s"), p.wn_rad_s);
            c.require(
                p.zeta.is_finite() && p.zeta > 0.0 && p.zeta < 1.0,
                &format!("{field}.zeta"),
                p.zeta,
                "must be between 0 and 1 (a complex pair, damped)",
            );
        };
        for (field, _, t) in self.pid_loops() {
            coordinate(&mut c, &format!("{field}.on"), &t.on);
            if let Some(r) = &t.real_on {
                coordinate(&mut c, &format!("{field}.real_on"), r);
            }
            c.require(
                t.real_rad_s.is_finite() && t.real_rad_s < 0.0,
                &format!("{field}.real_rad_s"),
                t.real_rad_s,
                "must be a stable real pole: below zero",
            );
            pair(&mut c, &format!("{field}.pair"), &t.pair);
            c.non_negative(
                &format!("{field}.derivative_filter_s"),
                t.derivative_filter_s,
            );
            c.positive(&format!("{field}.accel_limit_per_s2"), t.accel_limit_per_s2);
        }
        if let Some(f) = &self.flux_loop {
            coordinate(&mut c, "flux_loop.on", &f.on);
            pair(&mut c, "flux_loop.pair", &f.pair);
        }
        c.require(
            matches!(
                (self.scheme, &self.gap_loop, &self.modes),
                (Scheme::Decentralized, Some(_), None) | (Scheme::Centralized, None, Some(_))
            ),
            "scheme",
            format!("{:?}", self.scheme),
            "decentralized targets need [gap_loop] and no [modes.*]; centralized ones the reverse",
        );
        c.finish()
    }
}
