//! One run from the command line's point of view: load and validate every
//! file, build the backend and the controller, start the logger and the
//! loop's thread, relay signals as an abort, and summarize.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use maglev_calibration::sensor_cal::SensorCalibration;
use maglev_calibration::{sha256_hex, BogieParams, FileError, Loaded};
use maglev_controllers::gains::FluxOnLoss;
use maglev_controllers::gate::{check_stability, GateRefusal, GateReport, StabilityFloors};
use maglev_controllers::{build_controller, GainFile, Geometry};
use maglev_drivers::channel_map::MapMode;
use maglev_drivers::comedi::{hw_check, ComediDaq, HwCheckOptions, OpenOptions};
use maglev_drivers::{ChannelMap, Daq, SensorModels};
use maglev_sim::plant::ContactLog;
use maglev_sim::remote::{Hello, RemoteDaq, RemoteOptions};
use maglev_sim::{
    BenchInputs, FaultSchedule, RestingBench, SafetyLog, SensorErrors, SensorSet, SimDaq,
    StaggerLayout,
};
use serde_json::{json, Value};

use crate::config::{default_config_path, Config};
use crate::interlock::Fault;
use crate::logger::{self, LoggerReport, LoggerSetup, RecordedFile, RideWindow, Tap};
use crate::procedure::{self, Procedure, StageKind};
use crate::rt::{
    self, Command, Estimator, InterlockLimits, LoopIo, LoopReport, LoopSetup, Plan, RestWatch,
    Timing,
};
use crate::sample::MAGNETS;

/// Which DAQ the run drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// The simulated bogie (maglev-sim), in lockstep unless paced.
    Sim,
    /// The lab's comedi boards.
    Comedi,
    /// The simulated bogie out of process (`maglev-sim serve`), reached
    /// through its virtual DAQ socket (`--sim-socket`); runs paced only.
    SimRemote,
}

/// Why a run could not start or did not finish its bookkeeping.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("{0}")]
    File(#[from] FileError),
    #[error("{0}")]
    Backend(String),
    #[error("{0}")]
    Log(String),
    #[error("{0}")]
    Thread(String),
}

/// What `maglevd run` is asked to do.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// A procedure name (`six-decentralized`) or a path to a procedure file.
    pub procedure: String,
    pub backend: Backend,
    pub config: Option<PathBuf>,
    pub log_dir: Option<PathBuf>,
    /// Hold the simulated bogie to wall-clock time.
    pub paced: bool,
    /// The sensor noise seed of the simulated bogie.
    pub seed: u64,
    /// Abort this many seconds after the loop starts (a drill of the landing path).
    pub abort_after_s: Option<f64>,
    /// The simulated bench's e-stop and amplifier fault lines.
    pub bench: BenchInputs,
    /// Faults the simulated bench injects, at plant times (sim backend only).
    pub faults: FaultSchedule,
    /// A fault schedule file (`maglevd run --faults`, `calibration/faults/`):
    /// its faults join `faults`, and the file is recorded in the log.
    pub faults_file: Option<PathBuf>,
    /// Press the software e-stop this many seconds after the loop starts.
    pub software_estop_after_s: Option<f64>,
    /// A sensor calibration file: its records replace the nominal volts -> SI
    /// models of their sensors (preflight checks it and its serials).
    pub sensor_calibration: Option<PathBuf>,
    /// Give the simulated sensors curves of their own, off their nominal ones.
    pub sim_sensor_errors: Option<SensorErrors>,
    /// The socket of `maglev-sim serve` (`--backend sim-remote`).
    pub sim_socket: Option<PathBuf>,
}

impl RunOptions {
    pub fn new(procedure: &str) -> Self {
        Self {
            procedure: procedure.to_string(),
            backend: Backend::Sim,
            config: None,
            log_dir: None,
            paced: false,
            seed: 1,
            abort_after_s: None,
            bench: BenchInputs::default(),
            faults: FaultSchedule::default(),
            faults_file: None,
            software_estop_after_s: None,
            sensor_calibration: None,
            sim_sensor_errors: None,
            sim_socket: None,
        }
    }
}

/// Every file a run uses, loaded and validated.
pub struct Prepared {
    pub config: Config,
    pub config_file: RecordedFile,
    pub params: BogieParams,
    pub channel_map: ChannelMap,
    pub procedure: Procedure,
    pub files: Vec<RecordedFile>,
    /// The volts -> SI models: nominal, or from the sensor calibration file.
    pub sensor_models: SensorModels,
    /// Every fault the simulated bench injects: `RunOptions::faults` and the file's.
    pub faults: FaultSchedule,
    /// What the stability gate found on the gain file.
    pub stability: Vec<(PathBuf, GateReport)>,
}

impl Prepared {
    /// Refuses a run on the nominal curves where the config's
    /// `require_sensor_calibration` asks for a calibration on `backend`
    /// (always on comedi), naming the config file and the field.
    pub fn require_sensor_calibration(&self, backend: Backend) -> Result<(), DaemonError> {
        let req = &self.config.require_sensor_calibration;
        let (field, required) = match backend {
            Backend::Sim | Backend::SimRemote => ("require_sensor_calibration.sim", req.sim),
            Backend::Comedi => ("require_sensor_calibration.comedi", req.comedi),
        };
        let given = self.files.iter().any(|f| f.role == "sensor_calibration");
        if required && !given {
            return Err(FileError::new(
                &self.config_file.path,
                field,
                required,
                "no sensor calibration was given, and this backend does not run on the nominal curves: \
                 pass --sensor-calibration FILE or set `sensor_calibration` in this file \
                 (`maglev-cal fit` and `maglevd calibrate` make one)",
            )
            .into());
        }
        Ok(())
    }
}

fn record(role: &str, path: &Path) -> Result<RecordedFile, FileError> {
    let bytes = std::fs::read(path)
        .map_err(|e| FileError::whole_file(path, format!("cannot read the file: {e}")))?;
    Ok(RecordedFile {
        role: role.into(),
        path: path.to_path_buf(),
        sha256_hex: sha256_hex(&bytes),
        bytes,
    })
}

/// The daemon's config file (the one named, or the default, or built-in
/// defaults) with its recording for the log.
pub(crate) fn load_config(path: Option<&Path>) -> Result<(Config, RecordedFile), DaemonError> {
    Ok(match path {
        Some(path) => {
            let (c, _) = Config::load(path)?;
            (c, record("config", path)?)
        }
        None => {
            let path = default_config_path();
            if path.is_file() {
                let (c, _) = Config::load(&path)?;
                (c, record("config", &path)?)
            } else {
                let c = Config::default();
                let text = toml::to_string(&c).unwrap_or_default();
                let f = RecordedFile {
                    role: "config".into(),
                    path: PathBuf::from("(built-in defaults)"),
                    sha256_hex: sha256_hex(text.as_bytes()),
                    bytes: text.into_bytes(),
                };
                (c, f)
            }
        }
    })
}

/// The config's parameter file, loaded and validated with the config's
/// loop rate as the sensors' sample rate.
pub(crate) fn load_params(
    config: &Config,
    config_file: &RecordedFile,
) -> Result<BogieParams, DaemonError> {
    let loaded = BogieParams::load(&config.params)?;
    let mut params = loaded.value;
    if params.sensors.sample_rate_hz != config.rt_loop.rate_hz {
        params.sensors.sample_rate_hz = config.rt_loop.rate_hz;
        params.validate(&config.params).map_err(|mut e| {
            e.problem = format!(
                "{} (with the config's loop.rate_hz = {} as the sample rate)",
                e.problem, config.rt_loop.rate_hz
            );
            e
        })?;
    }
    config.check_against_params(&config_file.path, &params)?;
    Ok(params)
}

/// A sensor calibration file, validated, its serial numbers checked
/// against the channel map's, recorded for the log, and its volts -> SI models.
pub(crate) fn load_sensor_calibration(
    path: &Path,
    map: &ChannelMap,
    params: &BogieParams,
) -> Result<(SensorCalibration, RecordedFile, SensorModels), DaemonError> {
    let cal = SensorCalibration::load(path)?.value;
    cal.check_serials(path, map.serials())?;
    let models = SensorModels::with_calibration(params, &cal, path)?;
    Ok((cal, record("sensor_calibration", path)?, models))
}

/// The stability gate (controllers' `gate`) on a gain file: its discrete
/// closed loop over the config's range of gaps and its loops' margins
/// against the config's floors. Worked out once per process for the same
/// file, parameters and floors (a few tenths of a second; the tests
/// prepare the same files many times), other threads waiting meanwhile.
fn stability_gate(
    params: &BogieParams,
    gains: &Loaded<GainFile>,
    floors: &StabilityFloors,
) -> Result<GateReport, DaemonError> {
    type Verdict = Arc<OnceLock<Result<GateReport, GateRefusal>>>;
    static VERDICTS: OnceLock<Mutex<HashMap<String, Verdict>>> = OnceLock::new();
    let key = sha256_hex(format!("{params:?}|{:?}|{floors:?}", gains.value).as_bytes());
    let cell = {
        let mut map = VERDICTS
            .get_or_init(Default::default)
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        Arc::clone(map.entry(key).or_default())
    };
    cell.get_or_init(|| check_stability(params, &gains.value, floors))
        .clone()
        .map_err(|r| FileError::new(&gains.path, r.field, r.value, r.problem).into())
}

/// Loads and validates the config, parameter, channel map, procedure and
/// gain files (the gain files through the stability gate too). For the comedi backend the channel map must carry the
/// bogie's safety lines (e-stop, amplifier fault, enable, heartbeat).
pub fn prepare(opts: &RunOptions) -> Result<Prepared, DaemonError> {
    let (config, config_file) = load_config(opts.config.as_deref())?;
    for w in config.weakened_safety() {
        tracing::warn!(config = %config_file.path.display(), "weakened safety reaction: {w}");
    }
    let params = load_params(&config, &config_file)?;
    let map = ChannelMap::load(&config.channel_map)?;
    // The out-of-process bench's amplifiers need the heartbeat and enable too.
    if matches!(opts.backend, Backend::Comedi | Backend::SimRemote) {
        map.value
            .require_safety_lines()
            .map_err(|e| DaemonError::Backend(format!("{}: {e}", config.channel_map.display())))?;
    }
    let path = procedure::resolve(&opts.procedure, &config.procedures_dir);
    if path.is_dir() {
        return Err(FileError::whole_file(
            &path,
            "is a directory, not a procedure file (name a .toml file, or a procedure `maglevd procedures` lists)",
        )
        .into());
    }
    if !path.is_file() {
        return Err(FileError::whole_file(
            &path,
            format!(
                "no such procedure file (`maglevd procedures` lists those in {})",
                config.procedures_dir.display()
            ),
        )
        .into());
    }
    let procedure = Procedure::load(&path, &params, opts.backend == Backend::Sim)?;
    // The controller is built once here to validate it; the run builds its own.
    build_controller(&params, &procedure.gains.value, &procedure.gains.path)?;
    let report = stability_gate(&params, &procedure.gains, &config.stability)?;
    let stability = vec![(procedure.gains.path.clone(), report)];
    let mut files = vec![
        record("params", &config.params)?,
        record("channel_map", &config.channel_map)?,
        record("procedure", &procedure.file.path)?,
        record("gains", &procedure.gains.path)?,
    ];
    let calibration = opts
        .sensor_calibration
        .as_ref()
        .or(config.sensor_calibration.as_ref());
    let sensor_models = match calibration {
        None => SensorModels::nominal(&params),
        Some(path) => {
            let (_, file, models) = load_sensor_calibration(path, &map.value, &params)?;
            files.push(file);
            models
        }
    };
    let mut faults = opts.faults.faults.clone();
    if let Some(path) = &opts.faults_file {
        if opts.backend != Backend::Sim {
            return Err(DaemonError::Backend(format!(
                "{}: faults are injected into the simulated bench only (--backend sim)",
                path.display()
            )));
        }
        faults.extend(FaultSchedule::load(path)?.faults);
        files.push(record("faults", path)?);
    }
    Ok(Prepared {
        config,
        config_file,
        params,
        channel_map: map.value,
        procedure,
        files,
        sensor_models,
        faults: FaultSchedule::new(faults),
        stability,
    })
}

/// Per stage and magnet, as the summary reports them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StageSummary {
    pub stage: String,
    pub duration_s: f64,
    /// One entry per active magnet: (id, rms error m, max error m, peak current A, peak B T).
    pub magnets: Vec<MagnetSummary>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MagnetSummary {
    pub magnet: usize,
    pub gap_error_rms_m: f64,
    pub gap_error_max_m: f64,
    pub peak_current_a: f64,
    pub peak_flux_density_t: f64,
}

/// The outcome of a run.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub procedure: String,
    pub succeeded: bool,
    pub aborted: bool,
    /// Every active magnet back on its skids at the end.
    pub landed: bool,
    pub loop_report: LoopReport,
    pub logger: LoggerReport,
    pub log_path: PathBuf,
    pub active: [bool; MAGNETS],
    pub stages: Vec<StageSummary>,
    /// How much later (s) the hold began than the simulated disturbance schedule assumed.
    pub hold_late_s: Option<f64>,
    pub period_s: f64,
    /// The simulated bench's view (sim backend only): heartbeat watchdog,
    /// injected faults' times, skid touchdowns, and the plant's rail
    /// contacts, after the bench coasted on 0.5 s past the loop's end.
    pub sim: Option<(SafetyLog, ContactLog)>,
    /// The same view at the loop's last tick (the log's end).
    pub sim_at_loop_end: Option<SafetyLog>,
}

impl RunReport {
    pub fn first_fault(&self) -> Fault {
        self.loop_report.interlocks.first_fault
    }

    /// The text summary printed at the end of a run.
    pub fn summary_text(&self) -> String {
        let l = &self.loop_report;
        let mut s = String::new();
        let outcome = if self.succeeded {
            "succeeded".to_string()
        } else if self.aborted {
            format!(
                "aborted, {}",
                if self.landed { "landed" } else { "NOT landed" }
            )
        } else {
            format!(
                "FAILED, {}",
                if self.landed { "landed" } else { "NOT landed" }
            )
        };
        let _ = writeln!(
            s,
            "maglevd run {}: {outcome} after {:.3} s ({} ticks, {:.2} s wall)",
            self.procedure,
            l.ticks as f64 * self.period_s,
            l.ticks,
            l.wall_s
        );
        if let Some(f) = &l.failure {
            let _ = writeln!(
                s,
                "  failure: stage {} {} (condition {}, magnet {}, value {:.6}, limit {:.6}) at {:.4} s",
                f.stage.name(),
                f.reason.name(),
                f.condition.name(),
                f.magnet,
                f.value,
                f.limit,
                f.tick as f64 * self.period_s
            );
        }
        if l.interlocks.first_fault != Fault::None {
            let _ = writeln!(
                s,
                "  first fault: {} (reaction {}) at {:.4} s",
                l.interlocks.first_fault.name(),
                l.interlocks.reaction.name(),
                l.interlocks.first_fault_tick as f64 * self.period_s
            );
        }
        let _ = writeln!(
            s,
            "  {:<9} {:>7} {:>6} {:>12} {:>12} {:>10} {:>8}",
            "stage", "time s", "magnet", "gap rms mm", "gap max mm", "peak I A", "peak B T"
        );
        for st in &self.stages {
            for (k, m) in st.magnets.iter().enumerate() {
                let (name, dur) = if k == 0 {
                    (st.stage.as_str(), format!("{:.3}", st.duration_s))
                } else {
                    ("", String::new())
                };
                let _ = writeln!(
                    s,
                    "  {:<9} {:>7} {:>6} {:>12.4} {:>12.4} {:>10.2} {:>8.3}",
                    name,
                    dur,
                    m.magnet,
                    m.gap_error_rms_m * 1e3,
                    m.gap_error_max_m * 1e3,
                    m.peak_current_a,
                    m.peak_flux_density_t
                );
            }
        }
        let us = |ns: u64| ns as f64 * 1e-3;
        let _ = writeln!(
            s,
            "  tick compute: p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us, max {:.2} us; read p99 {:.2} us, write p99 {:.2} us",
            us(l.compute.quantile(0.5)),
            us(l.compute.quantile(0.99)),
            us(l.compute.quantile(0.999)),
            us(l.compute.max()),
            us(l.read.quantile(0.99)),
            us(l.write.quantile(0.99)),
        );
        let _ = writeln!(
            s,
            "  wake-up latency: p50 {:.2} us, p99 {:.2} us, max {:.2} us; overruns {}; dropped samples {}, dropped events {}",
            us(l.latency.quantile(0.5)),
            us(l.latency.quantile(0.99)),
            us(l.latency.max()),
            l.overruns,
            l.dropped_samples,
            l.dropped_events
        );
        let rest = &l.rest;
        let _ = match rest.blocker {
            None if rest.reached => writeln!(
                s,
                "  recorded to rest: on the skids with the currents decayed {:.3} s after the procedure's end",
                rest.recorded_s
            ),
            blocker => writeln!(
                s,
                "  NOT confirmed at rest after {:.3} s of recording past the procedure's end{}",
                rest.recorded_s,
                blocker.map_or(String::new(), |b| if b.gap {
                    format!(": gap {} reads {:.2} mm", b.magnet, b.value * 1e3)
                } else {
                    format!(": current monitor {} reads {:.2} A with the amplifiers disabled", b.magnet, b.value)
                })
            ),
        };
        if l.unread_scans > 0 {
            let _ = writeln!(
                s,
                "  unread scans: {} (DAQ errors; logged as dropouts)",
                l.unread_scans
            );
        }
        if let Some((safety, contacts)) = &self.sim {
            let speeds: Vec<String> = (0..MAGNETS)
                .filter(|&i| self.active[i] || safety.touchdown_s[i].is_some())
                .map(|i| format!("{}: {:.3}", i + 1, safety.touchdown_speed_m_s[i]))
                .collect();
            let _ = writeln!(
                s,
                "  simulated bench: rail contacts {}, closest approach to the rail {:.2} mm, touchdown speeds m/s [{}], heartbeat watchdog {}",
                contacts.rail_contacts.iter().sum::<u32>(),
                safety.min_gap_m() * 1e3,
                speeds.join(", "),
                safety
                    .watchdog_tripped_s
                    .map_or("not tripped".to_string(), |t| format!("tripped at {t:.4} s")),
            );
        }
        if let Some(late) = self.hold_late_s {
            if late.abs() > 1e-9 {
                let _ = writeln!(
                    s,
                    "  note: the hold began {late:.4} s after the simulated disturbance's schedule assumed"
                );
            }
        }
        if let Some(rq) = &self.logger.ride_quality {
            let _ = writeln!(s, "  ride quality: {}", rq.summary());
        }
        if let Some(e) = &self.logger.error {
            let _ = writeln!(
                s,
                "  LOG FAILED at tick {}: {e} (the log is incomplete from there on)",
                self.logger.failed_at_tick.unwrap_or(0)
            );
        }
        let _ = writeln!(
            s,
            "  log: {} ({:.1} MB, {} samples, {} events)",
            self.log_path.display(),
            self.logger.bytes as f64 / 1e6,
            self.logger.samples,
            self.logger.events
        );
        s
    }

    pub fn summary_json(&self) -> Value {
        let l = &self.loop_report;
        json!({
            "procedure": self.procedure,
            "succeeded": self.succeeded,
            "aborted": self.aborted,
            "landed": self.landed,
            "ticks": l.ticks,
            "failure": l.failure.map(|f| json!({
                "stage": f.stage.name(), "reason": f.reason.name(),
                "condition": f.condition.name(), "magnet": f.magnet,
                "value": f.value, "limit": f.limit, "tick": f.tick})),
            "first_fault": l.interlocks.first_fault.name(),
            "reaction": l.interlocks.reaction.name(),
            "stages": self.stages,
            "compute_ns": {"p50": l.compute.quantile(0.5), "p99": l.compute.quantile(0.99),
                           "p999": l.compute.quantile(0.999), "max": l.compute.max()},
            "latency_ns": {"p50": l.latency.quantile(0.5), "p99": l.latency.quantile(0.99),
                           "max": l.latency.max()},
            "overruns": l.overruns,
            "dropped_samples": l.dropped_samples,
            "dropped_events": l.dropped_events,
            "unread_scans": l.unread_scans,
            "rest": {
                "reached": l.rest.reached,
                "recorded_s": l.rest.recorded_s,
                "blocker": l.rest.blocker.map(|b| json!({
                    "magnet": b.magnet,
                    "reading": if b.gap { "gap_m" } else { "current_a" },
                    "value": b.value,
                })),
            },
            "realtime_warnings": l.realtime_warnings,
            "ride_quality": self.logger.ride_quality,
            "log": self.log_path.display().to_string(),
        })
    }
}

fn stage_summaries(l: &LoopReport, active: &[bool; MAGNETS], period_s: f64) -> Vec<StageSummary> {
    StageKind::STAGES
        .iter()
        .zip(l.stages.iter())
        .filter(|(_, st)| st.entered)
        .map(|(kind, st)| StageSummary {
            stage: kind.name().into(),
            duration_s: st.ticks as f64 * period_s,
            magnets: (0..MAGNETS)
                .filter(|&i| active[i])
                .map(|i| {
                    let m = &st.magnets[i];
                    MagnetSummary {
                        magnet: i + 1,
                        gap_error_rms_m: m.rms_error_m(),
                        gap_error_max_m: m.max_abs_error_m,
                        peak_current_a: m.peak_current_a,
                        peak_flux_density_t: m.peak_flux_density_t,
                    }
                })
                .collect(),
        })
        .collect()
}

/// Requests from another thread (the API server) to a run in progress,
/// relayed by the run's supervising thread into the loop's command ring.
#[derive(Debug, Default)]
pub struct RunControl {
    abort: AtomicBool,
    estop: AtomicBool,
    acknowledge: AtomicBool,
    /// `set_gap` requests not yet relayed, oldest first.
    set_gap: std::sync::Mutex<Vec<(u8, f64)>>,
}

impl RunControl {
    /// The operator's gap command for the hold ([`Command::SetGap`]):
    /// `magnet` 1..=6, or 0 for every magnet.
    pub fn set_gap(&self, magnet: u8, gap_m: f64) {
        self.set_gap
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((magnet, gap_m));
    }
    /// Abort the procedure: a controlled landing ([`Command::Abort`]).
    pub fn abort(&self) {
        self.abort.store(true, Ordering::SeqCst);
    }
    /// The software e-stop ([`Command::EStop`]): safe-off at once.
    pub fn estop(&self) {
        self.estop.store(true, Ordering::SeqCst);
    }
    /// Whether an e-stop waits to be relayed into the loop.
    pub fn estop_requested(&self) -> bool {
        self.estop.load(Ordering::SeqCst)
    }
    /// The operator's acknowledgement ([`Command::Acknowledge`]).
    pub fn acknowledge(&self) {
        self.acknowledge.store(true, Ordering::SeqCst);
    }
    /// The commands asked for since the last call, each once.
    fn take(&self) -> impl Iterator<Item = Command> {
        let gaps: Vec<(u8, f64)> =
            std::mem::take(&mut *self.set_gap.lock().unwrap_or_else(|p| p.into_inner()));
        [
            (self.estop.swap(false, Ordering::SeqCst), Command::EStop),
            (self.abort.swap(false, Ordering::SeqCst), Command::Abort),
            (
                self.acknowledge.swap(false, Ordering::SeqCst),
                Command::Acknowledge,
            ),
        ]
        .into_iter()
        .filter_map(|(asked, c)| asked.then_some(c))
        .chain(
            gaps.into_iter()
                .map(|(magnet, gap_m)| Command::SetGap { magnet, gap_m }),
        )
    }
}

/// Runs one procedure to its end with a [`RunControl`] for abort, e-stop
/// and acknowledgement from other threads (`maglevd serve`).
pub fn run_controlled(
    opts: &RunOptions,
    control: Arc<RunControl>,
) -> Result<RunReport, DaemonError> {
    let prepared = prepare(opts)?;
    execute_controlled(opts, prepared, None, Some(control))
}

/// Runs one procedure to its end. `stop`: a flag (set by SIGINT/SIGTERM)
/// that aborts the run into a controlled landing.
pub fn run(opts: &RunOptions, stop: Option<Arc<AtomicBool>>) -> Result<RunReport, DaemonError> {
    let prepared = prepare(opts)?;
    execute(opts, prepared, stop)
}

/// The simulated bogie and the loop's setup for a prepared procedure (the
/// benchmarks drive [`rt::run_loop`] with them directly).
pub fn build(opts: &RunOptions, p: &Prepared) -> Result<(SimDaq, LoopSetup), DaemonError> {
    Ok((sim_daq(opts, p)?, loop_setup(opts, p)?))
}

/// The lab's boards: checked first (boards, ranges, the tick's I/O round trip
/// against the control period, as `maglevd hw-check` does), then opened.
pub(crate) fn comedi_daq(map: &ChannelMap, rate_hz: f64) -> Result<ComediDaq, DaemonError> {
    let period_s = 1.0 / rate_hz;
    let check = HwCheckOptions {
        mode: MapMode::Bogie,
        ticks: 1000,
        period_s,
        ..HwCheckOptions::default()
    };
    let report = hw_check(map, check).map_err(|e| DaemonError::Backend(e.to_string()))?;
    report
        .preflight()
        .map_err(|e| DaemonError::Backend(format!("the boards' preflight refuses to arm: {e}")))?;
    tracing::info!("comedi preflight passed:\n{report}");
    ComediDaq::open(map, OpenOptions::default()).map_err(|e| DaemonError::Backend(e.to_string()))
}

/// `maglevd hw-check`: the boards, their subdevices and ranges, the mapped
/// channels' present readings and the tick's I/O round trip. Returns the
/// report's text and whether it passed.
pub fn hw_check_report(config: Option<&Path>, ticks: usize) -> Result<(String, bool), DaemonError> {
    let (config, _) = load_config(config)?;
    let map = ChannelMap::load(&config.channel_map)?.value;
    let opts = HwCheckOptions {
        mode: MapMode::Bogie,
        ticks,
        period_s: 1.0 / config.rt_loop.rate_hz,
        ..HwCheckOptions::default()
    };
    let report = hw_check(&map, opts).map_err(|e| DaemonError::Backend(e.to_string()))?;
    Ok((report.to_string(), report.passed()))
}

/// The simulated bogie for a prepared procedure, with the hold's disturbance
/// on the planned schedule.
fn sim_daq(opts: &RunOptions, p: &Prepared) -> Result<SimDaq, DaemonError> {
    let params = &p.params;
    let gains = &p.procedure.gains.value;
    let plan = Plan::new(&p.procedure.file.value, params);
    let hold_start_s = plan.planned_hold_start_s();
    let mut disturbances = rt::plant_disturbances(plan.file.hold.test_input.as_ref(), hold_start_s);
    disturbances.track = p.procedure.file.value.plant_track(hold_start_s);
    let stagger = if gains.stagger {
        StaggerLayout::Staggered
    } else {
        StaggerLayout::Centred
    };
    let mut daq = sim_bench(
        opts,
        &p.config,
        params,
        &p.channel_map,
        stagger,
        disturbances,
    )?;
    daq.set_fault_schedule(p.faults.clone());
    // Paced, an injected loop stall takes wall-clock time too, so the loop wakes late.
    daq.set_wall_clock_stalls(opts.paced);
    Ok(daq)
}

/// The simulated bogie at rest on its skids, its coils behind the
/// amplifiers, with the run options' sensors (nominal or with errors of
/// their own, the noise seed) and bench inputs, and the config's heartbeat
/// watchdog; no faults scheduled.
pub(crate) fn sim_bench(
    opts: &RunOptions,
    config: &Config,
    params: &BogieParams,
    map: &ChannelMap,
    stagger: StaggerLayout,
    disturbances: maglev_sim::Disturbances,
) -> Result<SimDaq, DaemonError> {
    let sensors = match &opts.sim_sensor_errors {
        Some(errors) => SensorSet::with_errors(params, errors),
        None => SensorSet::nominal(params),
    };
    // The loop, not the backend, keeps time: the simulated DAQ runs in lockstep
    // and the loop sleeps to its deadlines when paced.
    let mut daq = SimDaq::resting(RestingBench {
        params,
        map,
        stagger,
        disturbances,
        sensors,
        noise_seed: opts.seed,
        period_s: (1e9 / config.rt_loop.rate_hz).round() * 1e-9,
        heartbeat_watchdog_s: config.interlocks.heartbeat_watchdog_s,
    })
    .map_err(|e| DaemonError::Backend(format!("the simulated bogie cannot be built: {e}")))?;
    daq.set_bench_inputs(opts.bench);
    Ok(daq)
}

/// The loop's setup for a prepared procedure.
fn loop_setup(opts: &RunOptions, p: &Prepared) -> Result<LoopSetup, DaemonError> {
    let params = &p.params;
    let gains = &p.procedure.gains.value;
    let period_ns = (1e9 / p.config.rt_loop.rate_hz).round() as u64;
    let period_s = period_ns as f64 * 1e-9;
    let plan = Plan::new(&p.procedure.file.value, params);
    let controller = build_controller(params, gains, &p.procedure.gains.path)?;
    let active = controller.active();
    let geometry = Geometry::new(params, &gains.magnets, gains.stagger)
        .map_err(|e| FileError::new(&p.procedure.gains.path, "magnets", "", e))?;
    let estimator = Estimator::new(&geometry, period_s, 50.0).map_err(DaemonError::Backend)?;
    let f = &plan.file;
    let budget_s = f.preflight.timeout_s
        + f.arm.timeout_s
        + f.lift.timeout_s
        + f.hold.duration_s
        + f.land.timeout_s
        + f.disarm.timeout_s
        + p.config.rt_loop.rest_timeout_s
        + 1.0;
    let setup = LoopSetup {
        plan,
        models: p.sensor_models,
        index: p.channel_map.index,
        controller,
        smallest_share_after_loss: std::array::from_fn(|mask| {
            let (i, share) = geometry.smallest_share_without(mask as u8);
            ((i + 1) as u8, share)
        }),
        drop_flux_loop_on_loss: gains
            .magnet_loss
            .is_some_and(|l| l.flux_loop == FluxOnLoss::Drop),
        active,
        estimator,
        timing: if opts.paced {
            Timing::Paced
        } else {
            Timing::Lockstep
        },
        period_ns,
        max_consecutive_overruns: p.config.rt_loop.max_consecutive_overruns,
        limits: InterlockLimits::new(
            &p.config.interlocks,
            params,
            active.iter().filter(|a| **a).count(),
            period_s,
        ),
        acknowledge_on_start: true,
        abort_at_tick: opts
            .abort_after_s
            .map(|s| (s / period_s).round().max(0.0) as u64),
        software_estop_at_tick: opts
            .software_estop_after_s
            .map(|s| (s / period_s).round().max(0.0) as u64),
        max_ticks: (budget_s / period_s).ceil() as u64,
        rest: RestWatch {
            tolerance_m: f.land.landed_tolerance_m,
            current_below_a: f.disarm.current_below_a,
            settle_s: p.config.rt_loop.rest_settle_s,
            timeout_s: p.config.rt_loop.rest_timeout_s,
        },
        realtime: p.config.realtime,
    };
    Ok(setup)
}

/// Runs a prepared procedure on the backend it names.
pub fn execute(
    opts: &RunOptions,
    p: Prepared,
    stop: Option<Arc<AtomicBool>>,
) -> Result<RunReport, DaemonError> {
    execute_controlled(opts, p, stop, None)
}

/// [`execute`] with a [`RunControl`] as well as the stop flag.
pub fn execute_controlled(
    opts: &RunOptions,
    p: Prepared,
    stop: Option<Arc<AtomicBool>>,
    control: Option<Arc<RunControl>>,
) -> Result<RunReport, DaemonError> {
    execute_tapped(opts, p, stop, control, None)
}

/// [`execute_controlled`] with a telemetry [`Tap`] that the logger thread
/// feeds with every sample and event it has logged (`maglevd serve`).
pub fn execute_tapped(
    opts: &RunOptions,
    p: Prepared,
    stop: Option<Arc<AtomicBool>>,
    control: Option<Arc<RunControl>>,
    tap: Option<Tap>,
) -> Result<RunReport, DaemonError> {
    let setup = loop_setup(opts, &p)?;
    // The comedi backend checks it after the boards' own preflight (below),
    // whose refusal on a machine without boards names the fix first.
    if opts.backend != Backend::Comedi {
        p.require_sensor_calibration(opts.backend)?;
    }
    match opts.backend {
        Backend::Sim => {
            let daq = sim_daq(opts, &p)?;
            // After the loop, the bench runs on 0.5 s with the outputs off:
            // the bogie's end state (on its skids or not) is in the report.
            execute_on(opts, p, daq, setup, stop, control, tap, |d: &mut SimDaq| {
                let at_loop_end = *d.safety_log();
                d.coast(0.5);
                Some(SimView {
                    at_loop_end,
                    after_coast: *d.safety_log(),
                    contacts: *d.plant().contacts(),
                })
            })
        }
        Backend::Comedi => {
            let daq = comedi_daq(&p.channel_map, p.config.rt_loop.rate_hz)?;
            p.require_sensor_calibration(opts.backend)?;
            execute_on(
                opts,
                p,
                daq,
                setup,
                stop,
                control,
                tap,
                |_: &mut ComediDaq| None,
            )
        }
        Backend::SimRemote => {
            // The server holds the bench's view (its status lines): no probe here.
            let daq = remote_daq(opts, &p)?;
            execute_on(
                opts,
                p,
                daq,
                setup,
                stop,
                control,
                tap,
                |_: &mut RemoteDaq| None,
            )
        }
    }
}

/// What the simulated bench saw, at the loop's end and after coasting on.
struct SimView {
    at_loop_end: SafetyLog,
    after_coast: SafetyLog,
    contacts: ContactLog,
}

/// The out-of-process simulated bench (`maglev-sim serve`) on `--sim-socket`.
/// Its hello carries the control period, the gains' magnet layout and the
/// channel map's SHA-256: the server refuses a bench that differs.
fn remote_daq(opts: &RunOptions, p: &Prepared) -> Result<RemoteDaq, DaemonError> {
    let socket = opts.sim_socket.as_deref().ok_or_else(|| {
        DaemonError::Backend(
            "--backend sim-remote needs --sim-socket PATH (the socket of `maglev-sim serve`)"
                .into(),
        )
    })?;
    if !opts.paced {
        return Err(DaemonError::Backend(
            "the out-of-process simulator runs in real time: --backend sim-remote needs --paced"
                .into(),
        ));
    }
    let channel_map_sha256 = p
        .files
        .iter()
        .find(|f| f.role == "channel_map")
        .map_or("", |f| f.sha256_hex.as_str());
    let period_ns = (1e9 / p.config.rt_loop.rate_hz).round() as u64;
    let hello = Hello::new(
        period_ns,
        p.procedure.gains.value.stagger,
        channel_map_sha256,
    );
    let daq = RemoteDaq::connect(socket, hello, RemoteOptions::default())
        .map_err(DaemonError::Backend)?;
    let w = daq.welcome();
    tracing::info!(
        socket = %socket.display(),
        plant_time_s = w.plant_time_s,
        watchdog_trips = w.watchdog_trips,
        watchdog_latched = w.watchdog_latched,
        "connected to the simulated bench"
    );
    Ok(daq)
}

#[allow(clippy::too_many_arguments)]
fn execute_on<D: Daq + Send + 'static>(
    opts: &RunOptions,
    p: Prepared,
    mut daq: D,
    setup: LoopSetup,
    stop: Option<Arc<AtomicBool>>,
    control: Option<Arc<RunControl>>,
    tap: Option<Tap>,
    probe: fn(&mut D) -> Option<SimView>,
) -> Result<RunReport, DaemonError> {
    let params = &p.params;
    let period_ns = setup.period_ns;
    let period_s = period_ns as f64 * 1e-9;
    let hold_start_s = setup.plan.planned_hold_start_s();
    let active = setup.active;
    let f = setup.plan.file;

    // The log.
    let start_epoch_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let log_dir = opts
        .log_dir
        .clone()
        .unwrap_or_else(|| p.config.log.dir.clone());
    std::fs::create_dir_all(&log_dir).map_err(|e| {
        DaemonError::Log(format!(
            "cannot create the log folder {}: {e}",
            log_dir.display()
        ))
    })?;
    let log_path = log_dir.join(format!(
        "{}_{}.mcap",
        logger::utc_stamp(start_epoch_ns),
        p.procedure.name
    ));
    let mut run_metadata = BTreeMap::new();
    run_metadata.insert("procedure".into(), p.procedure.name.clone());
    run_metadata.insert(
        "description".into(),
        p.procedure.file.value.description.clone(),
    );
    run_metadata.insert(
        "backend".into(),
        match opts.backend {
            Backend::Sim => "sim",
            Backend::Comedi => "comedi",
            Backend::SimRemote => "sim-remote",
        }
        .into(),
    );
    run_metadata.insert("seed".into(), opts.seed.to_string());
    run_metadata.insert(
        "timing".into(),
        if opts.paced { "paced" } else { "lockstep" }.into(),
    );
    run_metadata.insert("rate_hz".into(), p.config.rt_loop.rate_hz.to_string());
    run_metadata.insert("start_utc".into(), logger::utc_iso(start_epoch_ns));
    run_metadata.insert("maglevd_version".into(), env!("CARGO_PKG_VERSION").into());
    run_metadata.insert("planned_hold_start_s".into(), format!("{hold_start_s}"));
    if let Some(a) = opts.abort_after_s {
        run_metadata.insert("abort_after_s".into(), a.to_string());
    }
    let weakened = p.config.weakened_safety();
    run_metadata.insert(
        "weakened_safety".into(),
        if weakened.is_empty() {
            "none".into()
        } else {
            weakened.join("; ")
        },
    );
    let mut files = vec![p.config_file.clone()];
    files.extend(p.files.iter().cloned());

    let (sample_tx, sample_rx) = rtrb::RingBuffer::new(p.config.rt_loop.sample_ring);
    let (event_tx, event_rx) = rtrb::RingBuffer::new(p.config.rt_loop.event_ring);
    let (mut command_tx, command_rx) = rtrb::RingBuffer::new(p.config.rt_loop.command_ring);
    // The loop's CPU is its own: this thread, the logger spawned next and
    // everything they spawn stay off it (the loop pins itself onto it).
    if let Some(cpu) = p.config.realtime.cpu {
        if let Err(e) = crate::affinity::keep_current_thread_off(cpu) {
            tracing::warn!("cannot keep the daemon's other threads off the loop's CPU {cpu}: {e}");
        }
    }
    let logger = logger::spawn_tapped(
        LoggerSetup {
            path: log_path.clone(),
            files,
            run_metadata,
            start_epoch_ns,
            period_ns,
            flush_interval: Duration::from_secs_f64(p.config.log.flush_interval_s),
            zstd_level: p.config.log.zstd_level,
            chunk_size_bytes: p.config.log.chunk_size_bytes,
            max_file_bytes: p.config.log.max_file_bytes,
            ride: ride_window(&p, hold_start_s, period_s, &active),
        },
        sample_rx,
        event_rx,
        tap,
    )
    .map_err(DaemonError::Log)?;
    tracing::info!(
        procedure = %p.procedure.name,
        log = %log_path.display(),
        timing = if opts.paced { "paced" } else { "lockstep" },
        seed = opts.seed,
        "run starting"
    );
    let io = LoopIo {
        samples: sample_tx,
        events: event_tx,
        commands: command_rx,
        logger_failed: logger.failed_flag(),
    };
    let rt_thread = std::thread::Builder::new()
        .name("maglevd-rt".into())
        .spawn(move || {
            let r = rt::run_loop(&mut daq, setup, io);
            (r, probe(&mut daq))
        })
        .map_err(|e| DaemonError::Thread(format!("cannot start the loop's thread: {e}")))?;

    let mut abort_sent = false;
    while !rt_thread.is_finished() {
        if let Some(flag) = &stop {
            if flag.load(Ordering::Relaxed) && !abort_sent {
                tracing::warn!("signal received: aborting the procedure, landing");
                abort_sent = command_tx.push(Command::Abort).is_ok();
            }
        }
        if let Some(control) = &control {
            for cmd in control.take() {
                tracing::warn!(?cmd, "operator command");
                if command_tx.push(cmd).is_err() {
                    tracing::error!(?cmd, "the command ring is full: command lost");
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (loop_report, sim) = match rt_thread.join() {
        Ok(r) => r,
        Err(_) => {
            let _ = logger.finish(None);
            return Err(DaemonError::Thread(
                "the real-time loop panicked; the amplifiers were commanded off and the log finalized"
                    .into(),
            ));
        }
    };

    let landed = (0..MAGNETS)
        .filter(|&i| active[i])
        .all(|i| loop_report.final_gap_m[i] >= params.gap.resting_m - f.land.landed_tolerance_m);
    let stages = stage_summaries(&loop_report, &active, period_s);
    let mut report = RunReport {
        procedure: p.procedure.name.clone(),
        succeeded: loop_report.succeeded && landed,
        aborted: loop_report.aborted,
        landed,
        hold_late_s: loop_report.hold_started_s.map(|s| s - hold_start_s),
        loop_report,
        logger: LoggerReport::default(),
        log_path: log_path.clone(),
        active,
        stages,
        period_s,
        sim: sim.as_ref().map(|v| (v.after_coast, v.contacts)),
        sim_at_loop_end: sim.as_ref().map(|v| v.at_loop_end),
    };
    let summary = report.summary_json();
    report.logger = logger.finish(Some(summary)).map_err(DaemonError::Log)?;
    tracing::info!(
        succeeded = report.succeeded,
        log = %log_path.display(),
        "run finished"
    );
    Ok(report)
}

/// On a track run, the ticks whose samples make its ride quality.
fn ride_window(
    p: &Prepared,
    hold_start_s: f64,
    period_s: f64,
    active: &[bool; MAGNETS],
) -> Option<RideWindow> {
    let (from_s, to_s) = p
        .procedure
        .file
        .value
        .ride_window_s(&p.params, hold_start_s)?;
    Some(RideWindow {
        from_tick: (from_s / period_s).round() as u64,
        to_tick: (to_s / period_s).round() as u64,
        active: *active,
        rate_hz: 1.0 / period_s,
        threshold_m_s2: p.params.ride_quality.comfortable_below_m_s2,
    })
}

/// `maglevd check`: the files a run would use, validated, with their checksums.
pub fn check(opts: &RunOptions) -> Result<String, DaemonError> {
    let p = prepare(opts)?;
    p.require_sensor_calibration(opts.backend)?;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "procedure {} is valid: {}",
        p.procedure.name, p.procedure.file.value.description
    );
    for w in p.config.weakened_safety() {
        let _ = writeln!(s, "  WARNING weakened safety reaction: {w}");
    }
    let mut all = vec![&p.config_file];
    all.extend(p.files.iter());
    for f in all {
        let _ = writeln!(
            s,
            "  {:<12} {}  sha256:{}",
            f.role,
            f.path.display(),
            f.sha256_hex
        );
    }
    let floors = &p.config.stability;
    for (path, report) in &p.stability {
        let _ = writeln!(
            s,
            "  stability of {} over {:.1}-{:.1} mm (floors {} deg, {} dB):",
            path.display(),
            floors.min_gap_m * 1e3,
            floors.max_gap_m * 1e3,
            floors.min_phase_margin_deg,
            floors.min_gain_margin_db
        );
        for line in report.text().lines() {
            let _ = writeln!(s, "    {line}");
        }
    }
    s.push_str(&magnet_loss_outcomes(&p)?);
    Ok(s)
}

/// What the run does when it loses each of its magnets (SAFETY.md,
/// "Losing a magnet"): a landing on the others, with or without the flux
/// loop, or a safe-off where the others cannot share the weight.
fn magnet_loss_outcomes(p: &Prepared) -> Result<String, DaemonError> {
    let gains = &p.procedure.gains.value;
    let geometry = Geometry::new(&p.params, &gains.magnets, gains.stagger)
        .map_err(|e| FileError::new(&p.procedure.gains.path, "magnets", "", e))?;
    let limit = p
        .config
        .interlocks
        .unlandable_loss
        .limit
        .unwrap_or(maglev_controllers::geometry::MIN_SHARE_OF_EVEN);
    let flux = match gains.magnet_loss.map(|l| l.flux_loop) {
        Some(FluxOnLoss::Keep) => ", keeping the flux loop",
        Some(FluxOnLoss::Drop) => ", without the flux loop",
        None => "",
    };
    let mut s =
        String::from("  on losing a magnet (a dead coil or amplifier, an indicted gap reading):\n");
    for i in geometry.active_indices() {
        let (k, share) = geometry.smallest_share_without(1 << i);
        let _ = if share >= limit {
            writeln!(s, "    magnet {}: lands on the others{flux}", i + 1)
        } else {
            writeln!(
                s,
                "    magnet {}: safe-off (unlandable_loss): the others cannot share the weight; \
                 magnet {} would carry {:.0} % of an even share, below {:.0} %",
                i + 1,
                k + 1,
                share.max(0.0) * 100.0 + 0.0,
                limit * 100.0
            )
        };
    }
    Ok(s)
}

/// `maglevd procedures`: one line per procedure file in the config's folder.
pub fn procedures(config: Option<&Path>) -> Result<String, DaemonError> {
    let config = match config {
        Some(p) => Config::load(p)?.0,
        None if default_config_path().is_file() => Config::load(&default_config_path())?.0,
        None => Config::default(),
    };
    let dir = &config.procedures_dir;
    let files = procedure::list(dir).map_err(|e| {
        DaemonError::File(FileError::whole_file(
            dir,
            format!("cannot list the procedures folder: {e}"),
        ))
    })?;
    let mut s = String::new();
    for f in files {
        let name = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let line = match maglev_calibration::read_toml::<procedure::ProcedureFile>(&f) {
            Ok(l) => l.value.description,
            Err(e) => format!("(invalid: {e})"),
        };
        let _ = writeln!(s, "{name:<37} {line}");
    }
    Ok(s)
}
