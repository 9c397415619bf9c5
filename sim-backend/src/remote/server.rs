//! The bench's side of the virtual DAQ: `maglev-sim serve`. The server owns
//! a lockstep [`SimDaq`] and drives it from the wall clock: every control
//! period it applies the outputs received since the last one, advances the
//! plant one period (amplifiers, heartbeat watchdog, skids, rail) and
//! publishes the scan. Whatever the client does (dies, stops, is slow, sends
//! garbage), the plant and the amplifiers' watchdog run on under the outputs
//! last written, as the bench's hardware holds its DAQ outputs.
//!
//! One client at a time: a second connection is refused (named by the pid
//! that holds the bench) while the first is alive; a client that dies is
//! dropped at once (its socket's end of file), so a restarted daemon
//! connects. The bench's view goes out as JSON lines (see `Server::status`):
//! periodically, at every event, and a last one at the end.

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, Daq, InputScan, OutputFrame};
use serde_json::{json, Value};

use super::seqpacket::{Received, SeqPacket};
use super::wire::{Hello, Message, Refused, Scan, Welcome, MAX_MESSAGE_BYTES};
use crate::model::{StaggerLayout, MAGNETS};
use crate::sensors::{SensorErrors, SensorSet};
use crate::{FaultSchedule, RestingBench, SimDaq};

/// What the simulated bench is made of (the server's command line).
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    pub params: PathBuf,
    pub channel_map: PathBuf,
    /// The magnet layout of Sec. 4.7.1 (the client's gain file must agree).
    pub staggered: bool,
    /// Control periods per second (the client's loop rate must agree).
    pub rate_hz: f64,
    /// The sensor noise seed.
    pub seed: u64,
    /// The amplifiers' heartbeat watchdog (s).
    pub watchdog_s: f64,
    /// Sensors with true curves of their own, from this seed.
    pub sensor_errors: Option<u64>,
    /// Faults to inject, at plant times (`FaultSchedule::load`).
    pub faults: Option<PathBuf>,
}

/// The simulated bench, built and checked, ready to serve.
pub struct Bench {
    daq: SimDaq,
    period_ns: u64,
    staggered: bool,
    channel_map: PathBuf,
    channel_map_sha256: String,
    watchdog_s: f64,
}

impl Bench {
    /// Loads the files and builds the plant resting on its skids; errors
    /// name the file, field and value.
    pub fn load(c: &BenchConfig) -> Result<Self, String> {
        if !(c.rate_hz.is_finite() && c.rate_hz >= 100.0 && c.rate_hz <= 100_000.0) {
            return Err(format!(
                "--rate-hz {} is outside 100..=100000 control periods per second",
                c.rate_hz
            ));
        }
        if !(c.watchdog_s.is_finite() && c.watchdog_s > 0.0) {
            return Err(format!(
                "--watchdog-s {} is not a positive time in seconds",
                c.watchdog_s
            ));
        }
        let mut params = BogieParams::load(&c.params)
            .map_err(|e| e.to_string())?
            .value;
        params.sensors.sample_rate_hz = c.rate_hz;
        let map = ChannelMap::load(&c.channel_map).map_err(|e| e.to_string())?;
        map.value
            .require_safety_lines()
            .map_err(|e| format!("{}: {e}", c.channel_map.display()))?;
        let period_ns = (1e9 / c.rate_hz).round() as u64;
        let layout = if c.staggered {
            StaggerLayout::Staggered
        } else {
            StaggerLayout::Centred
        };
        let sensors = match c.sensor_errors {
            Some(seed) => SensorSet::with_errors(&params, &SensorErrors::typical(seed)),
            None => SensorSet::nominal(&params),
        };
        let mut daq = SimDaq::resting(RestingBench {
            params: &params,
            map: &map.value,
            stagger: layout,
            disturbances: Default::default(),
            sensors,
            noise_seed: c.seed,
            period_s: period_ns as f64 * 1e-9,
            heartbeat_watchdog_s: c.watchdog_s,
        })
        .map_err(|e| {
            format!(
                "{}: the simulated bogie cannot be built: {e}",
                c.params.display()
            )
        })?;
        if let Some(f) = &c.faults {
            daq.set_fault_schedule(FaultSchedule::load(f).map_err(|e| e.to_string())?);
        }
        Ok(Self {
            daq,
            period_ns,
            staggered: c.staggered,
            channel_map: map.path,
            channel_map_sha256: map.sha256_hex,
            watchdog_s: c.watchdog_s,
        })
    }

    /// The client's hello against this bench: a welcome, or why not.
    fn check(&self, h: &Hello, trips: u32) -> Result<Welcome, String> {
        if h.period_ns != self.period_ns {
            return Err(format!(
                "the client's control period is {} ns, the bench's {} ns (maglev-sim serve --rate-hz)",
                h.period_ns, self.period_ns
            ));
        }
        if h.staggered != self.staggered {
            let name = |s: bool| if s { "staggered" } else { "centred" };
            return Err(format!(
                "the client's gains expect the {} magnet layout, the bench's is {} (--stagger)",
                name(h.staggered),
                name(self.staggered)
            ));
        }
        if h.channel_map_sha256() != self.channel_map_sha256 {
            return Err(format!(
                "the client's channel map (sha256 {}) is not the bench's {} (sha256 {})",
                &h.channel_map_sha256()[..12],
                self.channel_map.display(),
                &self.channel_map_sha256[..12]
            ));
        }
        Ok(Welcome {
            period_ns: self.period_ns,
            plant_time_s: self.daq.plant().time_s(),
            watchdog_trips: trips,
            watchdog_latched: self.daq.watchdog_tripped(),
        })
    }
}

/// How the server listens and reports.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeOptions {
    pub socket: PathBuf,
    /// Between two periodic status lines.
    pub report_interval: Duration,
    /// Run the server's thread under SCHED_FIFO at this priority (the bench
    /// is hardware: it should not wait for a busy machine). A refusal is a
    /// warning in the first status line, and the server runs on.
    pub sched_fifo_priority: Option<i32>,
}

/// Puts the calling thread under SCHED_FIFO; the OS's refusal as text.
fn sched_fifo(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall on the calling thread with a valid sched_param.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_FIFO priority {priority} refused ({}); running without",
            std::io::Error::last_os_error()
        ))
    }
}

/// One heartbeat-watchdog trip, in plant time.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Trip {
    tripped_s: f64,
    heartbeat_last_toggle_s: f64,
}

struct Client {
    socket: SeqPacket,
    pid: Option<i32>,
    since: Instant,
}

/// A connection that has not said hello yet.
struct Pending {
    socket: SeqPacket,
    since: Instant,
}

/// How long a new connection may take to say hello.
const HELLO_TIMEOUT: Duration = Duration::from_secs(1);
/// Connections waiting for their hello's answer; more are refused at once.
const MAX_PENDING: usize = 4;
/// Outputs waiting for their control period (a client far ahead is cut).
const FRAME_QUEUE: usize = 1024;

struct Server<'a> {
    bench: Bench,
    listener: SeqPacket,
    client: Option<Client>,
    pending: Vec<Pending>,
    frames: VecDeque<OutputFrame>,
    trips: Vec<Trip>,
    clients_served: u64,
    refused: u64,
    scans_published: u64,
    scans_dropped: u64,
    frames_received: u64,
    max_late_periods: u64,
    started: Instant,
    report: &'a mut dyn Write,
    buf: [u8; MAX_MESSAGE_BYTES],
}

/// A stale socket file (left by a server that died) is replaced; a live one refused.
fn bind(path: &Path) -> Result<SeqPacket, String> {
    if path.exists() {
        if SeqPacket::connect(path).is_ok() {
            return Err(format!("another server answers on {}", path.display()));
        }
        std::fs::remove_file(path)
            .map_err(|e| format!("cannot remove the stale socket {}: {e}", path.display()))?;
    }
    SeqPacket::listen(path).map_err(|e| format!("cannot listen on {}: {e}", path.display()))
}

/// Serves `bench` on `opts.socket` until `stop` is set (SIGTERM), writing
/// the status lines to `report`. Removes the socket file at the end.
pub fn serve(
    bench: Bench,
    opts: &ServeOptions,
    report: &mut dyn Write,
    stop: &AtomicBool,
) -> Result<(), String> {
    let listener = bind(&opts.socket)?;
    // Sleep to the period, not up to 50 us past it (the default timer slack).
    // SAFETY: plain prctl with integer arguments; failure only costs precision.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    let mut server = Server {
        bench,
        listener,
        client: None,
        pending: Vec::with_capacity(MAX_PENDING),
        frames: VecDeque::with_capacity(FRAME_QUEUE),
        trips: Vec::new(),
        clients_served: 0,
        refused: 0,
        scans_published: 0,
        scans_dropped: 0,
        frames_received: 0,
        max_late_periods: 0,
        started: Instant::now(),
        report,
        buf: [0u8; MAX_MESSAGE_BYTES],
    };
    let realtime = opts.sched_fifo_priority.map(sched_fifo);
    let result = server.run(opts, realtime, stop);
    let _ = std::fs::remove_file(&opts.socket);
    result
}

impl Server<'_> {
    fn run(
        &mut self,
        opts: &ServeOptions,
        realtime: Option<Result<(), String>>,
        stop: &AtomicBool,
    ) -> Result<(), String> {
        let period = Duration::from_nanos(self.bench.period_ns);
        let mut scan = InputScan::default();
        let mut scans: u64 = 0;
        let mut next_report = self.started;
        self.event(
            "listening",
            json!({"socket": opts.socket.display().to_string(),
                   "watchdog_s": self.bench.watchdog_s,
                   "period_ns": self.bench.period_ns,
                   "sched_fifo": realtime.as_ref().map(|r| r.is_ok()),
                   "realtime_warning": realtime.and_then(Result::err)}),
        )?;
        while !stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            self.connections(now)?;
            self.take_frames()?;
            // The plant catches up with the wall clock: scan k is due at k periods.
            let due = (now - self.started).as_nanos() as u64 / self.bench.period_ns + 1;
            let behind = due.saturating_sub(scans);
            if behind > 0 {
                self.max_late_periods = self.max_late_periods.max(behind - 1);
                let mut published = true;
                for k in 0..behind {
                    self.apply_frames_for(k, behind);
                    let was_latched = self.bench.daq.watchdog_tripped();
                    // Err only in an injected DAQ timeout: the scan is not published.
                    published = self.bench.daq.read_scan(&mut scan).is_ok();
                    scans += 1;
                    if self.bench.daq.watchdog_tripped() && !was_latched {
                        self.trip()?;
                    }
                }
                if published {
                    self.publish(scans - 1, &scan)?;
                }
            }
            if now >= next_report {
                self.event("status", Value::Null)?;
                next_report += opts.report_interval;
            }
            let next = self.started + period_times(period, scans);
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
        }
        self.event("final", Value::Null)
    }

    /// Accepts connections and answers each one's hello: a welcome, or a
    /// refusal (busy, or a bench that differs). The hello is read before
    /// any refusal: closing a Unix socket with unread data would reset the
    /// connection and lose the refusal's text.
    fn connections(&mut self, now: Instant) -> Result<(), String> {
        while let Some(socket) = self.listener.accept().map_err(|e| format!("accept: {e}"))? {
            if self.pending.len() < MAX_PENDING {
                self.pending.push(Pending { socket, since: now });
            } else {
                self.refuse(&socket, "busy: too many connections are saying hello")?;
            }
        }
        let mut k = 0;
        while k < self.pending.len() {
            let received = self.pending[k].socket.try_recv(&mut self.buf);
            match received {
                Ok(Received::Empty)
                    if now.duration_since(self.pending[k].since) < HELLO_TIMEOUT =>
                {
                    k += 1;
                }
                Ok(Received::Message(n)) => {
                    let p = self.pending.swap_remove(k);
                    let reply = match Message::decode(&self.buf[..n.min(MAX_MESSAGE_BYTES)]) {
                        Ok(Message::Hello(h)) => match &self.client {
                            Some(c) => Err(format!(
                                "busy: the bench is driven by pid {} (connected {:.1} s ago); one client at a time",
                                c.pid.map_or("?".to_string(), |p| p.to_string()),
                                now.duration_since(c.since).as_secs_f64()
                            )),
                            None => self.bench.check(&h, self.trips.len() as u32),
                        },
                        Ok(other) => Err(format!("the first message must be a hello, not {other:?}")),
                        Err(e) => Err(e.to_string()),
                    };
                    match reply {
                        Ok(welcome) => self.welcome(p, welcome, now)?,
                        Err(why) => self.refuse(&p.socket, &why)?,
                    }
                }
                // Silent past the timeout, gone, or failed: dropped.
                _ => {
                    self.pending.swap_remove(k);
                }
            }
        }
        Ok(())
    }

    fn welcome(&mut self, p: Pending, welcome: Welcome, now: Instant) -> Result<(), String> {
        let n = Message::Welcome(welcome).encode(&mut self.buf);
        if matches!(p.socket.send(&self.buf[..n]), Ok(true)) {
            self.clients_served += 1;
            self.frames.clear();
            let pid = p.socket.peer_pid();
            self.client = Some(Client {
                socket: p.socket,
                pid,
                since: now,
            });
            self.event("client", json!({"pid": pid}))?;
        }
        Ok(())
    }

    fn refuse(&mut self, socket: &SeqPacket, why: &str) -> Result<(), String> {
        self.refused += 1;
        let n = Message::Refused(Refused::new(why)).encode(&mut self.buf);
        let _ = socket.send(&self.buf[..n]);
        self.event("refused", json!({"pid": socket.peer_pid(), "why": why}))
    }

    /// Queues the client's outputs; a dead client is dropped (its last
    /// outputs hold), a client that sends garbage is refused and dropped.
    fn take_frames(&mut self) -> Result<(), String> {
        let Some(c) = &self.client else {
            return Ok(());
        };
        let mut lost: Option<String> = None;
        loop {
            match c.socket.try_recv(&mut self.buf) {
                Ok(Received::Empty) => break,
                Ok(Received::Message(n)) => {
                    match Message::decode(&self.buf[..n.min(MAX_MESSAGE_BYTES)]) {
                        Ok(Message::Frame(f)) => {
                            self.frames_received += 1;
                            if self.frames.len() == FRAME_QUEUE {
                                self.frames.pop_front();
                            }
                            self.frames.push_back(f.frame);
                        }
                        Ok(other) => {
                            lost = Some(format!("sent {other:?} instead of an output frame"));
                            break;
                        }
                        Err(e) => {
                            lost = Some(format!("sent a bad message: {e}"));
                            break;
                        }
                    }
                }
                Ok(Received::Closed) => {
                    lost = Some("closed the connection (or died)".into());
                    break;
                }
                Err(e) => {
                    lost = Some(format!("its socket failed: {e}"));
                    break;
                }
            }
        }
        if let Some(why) = lost {
            if let Some(c) = self.client.take() {
                if !why.starts_with("closed") {
                    self.refuse(&c.socket, &format!("the client {why}"))?;
                }
                self.event("client_lost", json!({"pid": c.pid, "why": why}))?;
            }
        }
        Ok(())
    }

    /// Before step `k` of `steps` (a late server catches up several
    /// periods at once): the queued outputs spread evenly over the steps,
    /// in order, so each heartbeat toggle lands near its own period.
    fn apply_frames_for(&mut self, k: u64, steps: u64) {
        let queued = self.frames.len() as u64;
        let take = if k + 1 == steps {
            queued
        } else {
            queued.div_ceil(steps - k)
        };
        for _ in 0..take {
            if let Some(f) = self.frames.pop_front() {
                // SimDaq's write never fails.
                let _ = self.bench.daq.write(&f);
            }
        }
    }

    fn trip(&mut self) -> Result<(), String> {
        self.trips.push(Trip {
            tripped_s: self.bench.daq.plant().time_s(),
            heartbeat_last_toggle_s: self.bench.daq.heartbeat_last_toggle_s(),
        });
        self.event("watchdog_trip", Value::Null)
    }

    fn publish(&mut self, seq: u64, scan: &InputScan) -> Result<(), String> {
        let Some(c) = &self.client else {
            return Ok(());
        };
        let n = Message::Scan(Scan {
            seq,
            plant_time_s: self.bench.daq.plant().time_s(),
            scan: *scan,
        })
        .encode(&mut self.buf);
        match c.socket.send(&self.buf[..n]) {
            Ok(true) => self.scans_published += 1,
            // A stopped or slow client: the scan is dropped, the plant runs on.
            Ok(false) => self.scans_dropped += 1,
            Err(e) => {
                if let Some(c) = self.client.take() {
                    self.event(
                        "client_lost",
                        json!({"pid": c.pid, "why": format!("its socket failed: {e}")}),
                    )?;
                }
            }
        }
        Ok(())
    }

    /// Writes one status line with the event's name and details.
    fn event(&mut self, event: &str, details: Value) -> Result<(), String> {
        let line = self.status(event, details);
        writeln!(self.report, "{line}")
            .and_then(|()| self.report.flush())
            .map_err(|e| format!("cannot write the report: {e}"))
    }

    /// The bench's view (see the README's `serve` section for the fields).
    fn status(&self, event: &str, details: Value) -> Value {
        let daq = &self.bench.daq;
        let truth = daq.plant().truth();
        let safety = daq.safety_log();
        let contacts = daq.plant().contacts();
        let m = &truth.magnets;
        json!({
            "event": event,
            "details": details,
            "wall_s": self.started.elapsed().as_secs_f64(),
            "plant_time_s": truth.time_s,
            "client_pid": self.client.as_ref().and_then(|c| c.pid),
            "clients_served": self.clients_served,
            "refused": self.refused,
            "frames_received": self.frames_received,
            "scans_published": self.scans_published,
            "scans_dropped": self.scans_dropped,
            "max_late_periods": self.max_late_periods,
            "watchdog_latched": daq.watchdog_tripped(),
            "heartbeat_last_toggle_s": daq.heartbeat_last_toggle_s(),
            "watchdog_trips": self.trips.iter().map(|t| json!({
                "tripped_s": t.tripped_s,
                "heartbeat_last_toggle_s": t.heartbeat_last_toggle_s,
            })).collect::<Vec<_>>(),
            "amplifiers_enabled": daq.amplifiers_enabled(),
            "gap_m": (0..MAGNETS).map(|i| m[i].gap_m).collect::<Vec<_>>(),
            "gap_rate_m_s": (0..MAGNETS).map(|i| m[i].gap_rate_m_s).collect::<Vec<_>>(),
            "current_a": (0..MAGNETS).map(|i| m[i].current_a).collect::<Vec<_>>(),
            "on_skid": (0..MAGNETS).map(|i| m[i].on_skid).collect::<Vec<_>>(),
            "touchdown_speed_m_s": safety.touchdown_speed_m_s,
            "touchdown_s": safety.touchdown_s,
            "rail_contacts": contacts.rail_contacts,
            "first_rail_contact_s": contacts.first_rail_contact_s,
        })
    }
}

/// `period * n` for any `n`.
fn period_times(period: Duration, n: u64) -> Duration {
    Duration::from_nanos(period.as_nanos() as u64 * n)
}
