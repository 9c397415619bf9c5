//! In-situ calibration procedures (`maglevd calibrate`, issue 9): slow,
//! non-real-time measurement sequences with the bogie at rest on its skids,
//! through the same [`Daq`] trait as a run (the simulated bogie in lockstep,
//! or the lab's boards). One module per procedure, on the shared runner in
//! [`bench`]:
//!
//! - [`zero_offsets`]: amplifiers disabled, each Hall, accelerometer, laser
//!   and current monitor averaged; new offsets make them read their rest values.
//! - [`resting_gap`]: each gap sensor against the skids' resting gap (measures only).
//! - [`amplifier`]: small current steps per magnet below lift-off: gain and
//!   time constant against the amplifier model (Eq. 4.21-4.22); writes the
//!   command's calibration against the current monitor.
//! - [`flux_cross_check`]: the gap from B and I (Eq. 2.55) against each gap
//!   sensor (measures only).
//!
//! `all` runs them in that order: offsets first (with the amplifiers off),
//! then the check that needs no current, then the ones that drive current,
//! each on the calibration the ones before it produced. The first procedure
//! that refuses stops the sequence. When every procedure passed and one
//! changed a record, the base calibration with the new records re-sealed is
//! written to a new file, never over an existing one.

pub mod amplifier;
pub mod bench;
pub mod flux_cross_check;
pub mod report;
pub mod resting_gap;
pub mod zero_offsets;

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use maglev_calibration::sensor_cal::{
    CalibrationLimits, LinearKind, LinearRecord, SensorCalibration,
};
use maglev_calibration::{BogieParams, FileError};
use maglev_drivers::{ChannelMap, Daq, LinearSensor, SensorModels};
use maglev_sim::{BenchInputs, FaultSchedule, SensorErrors, StaggerLayout};
use serde_json::{json, Value};

use crate::run::{self, Backend, DaemonError, RunOptions};
use bench::{Pace, RestBench, VoltStats};
use report::ProcedureReport;

/// The procedure `maglevd calibrate` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InsituProcedure {
    ZeroOffsets,
    RestingGap,
    Amplifier,
    FluxCrossCheck,
    /// All four, in the safe order.
    All,
}

impl InsituProcedure {
    pub fn name(self) -> &'static str {
        match self {
            Self::ZeroOffsets => zero_offsets::NAME,
            Self::RestingGap => resting_gap::NAME,
            Self::Amplifier => amplifier::NAME,
            Self::FluxCrossCheck => flux_cross_check::NAME,
            Self::All => "all",
        }
    }

    /// The procedures this one runs, in order: zero offsets with the
    /// amplifiers off, the resting-gap check, then the two that drive current.
    pub fn sequence(self) -> &'static [InsituProcedure] {
        const ALL: [InsituProcedure; 4] = [
            InsituProcedure::ZeroOffsets,
            InsituProcedure::RestingGap,
            InsituProcedure::Amplifier,
            InsituProcedure::FluxCrossCheck,
        ];
        match self {
            Self::ZeroOffsets => &ALL[0..1],
            Self::RestingGap => &ALL[1..2],
            Self::Amplifier => &ALL[2..3],
            Self::FluxCrossCheck => &ALL[3..4],
            Self::All => &ALL,
        }
    }
}

/// What `maglevd calibrate` is asked to do.
#[derive(Debug, Clone)]
pub struct CalibrateOptions {
    pub procedure: InsituProcedure,
    pub backend: Backend,
    pub config: Option<PathBuf>,
    /// The present calibration, the base of the new one (default: the
    /// config's `sensor_calibration`, else the nominal curves).
    pub sensor_calibration: Option<PathBuf>,
    /// Where the new calibration goes (must not exist); default: a new
    /// timestamped file next to the base (or in the working directory).
    pub out: Option<PathBuf>,
    /// The simulated sensors' noise seed.
    pub seed: u64,
    pub sim_sensor_errors: Option<SensorErrors>,
    /// The simulated bench's e-stop and amplifier fault lines.
    pub bench: BenchInputs,
    /// Faults the simulated bench injects (a test's dead amplifier).
    pub faults: FaultSchedule,
}

impl CalibrateOptions {
    pub fn new(procedure: InsituProcedure) -> Self {
        Self {
            procedure,
            backend: Backend::Sim,
            config: None,
            sensor_calibration: None,
            out: None,
            seed: 1,
            sim_sensor_errors: None,
            bench: BenchInputs::default(),
            faults: FaultSchedule::default(),
        }
    }
}

/// What a procedure needs besides the bench and the calibration.
pub struct Context<'a> {
    pub params: &'a BogieParams,
    pub map: &'a ChannelMap,
    /// Today (UTC), the new records' date.
    pub date: String,
}

impl Context<'_> {
    /// The channel map's serial number of `signal`.
    pub fn serial(&self, signal: &str) -> Option<String> {
        self.map
            .file
            .analog_inputs
            .iter()
            .chain(&self.map.file.analog_outputs)
            .find(|e| e.signal == signal)
            .and_then(|e| e.serial.clone())
    }
}

/// One procedure's report and the records it changed.
pub struct Outcome {
    pub report: ProcedureReport,
    pub records: Vec<LinearRecord>,
}

/// The result of `maglevd calibrate`.
#[derive(Debug, Clone)]
pub struct CalibrationRun {
    pub reports: Vec<ProcedureReport>,
    /// Every procedure asked for ran and passed.
    pub passed: bool,
    /// The base calibration file (`None`: the nominal curves).
    pub base: Option<PathBuf>,
    /// The new calibration: the base with the changed records.
    pub calibration: SensorCalibration,
    /// The records changed, by signal.
    pub changed: Vec<String>,
    /// The file written (when every procedure passed and a record changed).
    pub written: Option<PathBuf>,
}

impl CalibrationRun {
    pub fn to_json(&self) -> Value {
        json!({
            "passed": self.passed,
            "base": self.base.as_ref().map(|p| p.display().to_string()),
            "written": self.written.as_ref().map(|p| p.display().to_string()),
            "changed": self.changed,
            "procedures": self.reports,
        })
    }

    /// Every failed check, one line each.
    pub fn failures(&self) -> Vec<String> {
        self.reports.iter().flat_map(|r| r.failures()).collect()
    }
}

/// The record a linear channel gets from an in-situ measurement: the base's
/// record for `signal` (or, where the base has none, one made from the
/// present model, with the window's scatter as its residuals), changed by
/// `apply`, dated today, its method saying what was done and where the rest
/// came from, and re-sealed. `None` when the channel map has no serial
/// number for the signal.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_update(
    cx: &Context,
    cal: &SensorCalibration,
    signal: &str,
    kind: LinearKind,
    model: &LinearSensor,
    window: &VoltStats,
    method: &str,
    apply: impl FnOnce(&mut LinearRecord),
) -> Option<LinearRecord> {
    let mut r = match cal.linear_record(signal) {
        Some(base) => base.clone(),
        None => {
            let gain = model.gain_si_per_v;
            LinearRecord {
                signal: signal.to_string(),
                serial: cx.serial(signal)?,
                kind,
                date: String::new(),
                method: "nominal curve (parameter file)".into(),
                valid_v: model.band_v,
                offset_si: model.offset_si,
                gain_si_per_v: gain,
                residual_rms_si: window.std_v * gain.abs(),
                residual_max_si: window.max_dev_v * gain.abs(),
                checksum: String::new(),
            }
        }
    };
    // The gain's origin: what the previous method says after its last "gain: ".
    let origin = r
        .method
        .rsplit("gain: ")
        .next()
        .unwrap_or_default()
        .to_string();
    apply(&mut r);
    r.date = cx.date.clone();
    r.method = format!("{method} (maglevd calibrate); gain: {origin}");
    r.seal();
    Some(r)
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Where the new file goes: `--out`, or `<base>.insitu-<UTC stamp>.toml`
/// next to the base, or `sensor-calibration.insitu-<stamp>.toml` here.
fn out_path(opts: &CalibrateOptions, base: Option<&Path>, stamp: &str) -> PathBuf {
    if let Some(out) = &opts.out {
        return out.clone();
    }
    match base {
        Some(b) => {
            let stem = b
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            b.with_file_name(format!("{stem}.insitu-{stamp}.toml"))
        }
        None => PathBuf::from(format!("sensor-calibration.insitu-{stamp}.toml")),
    }
}

fn refuse_existing(path: &Path) -> Result<(), DaemonError> {
    if path.exists() {
        return Err(FileError::whole_file(
            path,
            "already exists: maglevd calibrate writes a new calibration file, never over an old one (--out NEW_FILE)",
        )
        .into());
    }
    Ok(())
}

/// Runs the procedure(s) on the backend and writes the new calibration.
pub fn calibrate(opts: &CalibrateOptions) -> Result<CalibrationRun, DaemonError> {
    let (config, config_file) = run::load_config(opts.config.as_deref())?;
    let params = run::load_params(&config, &config_file)?;
    let map = ChannelMap::load(&config.channel_map)?.value;
    let base = opts
        .sensor_calibration
        .clone()
        .or_else(|| config.sensor_calibration.clone());
    let (cal, models) = match &base {
        Some(path) => {
            let (cal, _, models) = run::load_sensor_calibration(path, &map, &params)?;
            (cal, models)
        }
        None => (
            SensorCalibration {
                limits: CalibrationLimits::nominal(params.sensors.adc_range_v),
                gap: Vec::new(),
                linear: Vec::new(),
            },
            SensorModels::nominal(&params),
        ),
    };
    let now = now_ns();
    let out = out_path(opts, base.as_deref(), &crate::logger::utc_stamp(now));
    // Refused before anything moves; the write itself refuses again (create_new).
    refuse_existing(&out)?;
    let cx = Context {
        params: &params,
        map: &map,
        date: crate::logger::utc_iso(now)[..10].to_string(),
    };
    let period_s = (1e9 / config.rt_loop.rate_hz).round() * 1e-9;
    let (reports, cal, changed) = match opts.backend {
        Backend::Sim => {
            let mut sim_opts = RunOptions::new("");
            sim_opts.seed = opts.seed;
            sim_opts.sim_sensor_errors = opts.sim_sensor_errors;
            sim_opts.bench = opts.bench;
            // Centred magnets: Eq. 2.55 is inverted at y = 0.
            let mut daq = run::sim_bench(
                &sim_opts,
                &config,
                &params,
                &map,
                StaggerLayout::Centred,
                maglev_sim::Disturbances::default(),
            )?;
            daq.set_fault_schedule(opts.faults.clone());
            let bench = RestBench::new(daq, map.index, models, period_s, Pace::Lockstep);
            run_sequence(bench, opts.procedure, &cx, cal, &out)?
        }
        Backend::Comedi => {
            map.require_safety_lines().map_err(|e| {
                DaemonError::Backend(format!("{}: {e}", config.channel_map.display()))
            })?;
            let daq = run::comedi_daq(&map, config.rt_loop.rate_hz)?;
            let bench = RestBench::new(daq, map.index, models, period_s, Pace::WallClock);
            run_sequence(bench, opts.procedure, &cx, cal, &out)?
        }
        Backend::SimRemote => {
            return Err(DaemonError::Backend(
                "maglevd calibrate runs on --backend sim (lockstep) or comedi, not sim-remote"
                    .into(),
            ))
        }
    };
    let passed =
        reports.len() == opts.procedure.sequence().len() && reports.iter().all(|r| r.passed);
    let mut result = CalibrationRun {
        reports,
        passed,
        base,
        calibration: cal,
        changed,
        written: None,
    };
    if passed && !result.changed.is_empty() {
        write_new(&out, &result, opts.procedure, &map)?;
        result.written = Some(out);
    }
    Ok(result)
}

/// The procedures in order on one bench, each on the calibration the ones
/// before it left; stops at the first that refuses. The bench is dropped
/// (amplifiers disabled, zero commands) on every way out.
fn run_sequence<D: Daq>(
    mut bench: RestBench<D>,
    procedure: InsituProcedure,
    cx: &Context,
    mut cal: SensorCalibration,
    origin: &Path,
) -> Result<(Vec<ProcedureReport>, SensorCalibration, Vec<String>), DaemonError> {
    let mut reports = Vec::new();
    let mut changed: Vec<String> = Vec::new();
    for step in procedure.sequence() {
        let run = match step {
            InsituProcedure::ZeroOffsets => zero_offsets::run,
            InsituProcedure::RestingGap => resting_gap::run,
            InsituProcedure::Amplifier => amplifier::run,
            InsituProcedure::FluxCrossCheck => flux_cross_check::run,
            InsituProcedure::All => unreachable!("`all` is a sequence of the others"),
        };
        let outcome = run(&mut bench, cx, &cal)
            .map_err(|e| DaemonError::Backend(format!("maglevd calibrate {}: {e}", step.name())))?;
        let passed = outcome.report.passed;
        reports.push(outcome.report);
        if !passed {
            break;
        }
        if !outcome.records.is_empty() {
            for r in outcome.records {
                if !changed.contains(&r.signal) {
                    changed.push(r.signal.clone());
                }
                cal.replace_linear(r);
            }
            bench.models = SensorModels::with_calibration(cx.params, &cal, origin)?;
        }
    }
    Ok((reports, cal, changed))
}

/// Checks the new calibration as preflight would, then writes it to a file
/// that must not exist yet.
fn write_new(
    path: &Path,
    run: &CalibrationRun,
    procedure: InsituProcedure,
    map: &ChannelMap,
) -> Result<(), DaemonError> {
    let cal = &run.calibration;
    cal.validate(path)?;
    cal.check_serials(path, map.serials())?;
    let body = toml::to_string(cal).map_err(|e| {
        DaemonError::File(FileError::whole_file(
            path,
            format!("cannot encode the calibration: {e}"),
        ))
    })?;
    let text = format!(
        "# Sensor calibration written by `maglevd calibrate {}` on {}.\n\
         # Base: {}. Records changed (re-sealed): {}; the others are the base's.\n\n{body}",
        procedure.name(),
        crate::logger::utc_iso(now_ns()),
        run.base
            .as_ref()
            .map_or("the nominal curves".to_string(), |p| p
                .display()
                .to_string()),
        run.changed.join(", "),
    );
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|e| {
            FileError::whole_file(
                path,
                format!(
                    "cannot create the new calibration file (never written over an old one): {e}"
                ),
            )
        })?;
    f.write_all(text.as_bytes())
        .and_then(|_| f.sync_all())
        .map_err(|e| {
            FileError::whole_file(path, format!("cannot write the new calibration: {e}"))
        })?;
    Ok(())
}
