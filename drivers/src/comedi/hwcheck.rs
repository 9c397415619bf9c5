//! `maglevd hw-check` as a library: list the boards, their subdevices and
//! ranges, the mapped channels with their present readings, and the
//! round-trip time of a full tick's I/O (p50, p99, max over N ticks); and
//! the preflight rule that refuses to arm when that round trip does not fit
//! the control period.

use std::fmt;
use std::path::PathBuf;
use std::time::Instant;

use super::backend::{open_devices_pub, ChannelInfo, ChannelKind, ComediDaq, OpenOptions};
use super::board::{validate, BoardInfo};
use super::error::ComediError;
use super::library::Comedilib;
use crate::channel_map::{ChannelMap, MapMode};
use crate::daq::{Daq, InputScan, OutputFrame, MAX_AI_CHANNELS, MAX_AO_CHANNELS};

/// How much of the control period one tick's I/O may take at p99 (the rest
/// is the estimator, controller and interlocks); the max must fit the period.
pub const DEFAULT_IO_BUDGET: f64 = 0.5;

/// What `hw-check` does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HwCheckOptions {
    pub mode: MapMode,
    /// Ticks of I/O to time.
    pub ticks: usize,
    /// The control period, s (100 us at 10 kHz).
    pub period_s: f64,
    /// The fraction of the period the p99 round trip may take.
    pub io_budget: f64,
}

impl Default for HwCheckOptions {
    fn default() -> Self {
        Self {
            mode: MapMode::Bogie,
            ticks: 10_000,
            period_s: 100e-6,
            io_budget: DEFAULT_IO_BUDGET,
        }
    }
}

/// Round-trip figures of one tick's I/O (`read_scan` then `write`), in us.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundTrip {
    pub ticks: usize,
    pub syscalls_per_tick: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
    pub read_p99_us: f64,
    pub write_p99_us: f64,
}

impl RoundTrip {
    /// Figures from per-tick samples (ns): read, write, whole tick.
    pub fn from_samples(
        read_ns: &mut [u64],
        write_ns: &mut [u64],
        tick_ns: &mut [u64],
        syscalls: usize,
    ) -> Self {
        let pct = |v: &mut [u64], q: f64| -> f64 {
            if v.is_empty() {
                return f64::NAN;
            }
            v.sort_unstable();
            let i = ((v.len() as f64 - 1.0) * q).round() as usize;
            v[i] as f64 / 1e3
        };
        let mean = if tick_ns.is_empty() {
            f64::NAN
        } else {
            tick_ns.iter().sum::<u64>() as f64 / tick_ns.len() as f64 / 1e3
        };
        Self {
            ticks: tick_ns.len(),
            syscalls_per_tick: syscalls,
            p50_us: pct(tick_ns, 0.5),
            p99_us: pct(tick_ns, 0.99),
            max_us: pct(tick_ns, 1.0),
            mean_us: mean,
            read_p99_us: pct(read_ns, 0.99),
            write_p99_us: pct(write_ns, 0.99),
        }
    }

    /// Whether the I/O fits: p99 within `io_budget` of the period and the
    /// max within the whole period.
    pub fn fits(&self, period_s: f64, io_budget: f64) -> bool {
        let period_us = period_s * 1e6;
        self.p99_us <= io_budget * period_us && self.max_us <= period_us
    }

    /// The preflight rule: refuses to arm when the I/O does not fit.
    pub fn preflight(&self, period_s: f64, io_budget: f64) -> Result<(), ComediError> {
        if self.fits(period_s, io_budget) {
            Ok(())
        } else {
            Err(ComediError::RoundTripTooSlow {
                p99_us: self.p99_us,
                max_us: self.max_us,
                ticks: self.ticks,
                period_us: period_s * 1e6,
            })
        }
    }
}

impl fmt::Display for RoundTrip {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "tick I/O round trip over {} ticks ({} comedi_do_insnlist calls a tick): p50 {:.1} us, p99 {:.1} us, max {:.1} us, mean {:.1} us (read p99 {:.1} us, write p99 {:.1} us)",
            self.ticks, self.syscalls_per_tick, self.p50_us, self.p99_us, self.max_us, self.mean_us, self.read_p99_us, self.write_p99_us
        )
    }
}

/// Times `ticks` ticks of `read_scan` + `write(frame)`. The sample buffers
/// are allocated here, before the timed loop.
pub fn measure_round_trip(
    daq: &mut ComediDaq,
    ticks: usize,
    frame: &OutputFrame,
) -> Result<RoundTrip, ComediError> {
    let mut rd = vec![0u64; ticks];
    let mut wr = vec![0u64; ticks];
    let mut tk = vec![0u64; ticks];
    let mut scan = InputScan::default();
    for i in 0..ticks {
        let t0 = Instant::now();
        daq.read_scan(&mut scan)
            .map_err(|e| io_error(daq, "read_scan", e))?;
        let t1 = Instant::now();
        daq.write(frame).map_err(|e| io_error(daq, "write", e))?;
        let t2 = Instant::now();
        rd[i] = (t1 - t0).as_nanos() as u64;
        wr[i] = (t2 - t1).as_nanos() as u64;
        tk[i] = (t2 - t0).as_nanos() as u64;
    }
    Ok(RoundTrip::from_samples(
        &mut rd,
        &mut wr,
        &mut tk,
        daq.syscalls_per_tick(),
    ))
}

fn io_error(daq: &ComediDaq, what: &str, e: crate::daq::DaqError) -> ComediError {
    ComediError::Io {
        what: what.to_string(),
        device: daq
            .boards()
            .first()
            .map(|b| b.device.clone())
            .unwrap_or_default(),
        subdevice: 0,
        reason: e.to_string(),
    }
}

/// One mapped channel and its present reading.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    pub channel: ChannelInfo,
    /// Analog: the code read (AI) or written (AO).
    pub code: Option<u32>,
    /// Analog: that code in volts.
    pub volts: Option<f64>,
    /// Digital: the raw level.
    pub level: Option<bool>,
}

/// What `maglevd hw-check` prints.
#[derive(Debug, Clone, PartialEq)]
pub struct HwCheckReport {
    pub library: PathBuf,
    pub mode: MapMode,
    pub boards: Vec<BoardInfo>,
    /// Everything the map asks for that a board lacks (empty when valid).
    pub problems: Vec<ComediError>,
    pub readings: Vec<Reading>,
    pub round_trip: Option<RoundTrip>,
    pub period_s: f64,
    pub io_budget: f64,
    /// Whether the instruction lists are locked in memory, or why not.
    pub memory_locked: Result<(), String>,
}

impl HwCheckReport {
    /// The preflight of a real run: the first problem, or the round trip
    /// that does not fit the control period.
    pub fn preflight(&self) -> Result<(), ComediError> {
        if let Some(p) = self.problems.first() {
            return Err(p.clone());
        }
        match &self.round_trip {
            Some(rt) => rt.preflight(self.period_s, self.io_budget),
            None => Err(ComediError::Map("no round trip was measured".into())),
        }
    }

    /// Whether the check passed (no problem, and the I/O fits).
    pub fn passed(&self) -> bool {
        self.preflight().is_ok()
    }
}

impl fmt::Display for HwCheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "libcomedi: {} ({} mode)",
            self.library.display(),
            match self.mode {
                MapMode::Bogie => "bogie",
                MapMode::Bench => "bench",
            }
        )?;
        for b in &self.boards {
            write!(f, "{b}")?;
        }
        if !self.readings.is_empty() {
            writeln!(f, "mapped channels:")?;
        }
        for r in &self.readings {
            let c = &r.channel;
            write!(
                f,
                "  {} {:>2} {:<18} {}/{}/{:<2}",
                c.kind.short(),
                c.index,
                c.signal,
                c.device,
                c.subdevice,
                c.channel
            )?;
            if let (Some(conv), Some(range)) = (&c.conversion, c.range) {
                let lr = conv.range();
                write!(
                    f,
                    " range {range} [{}, {}] V maxdata {}",
                    lr.min, lr.max, lr.maxdata
                )?;
            }
            if let (Some(code), Some(v)) = (r.code, r.volts) {
                write!(f, " = {code} ({v:+.4} V)")?;
            }
            if let (Some(level), Some(ah)) = (r.level, c.active_high) {
                write!(
                    f,
                    " = {} (active {}, {})",
                    u8::from(level),
                    if ah { "high" } else { "low" },
                    if level == ah {
                        "asserted"
                    } else {
                        "not asserted"
                    }
                )?;
            }
            if let Some(cal) = &c.calibration {
                write!(f, ", {cal}")?;
            }
            writeln!(f)?;
        }
        match &self.memory_locked {
            Ok(()) => writeln!(f, "instruction lists locked in memory (mlock)")?,
            Err(e) => writeln!(f, "instruction lists not locked in memory: {e}")?,
        }
        if let Some(rt) = &self.round_trip {
            writeln!(f, "{rt}")?;
        }
        for p in &self.problems {
            writeln!(f, "problem: {p}")?;
        }
        match self.preflight() {
            Ok(()) => write!(
                f,
                "hw-check PASSED: the map fits the boards and one tick's I/O fits the {:.0} us period",
                self.period_s * 1e6
            ),
            Err(e) => write!(f, "hw-check FAILED: {e}"),
        }
    }
}

/// Runs the hardware check of `map`: opens and lists every board, checks
/// the map against them and, when it fits, opens the backend, reads every
/// mapped channel once and times `opts.ticks` ticks of I/O, holding the
/// outputs at the safe frame (0 V, amplifiers disabled, no heartbeat).
/// A missing libcomedi or device node is an `Err` (one sentence); a map that
/// asks for what a board lacks is listed in the report's `problems`.
pub fn hw_check(map: &ChannelMap, opts: HwCheckOptions) -> Result<HwCheckReport, ComediError> {
    let lib = Comedilib::shared()?;
    let devices = open_devices_pub(&lib, map)?;
    let boards: Vec<BoardInfo> = devices.iter().map(|d| d.info()).collect();
    let mut problems = validate(map, &devices);
    drop(devices);
    if opts.mode == MapMode::Bogie {
        if let Err(e) = map.require_safety_lines() {
            problems.push(ComediError::SafetyLinesMissing {
                lines: e.lines.join(", "),
            });
        }
    }
    let mut report = HwCheckReport {
        library: lib.path().to_path_buf(),
        mode: opts.mode,
        boards,
        problems,
        readings: Vec::new(),
        round_trip: None,
        period_s: opts.period_s,
        io_budget: opts.io_budget,
        memory_locked: Err("the backend was not opened".into()),
    };
    if !report.problems.is_empty() {
        return Ok(report);
    }
    let mut daq = ComediDaq::open_with(
        lib,
        map,
        OpenOptions {
            mode: opts.mode,
            lock_memory: true,
        },
    )?;
    report.memory_locked = daq.memory_locked().clone();
    let mut scan = InputScan::default();
    let safe = daq.safe_frame();
    daq.read_scan(&mut scan)
        .map_err(|e| io_error(&daq, "read_scan", e))?;
    daq.write(&safe).map_err(|e| io_error(&daq, "write", e))?;
    let mut ai = [0u32; MAX_AI_CHANNELS];
    let mut ao = [0u32; MAX_AO_CHANNELS];
    daq.last_codes(&mut ai);
    daq.last_written_codes(&mut ao);
    for c in daq.channels() {
        let (code, level) = match c.kind {
            ChannelKind::AnalogInput => (Some(ai[c.index]), None),
            ChannelKind::AnalogOutput => (Some(ao[c.index]), None),
            ChannelKind::DigitalInput => (None, Some(scan.di >> c.index & 1 == 1)),
            ChannelKind::DigitalOutput => (None, Some(safe.do_bits >> c.index & 1 == 1)),
        };
        let volts = code.and_then(|k| c.conversion.map(|cv| cv.to_volts(k)));
        report.readings.push(Reading {
            channel: c.clone(),
            code,
            volts,
            level,
        });
    }
    report.round_trip = Some(measure_round_trip(&mut daq, opts.ticks.max(1), &safe)?);
    Ok(report)
}
