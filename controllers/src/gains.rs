//! Gain files (`calibration/gains/*.toml`): one per configuration, typed,
//! validated against the bogie's parameters on load with errors that name
//! the file, the field and the value, and turned into a running controller
//! by [`build_controller`].

use std::path::{Path, PathBuf};

use maglev_calibration::{read_toml, BogieParams, Checker, FileError, Loaded, MagnetModel};
use serde::{Deserialize, Serialize};

use crate::actuator::{Actuator, FluxLoopGains};
use crate::centralized::Centralized;
use crate::controller::{Controller, FrontEnd};
use crate::decentralized::Decentralized;
use crate::filters::FilterSpec;
use crate::geometry::{first_dependent_mode, Geometry, Mode};
use crate::pid::{Pid, PidGains};

/// Which control scheme a gain file configures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    Decentralized,
    Centralized,
}

/// A gain file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainFile {
    pub scheme: Scheme,
    /// 1-based ids of the magnets the controller drives.
    pub magnets: Vec<usize>,
    /// Whether the bogie is built with the stagger of Sec. 4.7.1.
    pub stagger: bool,
    /// Upper limit of every current command (A), at most the magnet's peak.
    pub current_limit_a: f64,
    /// The fastest a gap reference may move (m/s); mode references move at
    /// the rate that moves no gap or laser reading faster.
    pub setpoint_rate_m_s: f64,
    pub filters: Filters,
    /// Decentralized scheme: the PID of every magnet's gap.
    #[serde(default)]
    pub gap_loop: Option<LoopGains>,
    /// Centralized scheme: the PIDs of the controlled modes.
    #[serde(default)]
    pub modes: Option<ModeGains>,
    /// The flux inner loop; absent means none.
    #[serde(default)]
    pub flux_loop: Option<FluxLoopFile>,
    /// What the controller does when it loses a magnet (issue 21); a file
    /// with a flux inner loop must say.
    #[serde(default)]
    pub magnet_loss: Option<MagnetLoss>,
}

/// The controller's reaction to a lost magnet (a dead coil or amplifier,
/// or a gap reading no longer believed). The controller always lands on
/// the magnets left, reconfigured (`Controller::lose_magnet`); a flux
/// configuration also says whether its inner loop stays on for that
/// landing. Proven over every magnet, stage and configuration by
/// `tests/fault_campaign.rs` (SAFETY.md, "Losing a magnet").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagnetLoss {
    pub flux_loop: FluxOnLoss,
}

/// Whether the flux inner loop stays on after a magnet is lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FluxOnLoss {
    /// The landing on the magnets left keeps the flux loop.
    Keep,
    /// The landing drops it: currents from the force law alone.
    Drop,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Filters {
    pub gap: FilterFile,
    pub lateral: FilterFile,
    pub flux: FilterFile,
}

/// One signal's filters; each part optional.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterFile {
    #[serde(default)]
    pub lowpass_hz: Option<f64>,
    #[serde(default)]
    pub notch_hz: Option<f64>,
    #[serde(default)]
    pub notch_q: Option<f64>,
}

/// A PID in units per unit inertia: its output is an acceleration of the
/// loop's coordinate (m/s^2, rad/s^2, or modal units for twist), which the
/// scheme multiplies by the mass or inertia it moves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopGains {
    pub kp_per_s2: f64,
    pub ki_per_s3: f64,
    pub kd_per_s: f64,
    pub derivative_filter_s: f64,
    /// Output limit, in the coordinate's units per s^2.
    pub accel_limit_per_s2: f64,
}

/// The PIDs of the centralized scheme, by mode; absent modes are not controlled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeGains {
    #[serde(default)]
    pub heave: Option<LoopGains>,
    #[serde(default)]
    pub roll: Option<LoopGains>,
    #[serde(default)]
    pub pitch: Option<LoopGains>,
    #[serde(default)]
    pub twist: Option<LoopGains>,
    #[serde(default)]
    pub lateral: Option<LoopGains>,
    #[serde(default)]
    pub yaw: Option<LoopGains>,
}

impl ModeGains {
    /// The controlled modes with their gains, in `Mode::ALL` order.
    pub fn listed(&self) -> Vec<(Mode, LoopGains)> {
        let all = [
            self.heave,
            self.roll,
            self.pitch,
            self.twist,
            self.lateral,
            self.yaw,
        ];
        Mode::ALL
            .iter()
            .zip(all)
            .filter_map(|(m, g)| g.map(|g| (*m, g)))
            .collect()
    }
}

/// The flux inner loop's PI (`actuator`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluxLoopFile {
    pub kp_a_per_wb: f64,
    pub ki_a_per_wb_s: f64,
}

/// The folder of the shipped gain files.
pub fn gains_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/gains")
}

/// The eight shipped configurations: `{six,four}-{decentralized,centralized}[-flux]`.
pub const CONFIGURATIONS: [&str; 8] = [
    "six-decentralized",
    "six-decentralized-flux",
    "six-centralized",
    "six-centralized-flux",
    "four-decentralized",
    "four-decentralized-flux",
    "four-centralized",
    "four-centralized-flux",
];

/// The path of a shipped configuration's gain file.
pub fn gain_file_path(name: &str) -> PathBuf {
    gains_dir().join(format!("{name}.toml"))
}

impl FilterFile {
    pub fn spec(&self) -> FilterSpec {
        FilterSpec {
            lowpass_hz: self.lowpass_hz,
            notch: self.notch_hz.zip(self.notch_q),
        }
    }

    fn check(&self, c: &mut Checker, field: &str, nyquist_hz: f64) {
        if let Some(f) = self.lowpass_hz {
            c.require(
                f.is_finite() && f > 0.0 && f < nyquist_hz,
                &format!("{field}.lowpass_hz"),
                f,
                "must be above zero and below half the sample rate",
            );
        }
        if let Some(f) = self.notch_hz {
            c.require(
                f.is_finite() && f > 0.0 && f < nyquist_hz,
                &format!("{field}.notch_hz"),
                f,
                "must be above zero and below half the sample rate",
            );
        }
        c.require(
            self.notch_hz.is_some() == self.notch_q.is_some(),
            &format!("{field}.notch_q"),
            format!("{:?}", self.notch_q),
            "a notch needs both notch_hz and notch_q",
        );
        if let Some(q) = self.notch_q {
            c.positive(&format!("{field}.notch_q"), q);
        }
    }
}

impl LoopGains {
    fn check(&self, c: &mut Checker, field: &str) {
        c.positive(&format!("{field}.kp_per_s2"), self.kp_per_s2);
        c.non_negative(&format!("{field}.ki_per_s3"), self.ki_per_s3);
        c.non_negative(&format!("{field}.kd_per_s"), self.kd_per_s);
        c.non_negative(
            &format!("{field}.derivative_filter_s"),
            self.derivative_filter_s,
        );
        c.positive(
            &format!("{field}.accel_limit_per_s2"),
            self.accel_limit_per_s2,
        );
    }

    fn pid(&self, setpoint_rate_per_s: f64, sample_s: f64) -> Pid {
        Pid::new(
            PidGains {
                kp: self.kp_per_s2,
                ki: self.ki_per_s3,
                kd: self.kd_per_s,
                derivative_filter_s: self.derivative_filter_s,
                output_min: -self.accel_limit_per_s2,
                output_max: self.accel_limit_per_s2,
                setpoint_rate_per_s,
            },
            sample_s,
        )
    }
}

impl GainFile {
    /// Reads and validates a gain file against the bogie's parameters.
    pub fn load(path: &Path, params: &BogieParams) -> Result<Loaded<Self>, FileError> {
        let loaded: Loaded<Self> = read_toml(path)?;
        loaded.value.validate(params, path)?;
        Ok(loaded)
    }

    /// Loads one of the shipped configurations by name.
    pub fn shipped(name: &str, params: &BogieParams) -> Result<Self, FileError> {
        Self::load(&gain_file_path(name), params).map(|l| l.value)
    }

    /// Checks the file against itself and the bogie; the first problem
    /// names its field.
    pub fn validate(&self, params: &BogieParams, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let nyquist_hz = params.sensors.sample_rate_hz / 2.0;
        let mut seen = Vec::new();
        for (k, id) in self.magnets.iter().enumerate() {
            c.require(
                params.magnet_index(*id).is_some(),
                &format!("magnets[{k}]"),
                id,
                "is not a magnet of the parameter file's layout.magnets",
            );
            c.require(
                !seen.contains(id),
                &format!("magnets[{k}]"),
                id,
                "is named twice",
            );
            seen.push(*id);
        }
        c.require(
            !self.magnets.is_empty(),
            "magnets",
            "[]",
            "must name at least one magnet",
        );
        c.require(
            self.current_limit_a.is_finite()
                && self.current_limit_a > 0.0
                && self.current_limit_a <= params.magnet.max_peak_current_a,
            "current_limit_a",
            self.current_limit_a,
            "must be above zero and at most the parameter file's magnet.max_peak_current_a",
        );
        c.positive("setpoint_rate_m_s", self.setpoint_rate_m_s);
        self.filters.gap.check(&mut c, "filters.gap", nyquist_hz);
        self.filters
            .lateral
            .check(&mut c, "filters.lateral", nyquist_hz);
        self.filters.flux.check(&mut c, "filters.flux", nyquist_hz);
        if let Some(f) = &self.flux_loop {
            c.positive("flux_loop.kp_a_per_wb", f.kp_a_per_wb);
            c.non_negative("flux_loop.ki_a_per_wb_s", f.ki_a_per_wb_s);
        }

        match self.scheme {
            Scheme::Decentralized => {
                c.require(
                    self.modes.is_none(),
                    "modes",
                    "present",
                    "belongs to scheme = \"centralized\"; the decentralized scheme uses gap_loop",
                );
                match &self.gap_loop {
                    Some(g) => g.check(&mut c, "gap_loop"),
                    None => c.require(
                        false,
                        "gap_loop",
                        "missing",
                        "the decentralized scheme needs [gap_loop]",
                    ),
                }
            }
            Scheme::Centralized => {
                c.require(
                    self.gap_loop.is_none(),
                    "gap_loop",
                    "present",
                    "belongs to scheme = \"decentralized\"; the centralized scheme uses [modes.*]",
                );
                match &self.modes {
                    Some(m) => {
                        let listed = m.listed();
                        for (mode, g) in &listed {
                            g.check(&mut c, &format!("modes.{}", mode.name()));
                        }
                        c.require(
                            listed.first().map(|(m, _)| *m) == Some(Mode::Heave),
                            "modes.heave",
                            "missing",
                            "the centralized scheme must control heave",
                        );
                    }
                    None => c.require(
                        false,
                        "modes",
                        "missing",
                        "the centralized scheme needs [modes.*]",
                    ),
                }
            }
        }
        c.finish()?;
        // The checks that need the geometry.
        let geometry = Geometry::new(params, &self.magnets, self.stagger)
            .map_err(|why| FileError::new(file, "magnets", format!("{:?}", self.magnets), why))?;
        // A landing after a lost magnet (where the others share the weight)
        // must say what it does with the flux loop.
        let lands_after_a_loss = geometry
            .active_indices()
            .any(|i| geometry.shares_the_weight_without(1 << i));
        let mut c = Checker::new(file);
        c.require(
            self.flux_loop.is_none() || !lands_after_a_loss || self.magnet_loss.is_some(),
            "magnet_loss.flux_loop",
            "missing",
            "a configuration with a flux loop that lands after losing a magnet must say whether \
             it keeps the loop: [magnet_loss] flux_loop = \"keep\" or \"drop\" (SAFETY.md, \"Losing a magnet\")",
        );
        c.require(
            self.magnet_loss.is_none() || (self.flux_loop.is_some() && lands_after_a_loss),
            "magnet_loss",
            "present",
            if self.flux_loop.is_none() {
                "this configuration has no flux loop to keep or drop"
            } else {
                "no lost magnet of this set lands (the others cannot share the weight: a safe-off, \
                 unlandable_loss), so there is no landing to keep or drop the flux loop for"
            },
        );
        c.finish()?;
        if let (Scheme::Centralized, Some(m)) = (self.scheme, &self.modes) {
            let modes: Vec<Mode> = m.listed().iter().map(|(m, _)| *m).collect();
            let magnet = MagnetModel::new(&params.magnet);
            let z0 = params.gap.nominal_m;
            if let Some(bad) = first_dependent_mode(&modes, &|ms| geometry.t2(ms, &magnet, z0)) {
                return Err(FileError::new(
                    file,
                    format!("modes.{}", bad.name()),
                    "present",
                    format!(
                        "magnets {:?} (stagger = {}) cannot move this mode independently of the \
                         modes listed before it (T2 loses rank); remove it",
                        self.magnets, self.stagger
                    ),
                ));
            }
            if let Some(bad) =
                first_dependent_mode(&modes, &|ms| geometry.observation(ms).transpose())
            {
                return Err(FileError::new(
                    file,
                    format!("modes.{}", bad.name()),
                    "present",
                    format!(
                        "the gaps of magnets {:?} and the lasers cannot tell this mode from the \
                         ones before it (T1 loses rank); remove it",
                        self.magnets
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Builds the controller a validated gain file describes. `origin` names
/// the file in errors; the file is validated again here, so a bad one is
/// refused, never half built.
pub fn build_controller(
    params: &BogieParams,
    gains: &GainFile,
    origin: &Path,
) -> Result<Box<dyn Controller>, FileError> {
    gains.validate(params, origin)?;
    let sample_s = 1.0 / params.sensors.sample_rate_hz;
    let magnet = MagnetModel::new(&params.magnet);
    let geometry = Geometry::new(params, &gains.magnets, gains.stagger)
        .map_err(|why| FileError::new(origin, "magnets", format!("{:?}", gains.magnets), why))?;
    let front = FrontEnd::new(
        &gains.filters.gap.spec(),
        &gains.filters.lateral.spec(),
        &gains.filters.flux.spec(),
        magnet.pole_area_m2,
        sample_s,
    );
    let actuator = Actuator::new(
        magnet,
        params.amplifier.gain_v_per_a,
        params.magnet.coil_resistance_ohm,
        gains.current_limit_a,
        gains.flux_loop.map(|f| FluxLoopGains {
            kp_a_per_wb: f.kp_a_per_wb,
            ki_a_per_wb_s: f.ki_a_per_wb_s,
        }),
        sample_s,
    );
    let rate = gains.setpoint_rate_m_s;
    match (gains.scheme, &gains.gap_loop, &gains.modes) {
        (Scheme::Decentralized, Some(g), _) => {
            let pid = g.pid(rate, sample_s);
            Ok(Box::new(Decentralized::new(geometry, front, pid, actuator)))
        }
        (Scheme::Centralized, _, Some(m)) => {
            let listed = m.listed();
            let modes: Vec<Mode> = listed.iter().map(|(m, _)| *m).collect();
            let pids: Vec<Pid> = listed
                .iter()
                .map(|(mode, g)| {
                    // The rate that moves no gap or laser reading faster than `rate`.
                    let obs = geometry.observation(&[*mode]);
                    let reach = obs.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
                    g.pid(rate / reach, sample_s)
                })
                .collect();
            let t2 = geometry.t2(&modes, &magnet, params.gap.nominal_m);
            Centralized::new(geometry, front, &modes, &pids, t2, actuator)
                .map(|c| Box::new(c) as Box<dyn Controller>)
                .map_err(|why| FileError::new(origin, "modes", "", why))
        }
        _ => Err(FileError::new(
            origin,
            "scheme",
            format!("{:?}", gains.scheme),
            "has no gains",
        )),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn params() -> BogieParams {
        BogieParams::odu_bogie().unwrap()
    }

    fn shipped_text(name: &str) -> String {
        std::fs::read_to_string(gain_file_path(name)).unwrap()
    }

    /// `text` with its first `kp_per_s2 = ...` line set to `value`.
    pub(crate) fn with_first_kp(text: &str, value: &str) -> String {
        let start = text.find("kp_per_s2 = ").expect("a kp_per_s2 line");
        let end = start + text[start..].find('\n').expect("a line end");
        format!("{}kp_per_s2 = {value}{}", &text[..start], &text[end..])
    }

    fn parse(text: &str) -> Result<GainFile, FileError> {
        let origin = Path::new("test.toml");
        let g: GainFile = maglev_calibration::parse_toml(text, origin)?;
        g.validate(&params(), origin)?;
        Ok(g)
    }

    #[test]
    fn a_flux_configuration_must_say_what_it_does_after_losing_a_magnet() {
        let text = shipped_text("six-decentralized-flux");
        let without: String = text.split("[magnet_loss]").next().unwrap().to_string();
        assert_eq!(parse(&without).unwrap_err().field, "magnet_loss.flux_loop");
        let stray = shipped_text("six-decentralized") + "\n[magnet_loss]\nflux_loop = \"keep\"\n";
        assert_eq!(parse(&stray).unwrap_err().field, "magnet_loss");
        let bad = text.replace("flux_loop = \"keep\"", "flux_loop = \"maybe\"");
        assert!(parse(&bad).unwrap_err().field.starts_with("magnet_loss"));
        // Four magnets: every loss is a safe-off, there is no landing to say it for.
        let four =
            shipped_text("four-decentralized-flux") + "\n[magnet_loss]\nflux_loop = \"keep\"\n";
        let e = parse(&four).unwrap_err();
        assert_eq!(e.field, "magnet_loss");
        assert!(
            e.to_string().contains("no lost magnet of this set lands"),
            "{e}"
        );
    }

    #[test]
    fn every_shipped_gain_file_loads_and_builds() {
        let p = params();
        for name in CONFIGURATIONS {
            let g = GainFile::shipped(name, &p).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(g.flux_loop.is_some(), name.ends_with("-flux"), "{name}");
            assert_eq!(g.magnets.len(), if name.starts_with("six") { 6 } else { 4 });
            build_controller(&p, &g, &gain_file_path(name)).unwrap();
        }
    }

    #[test]
    fn a_negative_gain_is_refused_naming_its_field() {
        let text = with_first_kp(&shipped_text("six-centralized"), "-5.0");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "modes.heave.kp_per_s2");
        assert_eq!(e.value, "-5");
        assert!(e.to_string().contains("test.toml"));
    }

    #[test]
    fn four_magnets_cannot_be_given_a_lateral_loop() {
        let text = shipped_text("four-centralized")
            + "\n[modes.lateral]\nkp_per_s2 = 770.0\nki_per_s3 = 0.0\nkd_per_s = 45.0\nderivative_filter_s = 0.002\naccel_limit_per_s2 = 1.0\n";
        let e = parse(&text).unwrap_err();
        assert_eq!(e.field, "modes.lateral");
    }

    #[test]
    fn yaw_beside_twist_is_refused_because_t2_loses_rank() {
        let text = shipped_text("six-centralized")
            + "\n[modes.yaw]\nkp_per_s2 = 770.0\nki_per_s3 = 0.0\nkd_per_s = 45.0\nderivative_filter_s = 0.002\naccel_limit_per_s2 = 1.0\n";
        assert_eq!(parse(&text).unwrap_err().field, "modes.yaw");
    }

    #[test]
    fn unknown_fields_magnets_and_limits_are_named() {
        let text = shipped_text("six-decentralized").replace("kd_per_s", "kd_per_second");
        assert!(parse(&text).unwrap_err().field.starts_with("gap_loop"));
        let text = shipped_text("six-decentralized").replace(
            "magnets = [1, 2, 3, 4, 5, 6]",
            "magnets = [1, 2, 3, 4, 5, 9]",
        );
        assert_eq!(parse(&text).unwrap_err().field, "magnets[5]");
        let text = shipped_text("six-decentralized")
            .replace("current_limit_a = 35.0", "current_limit_a = 80.0");
        let e = parse(&text).unwrap_err();
        assert_eq!(
            (e.field.as_str(), e.value.as_str()),
            ("current_limit_a", "80")
        );
        let text =
            shipped_text("six-decentralized").replace("notch_hz = 57.0", "notch_hz = 6000.0");
        assert_eq!(parse(&text).unwrap_err().field, "filters.gap.notch_hz");
    }

    #[test]
    fn a_centralized_file_without_modes_is_refused() {
        let text = shipped_text("six-decentralized")
            .replace("scheme = \"decentralized\"", "scheme = \"centralized\"");
        assert_eq!(parse(&text).unwrap_err().field, "gap_loop");
    }
}
