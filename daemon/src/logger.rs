//! The MCAP logger, on its own thread: it drains the loop's sample and
//! event rings and writes one file per run.
//!
//! - `/maglevd/sample`: every tick, CDR with the ros2msg schema
//!   `maglevd_msgs/msg/Sample` ([`crate::sample::SAMPLE_SCHEMA`]).
//! - `/maglevd/stage`, `/maglevd/events`, `/maglevd/dropouts`,
//!   `/maglevd/summary`: JSON, each with a JSON Schema.
//! - The config, parameter, channel map, gain and procedure files as
//!   attachments, and their SHA-256 in the `maglevd.files` metadata record;
//!   the run's identity in `maglevd.run`.
//!
//! zstd chunks are closed and flushed at least every `flush_interval_s`, so
//! a crash loses at most that. `log_time` is the tick's scheduled time from
//! the run's UTC start, strictly increasing over the whole file: an event
//! of tick N is stamped a few ns after sample N. The file is finalized on a
//! normal end, on SIGINT/SIGTERM (the run lands first), and when a thread
//! panics (the handle's `Drop`, or the loop's abandoned ring).
//!
//! A write that fails (disk full, I/O error, the `log.max_file_bytes` cap)
//! raises the handle's failure flag, which the loop reads every tick as the
//! `logger_failure` interlock; from then on the logger stops writing but
//! keeps draining the rings, so the loop never waits for a dead log, and
//! the report carries the error.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mcap::records::MessageHeader;
use mcap::{Attachment, Compression, WriteOptions, Writer};
use rtrb::{Consumer, Producer, RingBuffer};
use serde_json::{json, Value};

use crate::interlock::Fault;
use crate::procedure::StageKind;
use crate::sample::{encode_cdr, Event, EventKind, Sample, SAMPLE_SCHEMA, SAMPLE_SCHEMA_NAME};

pub const SAMPLE_TOPIC: &str = "/maglevd/sample";
pub const STAGE_TOPIC: &str = "/maglevd/stage";
pub const EVENTS_TOPIC: &str = "/maglevd/events";
pub const DROPOUTS_TOPIC: &str = "/maglevd/dropouts";
pub const SUMMARY_TOPIC: &str = "/maglevd/summary";

/// A file the run used, recorded in the log.
#[derive(Debug, Clone)]
pub struct RecordedFile {
    /// `config`, `params`, `channel_map`, `gains`, `procedure`.
    pub role: String,
    pub path: PathBuf,
    pub sha256_hex: String,
    pub bytes: Vec<u8>,
}

/// What the logger needs before it starts.
pub struct LoggerSetup {
    pub path: PathBuf,
    pub files: Vec<RecordedFile>,
    /// The `maglevd.run` metadata record.
    pub run_metadata: BTreeMap<String, String>,
    /// UTC start of the run (ns since the Unix epoch): tick 0's log_time.
    pub start_epoch_ns: u64,
    pub period_ns: u64,
    pub flush_interval: Duration,
    pub zstd_level: u32,
    pub chunk_size_bytes: u64,
    /// `log.max_file_bytes`: the file may not grow past this (None: no cap).
    pub max_file_bytes: Option<u64>,
    /// On a track run: where the logger measures the ride quality.
    pub ride: Option<RideWindow>,
}

/// The ticks whose samples make the ride quality (Sec. 5.5, ISO 2631-1), and
/// what the figures need: heave acceleration, the mean of the active magnets'
/// accelerometers (absolute, as on the bogie); lateral acceleration, the rate
/// of the estimator's lateral rate (relative to the rails: the bogie has no
/// lateral accelerometer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RideWindow {
    pub from_tick: u64,
    pub to_tick: u64,
    pub active: [bool; crate::sample::MAGNETS],
    pub rate_hz: f64,
    pub threshold_m_s2: f64,
}

/// The samples of a [`RideWindow`] as the logger collects them.
struct RideRecorder {
    window: RideWindow,
    heave_m_s2: Vec<f64>,
    lateral_m_s2: Vec<f64>,
    last_lateral_rate: Option<f64>,
}

impl RideRecorder {
    fn new(window: RideWindow) -> Self {
        let n = window.to_tick.saturating_sub(window.from_tick) as usize;
        Self {
            window,
            heave_m_s2: Vec::with_capacity(n),
            lateral_m_s2: Vec::with_capacity(n),
            last_lateral_rate: None,
        }
    }

    fn sample(&mut self, s: &Sample) {
        let w = &self.window;
        let rate = s.mode_rates[4];
        let last = self.last_lateral_rate.replace(rate).unwrap_or(rate);
        if s.tick < w.from_tick || s.tick >= w.to_tick {
            return;
        }
        let (mut sum, mut count) = (0.0, 0.0);
        for (a, _) in s.accel_m_s2.iter().zip(w.active).filter(|(_, on)| *on) {
            sum += a;
            count += 1.0;
        }
        // Down positive in the sample; the figures are magnitudes.
        self.heave_m_s2.push(sum / count);
        self.lateral_m_s2.push((rate - last) * w.rate_hz);
    }

    fn finish(self) -> Option<maglev_sim::ride_quality::RideQuality> {
        if self.heave_m_s2.len() < 2 {
            return None;
        }
        Some(maglev_sim::ride_quality::RideQuality::of(
            &self.heave_m_s2,
            &self.lateral_m_s2,
            self.window.rate_hz,
            self.window.threshold_m_s2,
        ))
    }
}

/// The log file, refusing to grow past its cap as a full disk would. After
/// its first failed write it refuses every later one: nothing is ever
/// appended after a partial record, so what is on disk is whole records and
/// at most one cut short ([`crate::logread::extent`] finds where), which
/// [`seal_after_failure`] cuts back.
struct LogFile {
    file: File,
    cap: Option<u64>,
    pos: u64,
    failed: bool,
}

impl LogFile {
    fn refuse(&mut self, e: std::io::Error) -> std::io::Error {
        self.failed = true;
        e
    }
}

impl Write for LogFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.failed {
            return Err(std::io::Error::other(
                "an earlier write to the log failed: nothing more is written",
            ));
        }
        if let Some(cap) = self.cap {
            if self.pos + buf.len() as u64 > cap {
                return Err(self.refuse(std::io::Error::other(format!(
                    "the log would pass log.max_file_bytes ({cap} bytes)"
                ))));
            }
        }
        match self.file.write(buf) {
            Ok(n) => {
                self.pos += n as u64;
                Ok(n)
            }
            Err(e) => Err(self.refuse(e)),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.failed {
            return Err(std::io::Error::other("an earlier write to the log failed"));
        }
        self.file.flush()
    }
}

/// After a failed write (a full disk, an I/O error, the cap): the log cut
/// back to its last whole record, and given the 50-byte end marker
/// ([`crate::logread::end_marker`]) if there is room, so every reader, the
/// official ones' included, reads it up to there (never past `cap`,
/// `log.max_file_bytes`). What it did, for the report.
fn seal_after_failure(path: &std::path::Path, cap: Option<u64>) -> String {
    let sealed = (|| -> std::io::Result<String> {
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)?;
        let extent = crate::logread::extent(&mut f)?.map_err(std::io::Error::other)?;
        f.set_len(extent.complete_bytes)?;
        f.seek(SeekFrom::Start(extent.complete_bytes))?;
        let marker = crate::logread::end_marker();
        let room = cap.is_none_or(|c| extent.complete_bytes + marker.len() as u64 <= c);
        let marked = if room {
            f.write_all(&marker).and_then(|()| f.sync_all())
        } else {
            Err(std::io::Error::other("past log.max_file_bytes"))
        };
        if marked.is_err() {
            f.set_len(extent.complete_bytes)?;
        }
        Ok(format!(
            "the log was cut back to its last whole record ({} of {} bytes){}; `maglevd log recover` makes a finalized copy",
            extent.complete_bytes,
            extent.file_bytes,
            if marked.is_ok() { " and given an end marker" } else { " (no room for an end marker)" }
        ))
    })();
    sealed
        .unwrap_or_else(|e| format!("the log could not be cut back to its last whole record: {e}"))
}

impl Seek for LogFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.file.seek(to)?;
        Ok(self.pos)
    }
}

/// A copy of the loop's samples and events for the operator API's
/// telemetry, fed by the logger thread (never by the loop) after it has
/// logged them: a push into a full ring drops the copy (counted in
/// `dropped`), so a slow reader never slows the logger, let alone the loop.
pub struct Tap {
    pub samples: Producer<Sample>,
    pub events: Producer<Event>,
    pub dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

/// The reading end of a [`Tap`]: abandoned once the logger has drained the loop.
pub struct TapReader {
    pub samples: Consumer<Sample>,
    pub events: Consumer<Event>,
    pub dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

/// A tap with room for `samples` samples and `events` events.
pub fn tap(samples: usize, events: usize) -> (Tap, TapReader) {
    let (sp, sc) = RingBuffer::new(samples);
    let (ep, ec) = RingBuffer::new(events);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    (
        Tap {
            samples: sp,
            events: ep,
            dropped: dropped.clone(),
        },
        TapReader {
            samples: sc,
            events: ec,
            dropped,
        },
    )
}

impl Tap {
    fn sample(&mut self, s: &Sample) {
        if self.samples.push(*s).is_err() {
            self.dropped
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
    fn event(&mut self, e: &Event) {
        let _ = self.events.push(*e);
    }
}

/// Messages from the main thread once the loop has ended.
pub enum Control {
    /// The run summary, written on `/maglevd/summary` before the file is finished.
    Summary(Value),
}

/// What the logger reports when it has finished the file.
#[derive(Debug, Clone, Default)]
pub struct LoggerReport {
    pub path: PathBuf,
    pub samples: u64,
    pub events: u64,
    pub dropouts: u64,
    pub dropped_ticks: u64,
    pub bytes: u64,
    pub flushes: u64,
    /// CPU time the logger thread used (s).
    pub cpu_s: f64,
    pub wall_s: f64,
    /// The first write that failed (the log is incomplete from there on),
    /// and the tick of the sample being logged when it did.
    pub error: Option<String>,
    pub failed_at_tick: Option<u64>,
    /// On a track run, the ride quality of its window (also in the summary record).
    pub ride_quality: Option<maglev_sim::ride_quality::RideQuality>,
}

/// The running logger: finish it with [`LoggerHandle::finish`]; dropping it
/// (on an error path or a panic's unwinding) finishes the file too.
pub struct LoggerHandle {
    control: Option<mpsc::Sender<Control>>,
    thread: Option<JoinHandle<LoggerReport>>,
    failed: Arc<AtomicBool>,
}

impl LoggerHandle {
    /// Raised once a write has failed: the loop's `logger_failure` input.
    pub fn failed_flag(&self) -> Arc<AtomicBool> {
        self.failed.clone()
    }

    /// Sends the summary, waits for the file to be finished. A write that
    /// failed is in the report's `error`, not an `Err`: the loop has reacted
    /// to it and the run's outcome is still to be told.
    pub fn finish(mut self, summary: Option<Value>) -> Result<LoggerReport, String> {
        if let (Some(tx), Some(s)) = (self.control.take(), summary) {
            let _ = tx.send(Control::Summary(s));
        }
        self.control = None;
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => Ok(r),
            Some(Err(_)) => Err("the logger thread panicked".into()),
            None => Err("the logger was already finished".into()),
        }
    }
}

impl Drop for LoggerHandle {
    fn drop(&mut self) {
        self.control = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A JSON channel on `topic` with a JSON Schema named `title` (an object of
/// `properties`), as Foxglove and the official readers expect.
fn add_json_channel<W: std::io::Write + std::io::Seek>(
    writer: &mut Writer<W>,
    title: &str,
    topic: &str,
    properties: Value,
) -> Result<u16, mcap::McapError> {
    let schema = writer.add_schema(title, "jsonschema", &json_schema(title, properties))?;
    writer.add_channel(schema, topic, "json", &BTreeMap::new())
}

fn json_schema(title: &str, properties: Value) -> Vec<u8> {
    serde_json::to_vec(&json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
    }))
    .expect("schema")
}

/// Thread CPU time (s) of the calling thread.
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: writes one timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

struct Channels {
    sample: u16,
    stage: u16,
    events: u16,
    dropouts: u16,
    summary: u16,
}

struct Log {
    writer: Writer<BufWriter<LogFile>>,
    /// The same file, to sync it after each flush: a power loss loses at
    /// most what came since (`log.flush_interval_s`).
    sync: File,
    ch: Channels,
    seq: BTreeMap<u16, u32>,
    last_log_time: u64,
    start_epoch_ns: u64,
    period_ns: u64,
    buf: Vec<u8>,
    report: LoggerReport,
}

impl Log {
    fn open(setup: &LoggerSetup) -> Result<Self, String> {
        let file = File::create(&setup.path)
            .map_err(|e| format!("cannot create the log {}: {e}", setup.path.display()))?;
        let opts = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(setup.zstd_level)
            // Compress in this thread: no zstd workers competing with the loop for a core.
            .compression_threads(0)
            .chunk_size(Some(setup.chunk_size_bytes))
            .profile("ros2")
            .library(format!("maglevd {}", env!("CARGO_PKG_VERSION")));
        let sync = file
            .try_clone()
            .map_err(|e| format!("cannot open the log {} twice: {e}", setup.path.display()))?;
        let file = LogFile {
            file,
            cap: setup.max_file_bytes,
            pos: 0,
            failed: false,
        };
        let mut writer = opts
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| format!("cannot start the MCAP file: {e}"))?;
        let e = |e: mcap::McapError| format!("cannot write the MCAP header: {e}");
        let sample_schema = writer
            .add_schema(SAMPLE_SCHEMA_NAME, "ros2msg", SAMPLE_SCHEMA.as_bytes())
            .map_err(e)?;
        let meta = BTreeMap::new();
        let sample = writer
            .add_channel(sample_schema, SAMPLE_TOPIC, "cdr", &meta)
            .map_err(e)?;
        let stage = add_json_channel(&mut writer, "maglevd.StageChange", STAGE_TOPIC, json!({
                        "tick": {"type": "integer"}, "time_s": {"type": "number"},
                        "event": {"type": "string", "enum": ["stage_entered", "stage_completed", "stage_failed"]},
                        "stage": {"type": "string"}, "controlled_landing": {"type": "boolean"},
                        "reason": {"type": "string"}, "condition": {"type": "string"},
                        "magnet": {"type": "integer"}, "value": {"type": "number"}, "limit": {"type": "number"}
                    })).map_err(e)?;
        let events = add_json_channel(
            &mut writer,
            "maglevd.Event",
            EVENTS_TOPIC,
            json!({
                "tick": {"type": "integer"}, "time_s": {"type": "number"},
                "event": {"type": "string"}, "fault": {"type": "string"},
                "reaction": {"type": "string"}, "magnet": {"type": "integer"},
                "value": {"type": "number"}, "succeeded": {"type": "boolean"}
            }),
        )
        .map_err(e)?;
        let dropouts = add_json_channel(
            &mut writer,
            "maglevd.Dropout",
            DROPOUTS_TOPIC,
            json!({"first_tick": {"type": "integer"}, "count": {"type": "integer"}}),
        )
        .map_err(e)?;
        let summary = add_json_channel(
            &mut writer,
            "maglevd.RunSummary",
            SUMMARY_TOPIC,
            json!({"procedure": {"type": "string"}, "succeeded": {"type": "boolean"},
                           "stages": {"type": "array"}, "log": {"type": "string"}}),
        )
        .map_err(e)?;

        let e = |e: mcap::McapError| format!("cannot record the run's files: {e}");
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "maglevd.run".into(),
                metadata: setup.run_metadata.clone(),
            })
            .map_err(e)?;
        let mut files = BTreeMap::new();
        for f in &setup.files {
            files.insert(
                f.role.clone(),
                format!("{} sha256:{}", f.path.display(), f.sha256_hex),
            );
            writer
                .attach(&Attachment {
                    log_time: setup.start_epoch_ns,
                    create_time: setup.start_epoch_ns,
                    name: format!("{}:{}", f.role, f.path.display()),
                    media_type: "application/toml".into(),
                    data: Cow::Borrowed(&f.bytes),
                })
                .map_err(e)?;
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "maglevd.files".into(),
                metadata: files,
            })
            .map_err(e)?;
        writer.flush().map_err(e)?;
        Ok(Self {
            writer,
            sync,
            ch: Channels {
                sample,
                stage,
                events,
                dropouts,
                summary,
            },
            seq: BTreeMap::new(),
            last_log_time: 0,
            start_epoch_ns: setup.start_epoch_ns,
            period_ns: setup.period_ns,
            buf: Vec::with_capacity(2048),
            report: LoggerReport {
                path: setup.path.clone(),
                ..Default::default()
            },
        })
    }

    /// Writes `data` on `channel` at `log_time` (raised to keep log_time strictly increasing).
    fn write(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<(), String> {
        let log_time = log_time.max(self.last_log_time + 1);
        self.last_log_time = log_time;
        let seq = self.seq.entry(channel).or_insert(0);
        *seq += 1;
        self.writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: channel,
                    sequence: *seq,
                    log_time,
                    publish_time: log_time,
                },
                data,
            )
            .map_err(|e| format!("cannot write to the log: {}", with_causes(&e)))
    }

    fn tick_time(&self, tick: u64) -> u64 {
        self.start_epoch_ns + tick * self.period_ns
    }

    fn sample(&mut self, s: &Sample) -> Result<(), String> {
        let mut buf = std::mem::take(&mut self.buf);
        encode_cdr(s, &mut buf);
        let r = self.write(self.ch.sample, self.tick_time(s.tick), &buf);
        self.buf = buf;
        self.report.samples += 1;
        r
    }

    fn dropout(&mut self, first_tick: u64, count: u64) -> Result<(), String> {
        let v = json!({"first_tick": first_tick, "count": count});
        self.report.dropouts += 1;
        self.report.dropped_ticks += count;
        let data = serde_json::to_vec(&v).expect("json");
        self.write(self.ch.dropouts, self.tick_time(first_tick), &data)
    }

    fn event(&mut self, e: &Event) -> Result<(), String> {
        let v = event_json(e, self.period_ns);
        let channel = if e.kind.is_stage_change() {
            self.ch.stage
        } else {
            self.ch.events
        };
        self.report.events += 1;
        let data = serde_json::to_vec(&v).expect("json");
        self.write(channel, self.tick_time(e.tick) + 1, &data)
    }
}

/// An event as the log's `/maglevd/stage` and `/maglevd/events` channels
/// (and the operator API's event lines) carry it.
pub fn event_json(e: &Event, period_ns: u64) -> Value {
    {
        let time_s = e.tick as f64 * period_ns as f64 * 1e-9;
        let mut v = json!({"tick": e.tick, "time_s": time_s, "event": e.kind.name()});
        let o = v.as_object_mut().expect("object");
        match e.kind {
            EventKind::StageEntered {
                stage,
                controlled_landing,
            } => {
                o.insert("stage".into(), stage.name().into());
                o.insert("controlled_landing".into(), controlled_landing.into());
            }
            EventKind::StageCompleted { stage } => {
                o.insert("stage".into(), stage.name().into());
            }
            EventKind::StageFailed {
                stage,
                reason,
                condition,
                magnet,
                value,
                limit,
            } => {
                o.insert("stage".into(), stage.name().into());
                o.insert("reason".into(), reason.name().into());
                o.insert("condition".into(), condition.name().into());
                o.insert("magnet".into(), magnet.into());
                o.insert("value".into(), finite(value));
                o.insert("limit".into(), finite(limit));
            }
            EventKind::Fault {
                fault,
                reaction,
                magnet,
                value,
            } => {
                o.insert("fault".into(), fault.name().into());
                o.insert("reaction".into(), reaction.name().into());
                o.insert("magnet".into(), magnet.into());
                o.insert("value".into(), finite(value));
            }
            EventKind::Reaction { reaction } => {
                o.insert("reaction".into(), reaction.name().into());
            }
            EventKind::Finished { succeeded, at_rest } => {
                o.insert("succeeded".into(), succeeded.into());
                o.insert("at_rest".into(), at_rest.into());
            }
            EventKind::MagnetLost {
                magnet,
                driven,
                flux_loop,
            } => {
                let ids: Vec<u8> = (0..8u8)
                    .filter(|i| driven & (1 << i) != 0)
                    .map(|i| i + 1)
                    .collect();
                o.insert("magnet".into(), magnet.into());
                o.insert("driven".into(), ids.into());
                o.insert("flux_loop".into(), flux_loop.into());
            }
            EventKind::AbortRequested | EventKind::TestInputStarted => {}
        }
        v
    }
}

/// An error with its causes (the MCAP writer's I/O error names only itself).
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cause = c.source();
    }
    s
}

fn finite(v: f64) -> Value {
    if v.is_finite() {
        v.into()
    } else {
        Value::Null
    }
}

/// Starts the logger thread; the file is created before this returns.
pub fn spawn(
    setup: LoggerSetup,
    samples: Consumer<Sample>,
    events: Consumer<Event>,
) -> Result<LoggerHandle, String> {
    spawn_tapped(setup, samples, events, None)
}

/// The first failed write: kept, and flagged to the loop. Once failed,
/// the logger writes nothing more (the file is broken at that point).
struct Health {
    failed: Arc<AtomicBool>,
    error: Option<(String, u64)>,
}

impl Health {
    fn ok(&self) -> bool {
        self.error.is_none()
    }

    fn check(&mut self, r: Result<(), String>, tick: u64) {
        if let (Err(e), None) = (r, &self.error) {
            self.failed.store(true, Ordering::Relaxed);
            self.error = Some((e, tick));
        }
    }
}

/// [`spawn`], forwarding each sample and event it has logged into `tap`.
pub fn spawn_tapped(
    setup: LoggerSetup,
    mut samples: Consumer<Sample>,
    mut events: Consumer<Event>,
    mut tap: Option<Tap>,
) -> Result<LoggerHandle, String> {
    let mut log = Log::open(&setup)?;
    let (tx, rx) = mpsc::channel::<Control>();
    let flush_interval = setup.flush_interval;
    let mut ride = setup.ride.map(RideRecorder::new);
    let cap = setup.max_file_bytes;
    let failed = Arc::new(AtomicBool::new(false));
    let mut health = Health {
        failed: failed.clone(),
        error: None,
    };
    let thread = std::thread::Builder::new()
        .name("maglevd-logger".into())
        .spawn(move || -> LoggerReport {
            let wall = Instant::now();
            let cpu0 = thread_cpu_s();
            let mut last_flush = Instant::now();
            let mut expected_tick = 0u64;
            loop {
                let mut busy = false;
                while let Ok(s) = samples.pop() {
                    busy = true;
                    if health.ok() {
                        if s.tick > expected_tick {
                            let r = log.dropout(expected_tick, s.tick - expected_tick);
                            health.check(r, s.tick);
                        }
                        let r = log.sample(&s);
                        health.check(r, s.tick);
                    }
                    expected_tick = s.tick + 1;
                    if let Some(r) = &mut ride {
                        r.sample(&s);
                    }
                    if let Some(t) = &mut tap {
                        t.sample(&s);
                    }
                    while let Ok(e) = events.peek() {
                        if e.tick > s.tick {
                            break;
                        }
                        let e = events.pop().expect("peeked");
                        if health.ok() {
                            let r = log.event(&e);
                            health.check(r, e.tick);
                        }
                        if let Some(t) = &mut tap {
                            t.event(&e);
                        }
                    }
                    if last_flush.elapsed() >= flush_interval {
                        break;
                    }
                }
                if last_flush.elapsed() >= flush_interval {
                    if health.ok() {
                        let r = log
                            .writer
                            .flush()
                            .map_err(|e| with_causes(&e))
                            .and_then(|()| log.sync.sync_data().map_err(|e| e.to_string()));
                        health.check(r, expected_tick.saturating_sub(1));
                    }
                    log.report.flushes += 1;
                    last_flush = Instant::now();
                }
                if !busy {
                    if samples.is_abandoned() && samples.is_empty() {
                        while let Ok(e) = events.pop() {
                            if health.ok() {
                                let r = log.event(&e);
                                health.check(r, e.tick);
                            }
                            if let Some(t) = &mut tap {
                                t.event(&e);
                            }
                        }
                        // The telemetry reader sees the tap abandoned: the run's stream ends.
                        drop(tap.take());
                        break;
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            }
            // The loop has ended: wait for the summary (or for the main
            // thread to give up), then finish the file.
            let ride_quality = ride.and_then(RideRecorder::finish);
            if let Ok(Control::Summary(mut v)) = rx.recv() {
                if let (Some(rq), Some(summary)) = (&ride_quality, v.as_object_mut()) {
                    summary.insert("ride_quality".into(), serde_json::json!(rq));
                }
                if health.ok() {
                    let data = serde_json::to_vec(&v).expect("json");
                    let t = log.last_log_time + 1;
                    let r = log.write(log.ch.summary, t, &data);
                    health.check(r, expected_tick.saturating_sub(1));
                }
            }
            if health.ok() {
                let r = log.writer.finish().map(|_| ()).map_err(|e| with_causes(&e));
                health.check(r, expected_tick.saturating_sub(1));
            }
            let mut report = log.report;
            report.ride_quality = ride_quality;
            report.cpu_s = thread_cpu_s() - cpu0;
            report.wall_s = wall.elapsed().as_secs_f64();
            drop(log.writer);
            if let Some((e, tick)) = health.error {
                report.error = Some(format!("{e}; {}", seal_after_failure(&report.path, cap)));
                report.failed_at_tick = Some(tick);
            }
            report.bytes = std::fs::metadata(&report.path)
                .map(|m| m.len())
                .unwrap_or(0);
            report
        })
        .map_err(|e| format!("cannot start the logger thread: {e}"))?;
    Ok(LoggerHandle {
        control: Some(tx),
        thread: Some(thread),
        failed,
    })
}

/// `t` (ns since the Unix epoch) as UTC, formatted by `time` (the
/// calibration records' dates use the same crate); before the epoch or
/// beyond `time`'s range, the epoch.
fn utc(epoch_ns: u64, format: &[time::format_description::BorrowedFormatItem<'_>]) -> String {
    let t = time::OffsetDateTime::from_unix_timestamp_nanos(i128::from(epoch_ns))
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    t.format(format).unwrap_or_default()
}

/// `YYYYMMDDTHHMMSS.mmmZ` for a time in ns since the Unix epoch (UTC): a
/// log's file name.
pub fn utc_stamp(epoch_ns: u64) -> String {
    utc(
        epoch_ns,
        time::macros::format_description!(
            "[year][month][day]T[hour][minute][second].[subsecond digits:3]Z"
        ),
    )
}

/// ISO 8601 with nanoseconds, for the metadata.
pub fn utc_iso(epoch_ns: u64) -> String {
    utc(
        epoch_ns,
        time::macros::format_description!(
            "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:9]Z"
        ),
    )
}

/// Names the stage for a sample's `stage` byte.
pub fn stage_name(v: u8) -> &'static str {
    StageKind::STAGES
        .iter()
        .find(|s| **s as u8 == v)
        .map_or("done", |s| s.name())
}

/// Names a fault byte.
pub fn fault_name(v: u8) -> &'static str {
    Fault::from_u8(v).name()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps_are_right() {
        // 2024-02-29T13:45:06.789Z
        let ns = 1_709_214_306_789_000_000u64;
        assert_eq!(utc_stamp(ns), "20240229T134506.789Z");
        assert_eq!(utc_iso(0), "1970-01-01T00:00:00.000000000Z");
    }
}
