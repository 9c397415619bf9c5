//! The daemon's configuration file (`daemon/maglevd.toml` is the shipped
//! one): which parameter and channel-map files, the loop's rate and rings,
//! the real-time options, and the logger. Every field has a default;
//! unknown fields are refused. Relative paths are from the file's folder.

use std::path::{Path, PathBuf};

use maglev_calibration::{read_toml, Checker, FileError};
use maglev_controllers::gate::StabilityFloors;
use serde::{Deserialize, Serialize};

use crate::interlock::{Fault, Reaction};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The bogie's parameter file.
    pub params: PathBuf,
    /// The DAQ channel map.
    pub channel_map: PathBuf,
    /// Where `maglevd run NAME` looks for `NAME.toml`.
    pub procedures_dir: PathBuf,
    /// The sensor calibration file a run uses when `--sensor-calibration`
    /// names none (calibration/README.md); absent: the nominal curves.
    pub sensor_calibration: Option<PathBuf>,
    #[serde(rename = "loop")]
    pub rt_loop: LoopConfig,
    pub realtime: RealtimeConfig,
    pub log: LogConfig,
    /// The interlock table (issue 5, SAFETY.md).
    pub interlocks: InterlocksConfig,
    /// Which backends refuse to run on the nominal curves.
    pub require_sensor_calibration: RequireSensorCalibration,
    /// The stability gate every gain file passes before `check`, `run`
    /// and `serve`'s start: the discrete closed loop stable over the
    /// operating range of gaps, every loop's margins above these floors.
    pub stability: StabilityFloors,
}

/// Per backend, whether a run needs a sensor calibration file. The lab's
/// sensors are not their data sheets' (offsets, gains, the probes' bow):
/// the comedi backend always needs one, and the file refuses `comedi = false`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RequireSensorCalibration {
    /// The simulated bogie (its sensors are nominal unless `--sim-sensor-errors`).
    pub sim: bool,
    /// The lab's boards.
    pub comedi: bool,
}

impl Default for RequireSensorCalibration {
    fn default() -> Self {
        Self {
            sim: false,
            comedi: true,
        }
    }
}

/// One interlock as data: its limit, how long its condition must hold
/// before it trips (debounce), the reaction, and the deadline it promises
/// from the condition's onset to the trip (the tests check it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterlockSpec {
    /// The limit in SI units; absent: the parameter file's value (gap,
    /// current, saturation limits) or none (e-stop, DAQ error).
    #[serde(default)]
    pub limit: Option<f64>,
    #[serde(default)]
    pub debounce_s: f64,
    pub reaction: Reaction,
    pub deadline_s: f64,
}

impl InterlockSpec {
    const fn new(limit: Option<f64>, debounce_s: f64, reaction: Reaction, deadline_s: f64) -> Self {
        Self {
            limit,
            debounce_s,
            reaction,
            deadline_s,
        }
    }
}

/// The interlock table: one entry per fault, named as the fault is in the
/// log (`Fault::name`), each proven by a test in `tests/interlocks.rs`.
/// Faults outside it keep their built-in limits and reactions (SAFETY.md
/// lists them): monitor readings out of band, overruns, stage failures and
/// operator aborts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InterlocksConfig {
    /// The simulated amplifiers disable themselves when the heartbeat line
    /// has not toggled for this long (s).
    pub heartbeat_watchdog_s: f64,
    /// Time constant of each coil's I^2 t thermal model (s; the
    /// `coil_thermal` entry's limit is the RMS current it may settle at).
    pub coil_thermal_time_constant_s: f64,
    /// `gap_flux_disagree` judges a magnet only while its monitored current
    /// is at least this (A): below it B is a few Hall noise steps and the
    /// gap from Eq. 2.55 means nothing.
    pub gap_flux_min_current_a: f64,
    /// The longest the loop may go without a control update (a scan read
    /// and the outputs written), as a fraction of the open-loop heave
    /// pole's e-folding time (`rt::heave_e_folding_s`, SAFETY.md): beyond
    /// it `daq_error` trips; within it a failed read is retried.
    pub control_free_fraction: f64,
    pub gap_below_min_safe: InterlockSpec,
    pub gap_above_max_safe: InterlockSpec,
    pub lateral_limit: InterlockSpec,
    pub coil_over_current: InterlockSpec,
    pub current_disagree: InterlockSpec,
    pub amplifier_fault: InterlockSpec,
    pub estop: InterlockSpec,
    pub software_estop: InterlockSpec,
    pub sensor_invalid: InterlockSpec,
    pub sensor_stuck: InterlockSpec,
    pub daq_error: InterlockSpec,
    pub coil_thermal: InterlockSpec,
    pub flux_over_limit: InterlockSpec,
    pub gap_flux_disagree: InterlockSpec,
    /// A gap against what the other gaps' modes predict (six magnets only;
    /// judged while levitating, at `gap_flux_min_current_a` or more).
    pub gap_mode_residual: InterlockSpec,
    /// A lost magnet leaving magnets that cannot share the weight, each at
    /// least `limit` of an even share (`Geometry::MIN_SHARE_OF_EVEN`).
    pub unlandable_loss: InterlockSpec,
    pub wakeup_latency: InterlockSpec,
    pub logger_failure: InterlockSpec,
}

impl Default for InterlocksConfig {
    fn default() -> Self {
        use Reaction::{Land, SafeOff, Warn};
        Self {
            heartbeat_watchdog_s: 0.005,
            coil_thermal_time_constant_s: 60.0,
            gap_flux_min_current_a: 5.0,
            control_free_fraction: 0.2,
            gap_below_min_safe: InterlockSpec::new(None, 0.0, Land, 0.0002),
            gap_above_max_safe: InterlockSpec::new(None, 0.0, Land, 0.0002),
            lateral_limit: InterlockSpec::new(Some(0.005), 0.001, Land, 0.0012),
            coil_over_current: InterlockSpec::new(None, 0.0, SafeOff, 0.0002),
            current_disagree: InterlockSpec::new(Some(4.0), 0.02, Land, 0.030),
            amplifier_fault: InterlockSpec::new(None, 0.0, SafeOff, 0.0002),
            estop: InterlockSpec::new(None, 0.0, SafeOff, 0.0002),
            software_estop: InterlockSpec::new(None, 0.0, SafeOff, 0.0002),
            sensor_invalid: InterlockSpec::new(None, 0.0, Land, 0.0002),
            sensor_stuck: InterlockSpec::new(Some(0.05), 0.0, Land, 0.0502),
            daq_error: InterlockSpec::new(None, 0.0, SafeOff, 0.0049),
            coil_thermal: InterlockSpec::new(None, 0.0, Land, 0.0002),
            flux_over_limit: InterlockSpec::new(Some(0.9), 0.0, Land, 0.0002),
            gap_flux_disagree: InterlockSpec::new(Some(0.002), 0.01, Land, 0.02),
            gap_mode_residual: InterlockSpec::new(Some(0.001), 0.005, Land, 0.015),
            unlandable_loss: InterlockSpec::new(Some(0.25), 0.0, SafeOff, 0.0002),
            wakeup_latency: InterlockSpec::new(Some(0.002), 0.0, Warn, 0.0002),
            logger_failure: InterlockSpec::new(None, 0.0, Land, 1.64),
        }
    }
}

impl InterlocksConfig {
    /// Every entry with its fault, in table order.
    pub fn entries(&self) -> [(Fault, &InterlockSpec); 18] {
        [
            (Fault::GapBelowMinSafe, &self.gap_below_min_safe),
            (Fault::GapAboveMaxSafe, &self.gap_above_max_safe),
            (Fault::LateralLimit, &self.lateral_limit),
            (Fault::CoilOverCurrent, &self.coil_over_current),
            (Fault::CurrentDisagree, &self.current_disagree),
            (Fault::AmplifierFault, &self.amplifier_fault),
            (Fault::EStop, &self.estop),
            (Fault::SoftwareEStop, &self.software_estop),
            (Fault::SensorInvalid, &self.sensor_invalid),
            (Fault::SensorStuck, &self.sensor_stuck),
            (Fault::DaqError, &self.daq_error),
            (Fault::CoilThermal, &self.coil_thermal),
            (Fault::FluxOverLimit, &self.flux_over_limit),
            (Fault::GapFluxDisagree, &self.gap_flux_disagree),
            (Fault::GapModeResidual, &self.gap_mode_residual),
            (Fault::UnlandableLoss, &self.unlandable_loss),
            (Fault::WakeupLatency, &self.wakeup_latency),
            (Fault::LoggerFailure, &self.logger_failure),
        ]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Ticks per second. The controllers are discretized at this rate (it
    /// replaces the parameter file's `sensors.sample_rate_hz` for the run).
    pub rate_hz: f64,
    /// Capacity of the sample ring to the logger (samples).
    pub sample_ring: usize,
    /// Capacity of the event ring (events).
    pub event_ring: usize,
    /// Capacity of the command ring into the loop.
    pub command_ring: usize,
    /// More consecutive overruns than this trip a controlled landing.
    pub max_consecutive_overruns: u32,
    /// After the procedure ends, the loop keeps recording with the outputs
    /// safe until the bogie has been at rest for `rest_settle_s` (s), for
    /// `rest_timeout_s` at most (`rt::RestWatch`).
    pub rest_settle_s: f64,
    pub rest_timeout_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Lock all pages in memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`).
    pub mlockall: bool,
    /// SCHED_FIFO priority of the loop thread (1..99); absent: normal scheduling.
    pub sched_fifo_priority: Option<i32>,
    /// Pin the loop thread to this CPU; absent: no pinning.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Where run logs go when `--log-dir` is not given.
    pub dir: PathBuf,
    /// The logger closes a chunk and flushes the file at least this often (s).
    pub flush_interval_s: f64,
    pub zstd_level: u32,
    /// A chunk is closed when it reaches this many bytes (before compression).
    pub chunk_size_bytes: u64,
    /// The largest a run's log file may grow (bytes); absent: no cap. A
    /// write past it fails as a full disk would: the `logger_failure`
    /// interlock reacts.
    pub max_file_bytes: Option<u64>,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10_000.0,
            sample_ring: 16_384,
            event_ring: 1024,
            command_ring: 64,
            max_consecutive_overruns: 10,
            rest_settle_s: 0.1,
            rest_timeout_s: 3.0,
        }
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("runs"),
            flush_interval_s: 1.0,
            zstd_level: 3,
            chunk_size_bytes: 4 << 20,
            max_file_bytes: None,
        }
    }
}

fn repo() -> PathBuf {
    tidy(&Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
}

/// `a/b/../c` -> `a/c`, lexically (no file system access), so paths in
/// messages and logs read as the operator would write them.
pub fn tidy(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other.as_os_str()),
        }
    }
    out
}

impl Default for Config {
    fn default() -> Self {
        Self {
            params: repo().join("calibration/bogie/odu-bogie.toml"),
            channel_map: repo().join("calibration/channels/lab-ni-pcimio.toml"),
            procedures_dir: repo().join("calibration/procedures"),
            rt_loop: LoopConfig::default(),
            realtime: RealtimeConfig::default(),
            log: LogConfig::default(),
            interlocks: InterlocksConfig::default(),
            sensor_calibration: None,
            require_sensor_calibration: RequireSensorCalibration::default(),
            stability: StabilityFloors::default(),
        }
    }
}

/// The shipped configuration file.
pub fn default_config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("maglevd.toml")
}

impl Config {
    /// Reads and validates a config file; relative paths become relative to its folder.
    pub fn load(path: &Path) -> Result<(Self, String), FileError> {
        let loaded = read_toml::<Config>(path)?;
        let mut c = loaded.value;
        let base = path.parent().unwrap_or(Path::new("."));
        let calibration = c.sensor_calibration.as_mut();
        for p in [&mut c.params, &mut c.channel_map, &mut c.procedures_dir]
            .into_iter()
            .chain(calibration)
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
            *p = tidy(p);
        }
        // `log.dir` stays relative to the working directory, like `--log-dir`.
        c.validate(path)?;
        Ok((c, loaded.sha256_hex))
    }

    /// The checks that need the parameter file: the flux limit must be
    /// reachable (inside the Hall sensors' range, where a reading is still
    /// valid) and at most the iron's saturation.
    pub fn check_against_params(
        &self,
        file: &Path,
        params: &maglev_calibration::BogieParams,
    ) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let hall_max_t = params.sensors.hall_sensor.range_t[1];
        let sat_t = params.magnet.saturation_flux_density_t;
        let flux_t = self.interlocks.flux_over_limit.limit.unwrap_or(sat_t);
        c.require(
            flux_t < hall_max_t && flux_t <= sat_t,
            "interlocks.flux_over_limit.limit",
            flux_t,
            &format!(
                "must be below the Hall sensors' range ({hall_max_t} T, beyond it a reading is \
                 sensor_invalid) and at most magnet.saturation_flux_density_t ({sat_t} T)"
            ),
        );
        c.finish()
    }

    /// Every way this config weakens a safety reaction against the
    /// built-in table ([`InterlocksConfig::default`], SAFETY.md): a lower
    /// reaction, a looser limit (every tabled limit trips above it), a
    /// longer debounce, a slower heartbeat watchdog or thermal model, a
    /// higher current before the flux check judges, more overruns
    /// tolerated. Allowed (a test bench may need it), but `maglevd` warns
    /// at every start and records the list in the log (`maglevd.run`,
    /// `weakened_safety`).
    pub fn weakened_safety(&self) -> Vec<String> {
        let built_in = InterlocksConfig::default();
        let il = &self.interlocks;
        let mut out = Vec::new();
        let mut weaker = Vec::new();
        let mut more = |field: &str, now: f64, was: f64, unit: &str| {
            if now > was {
                out.push(format!(
                    "{field} = {now}{unit}, looser than the built-in {was}{unit}"
                ));
            }
        };
        more(
            "interlocks.heartbeat_watchdog_s",
            il.heartbeat_watchdog_s,
            built_in.heartbeat_watchdog_s,
            " s",
        );
        more(
            "interlocks.coil_thermal_time_constant_s",
            il.coil_thermal_time_constant_s,
            built_in.coil_thermal_time_constant_s,
            " s",
        );
        more(
            "interlocks.gap_flux_min_current_a",
            il.gap_flux_min_current_a,
            built_in.gap_flux_min_current_a,
            " A",
        );
        more(
            "loop.max_consecutive_overruns",
            f64::from(self.rt_loop.max_consecutive_overruns),
            f64::from(LoopConfig::default().max_consecutive_overruns),
            "",
        );
        for ((fault, now), (_, was)) in il.entries().iter().zip(built_in.entries().iter()) {
            let name = fault.name();
            if let (Some(n), Some(w)) = (now.limit, was.limit) {
                more(&format!("interlocks.{name}.limit"), n, w, "");
            }
            more(
                &format!("interlocks.{name}.debounce_s"),
                now.debounce_s,
                was.debounce_s,
                " s",
            );
            if now.reaction < was.reaction {
                weaker.push(format!(
                    "interlocks.{name}.reaction = {}, weaker than the built-in {}",
                    now.reaction.name(),
                    was.reaction.name()
                ));
            }
        }
        out.extend(weaker);
        out
    }

    pub fn validate(&self, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let l = &self.rt_loop;
        c.require(
            l.rate_hz.is_finite() && (100.0..=100_000.0).contains(&l.rate_hz),
            "loop.rate_hz",
            l.rate_hz,
            "must be between 100 and 100000 ticks per second",
        );
        for (field, v) in [
            ("loop.sample_ring", l.sample_ring),
            ("loop.event_ring", l.event_ring),
            ("loop.command_ring", l.command_ring),
        ] {
            c.require(v >= 16, field, v, "must hold at least 16 entries");
        }
        c.require(
            l.rest_settle_s.is_finite() && (0.0..=1.0).contains(&l.rest_settle_s),
            "loop.rest_settle_s",
            l.rest_settle_s,
            "must be between 0 and 1 s",
        );
        c.require(
            l.rest_timeout_s.is_finite() && (0.5..=30.0).contains(&l.rest_timeout_s),
            "loop.rest_timeout_s",
            l.rest_timeout_s,
            "must be between 0.5 and 30 s (a drop onto the skids takes about 0.1 s)",
        );
        let f = self.interlocks.control_free_fraction;
        c.require(
            f.is_finite() && f > 0.0 && f <= 1.0,
            "interlocks.control_free_fraction",
            f,
            "must be above 0 and at most 1 (of the heave pole's e-folding time, ~23 ms)",
        );
        if let Some(p) = self.realtime.sched_fifo_priority {
            c.require(
                (1..=99).contains(&p),
                "realtime.sched_fifo_priority",
                p,
                "must be a SCHED_FIFO priority, 1..99",
            );
        }
        c.require(
            self.log.flush_interval_s.is_finite()
                && self.log.flush_interval_s > 0.0
                && self.log.flush_interval_s <= 1.0,
            "log.flush_interval_s",
            self.log.flush_interval_s,
            "must be above zero and at most 1 s (a crash loses at most that)",
        );
        c.require(
            (1..=19).contains(&self.log.zstd_level),
            "log.zstd_level",
            self.log.zstd_level,
            "must be a zstd level, 1..19",
        );
        c.require(
            self.log.chunk_size_bytes >= 4096,
            "log.chunk_size_bytes",
            self.log.chunk_size_bytes,
            "must be at least 4096",
        );
        if let Some(b) = self.log.max_file_bytes {
            c.require(
                b >= 65_536,
                "log.max_file_bytes",
                b,
                "must be at least 65536 (the header and the recorded files come first)",
            );
        }
        c.require(
            self.require_sensor_calibration.comedi,
            "require_sensor_calibration.comedi",
            self.require_sensor_calibration.comedi,
            "must be true: the lab's sensors are not their data sheets' curves, so the comedi backend never runs on nominal ones",
        );
        self.stability.check(&mut c, "stability");
        let il = &self.interlocks;
        c.require(
            il.heartbeat_watchdog_s.is_finite() && il.heartbeat_watchdog_s >= 2.0 / l.rate_hz,
            "interlocks.heartbeat_watchdog_s",
            il.heartbeat_watchdog_s,
            "must be at least two ticks (the heartbeat toggles once a tick)",
        );
        c.require(
            il.coil_thermal_time_constant_s.is_finite() && il.coil_thermal_time_constant_s > 0.0,
            "interlocks.coil_thermal_time_constant_s",
            il.coil_thermal_time_constant_s,
            "must be above zero",
        );
        c.require(
            il.gap_flux_min_current_a.is_finite() && il.gap_flux_min_current_a > 0.0,
            "interlocks.gap_flux_min_current_a",
            il.gap_flux_min_current_a,
            "must be above zero (at zero current Eq. 2.55 gives no gap)",
        );
        c.require(
            il.unlandable_loss.limit.is_none_or(|v| v <= 1.0),
            "interlocks.unlandable_loss.limit",
            il.unlandable_loss.limit.unwrap_or(0.0),
            "is a fraction of an even share of the weight: at most 1",
        );
        for (f, spec) in il.entries() {
            let field = |x: &str| format!("interlocks.{}.{x}", f.name());
            c.require(
                spec.debounce_s.is_finite() && spec.debounce_s >= 0.0,
                &field("debounce_s"),
                spec.debounce_s,
                "must be zero or more seconds",
            );
            c.require(
                spec.deadline_s.is_finite() && spec.deadline_s >= spec.debounce_s,
                &field("deadline_s"),
                spec.deadline_s,
                "must be finite and not below debounce_s (the trip cannot beat its debounce)",
            );
            if let Some(v) = spec.limit {
                c.require(
                    v.is_finite() && v > 0.0,
                    &field("limit"),
                    v,
                    "must be above zero",
                );
            }
            c.require(
                spec.reaction >= Reaction::Warn,
                &field("reaction"),
                spec.reaction.name(),
                "must be warn, land or safe_off",
            );
        }
        c.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flux_limit_the_hall_sensors_cannot_read_is_refused() {
        let params = maglev_calibration::BogieParams::odu_bogie().expect("the parameter file");
        let file = Path::new("maglevd.toml");
        let mut c = Config::default();
        assert!(c.check_against_params(file, &params).is_ok());
        // Absent: the saturation limit, 1.6 T, beyond the Hall sensors' 1 T.
        c.interlocks.flux_over_limit.limit = None;
        let e = c
            .check_against_params(file, &params)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("interlocks.flux_over_limit.limit") && e.contains("1.6"),
            "{e}"
        );
    }

    #[test]
    fn a_gap_mode_residual_limit_at_or_below_zero_is_refused_naming_the_field() {
        let file = Path::new("maglevd.toml");
        let mut c = Config::default();
        c.interlocks.gap_mode_residual.limit = Some(0.0);
        let e = c.validate(file).unwrap_err().to_string();
        assert!(
            e.contains("maglevd.toml") && e.contains("interlocks.gap_mode_residual.limit"),
            "{e}"
        );
    }

    #[test]
    fn a_weakened_reaction_limit_or_debounce_is_named_and_the_shipped_config_has_none() {
        let (c, _) = Config::load(&default_config_path()).expect("the shipped config");
        assert!(c.weakened_safety().is_empty(), "{:?}", c.weakened_safety());
        let mut c = Config::default();
        c.interlocks.estop.reaction = Reaction::Warn;
        c.interlocks.lateral_limit.limit = Some(0.008);
        c.interlocks.gap_flux_disagree.debounce_s = 0.05;
        c.interlocks.lateral_limit.debounce_s = 0.0; // stricter: not named
        let w = c.weakened_safety();
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(w.iter().any(|l| l == "interlocks.estop.reaction = warn, weaker than the built-in safe_off"), "{w:?}");
        assert!(
            w.iter()
                .any(|l| l.starts_with("interlocks.lateral_limit.limit = 0.008")),
            "{w:?}"
        );
        assert!(
            w.iter()
                .any(|l| l.starts_with("interlocks.gap_flux_disagree.debounce_s")),
            "{w:?}"
        );
    }

    #[test]
    fn the_shipped_interlock_table_is_the_built_in_default_written_out() {
        let (c, _) = Config::load(&default_config_path()).expect("the shipped config");
        assert_eq!(c.interlocks, InterlocksConfig::default());
        let mut names: Vec<&str> = c
            .interlocks
            .entries()
            .iter()
            .map(|(f, _)| f.name())
            .collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(
            names.len(),
            c.interlocks.entries().len(),
            "one entry per fault"
        );
    }
}
