//! `subscribe_telemetry`: the run's samples, from the logger's tap
//! (never from the loop), decimated per subscriber to its rate with the min
//! and max over each window (a spike is never hidden), one JSON line per
//! window, plus one line per event and one per change of the e-stop latch.
//! The [`Hub`] is a task that owns the subscribers ([`Subscriber`]: the
//! JSON lines are one kind). Each line subscriber has a bounded queue of
//! lines ([`CLIENT_QUEUE_LINES`], shared with its replies); a subscriber
//! whose queue is full has stopped reading: it is dropped (its connection
//! shut down), so it never slows the other clients, the logger or the loop.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde_json::{json, Value};
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::{mpsc, oneshot, watch};

use super::estop::Latch;
use super::protocol::VERSION;
use crate::interlock::{Fault, Reaction};
use crate::logger::{event_json, TapReader};
use crate::procedure::{ProcedureFile, StageKind};
use crate::sample::{Event, EventKind, Sample, LATERALS, MAGNETS};

/// The lines a client's writer holds before the client counts as stalled.
pub const CLIENT_QUEUE_LINES: usize = 256;
/// The tap's capacity: 0.8 s at 10 kHz.
pub const TAP_SAMPLES: usize = 8192;
pub const TAP_EVENTS: usize = 1024;

#[derive(Debug, Clone, Copy)]
struct MinMax<const N: usize> {
    min: [f64; N],
    max: [f64; N],
}

impl<const N: usize> MinMax<N> {
    fn new() -> Self {
        Self {
            min: [f64::INFINITY; N],
            max: [f64::NEG_INFINITY; N],
        }
    }
    fn add(&mut self, v: &[f64; N]) {
        // NaN is ignored by min/max; a window of NaN only reports null.
        for ((lo, hi), x) in self.min.iter_mut().zip(&mut self.max).zip(v) {
            *lo = lo.min(*x);
            *hi = hi.max(*x);
        }
    }
    fn json(&self) -> Value {
        let f = |a: &[f64; N]| -> Vec<Value> {
            a.iter()
                .map(|x| if x.is_finite() { json!(x) } else { Value::Null })
                .collect()
        };
        json!({"min": f(&self.min), "max": f(&self.max)})
    }
}

/// One subscriber's window: `every` ticks folded into one line.
#[derive(Debug, Clone)]
pub struct Decimator {
    every: u64,
    n: u64,
    first_tick: u64,
    first_time_s: f64,
    last_time_s: f64,
    stage_first: StageKind,
    stage: StageKind,
    gap: MinMax<MAGNETS>,
    current: MinMax<MAGNETS>,
    flux: MinMax<MAGNETS>,
    lateral: MinMax<LATERALS>,
    reaction: Reaction,
    first_fault: Fault,
    active_faults: u32,
    amplifier_enable: bool,
    stage_time_s: f64,
    setpoint_gap_m: [f64; MAGNETS],
    /// Valid on every tick of the window.
    magnet_valid: [bool; MAGNETS],
    lateral_valid: [bool; LATERALS],
    compute_ns_max: u64,
    wake_latency_ns_max: u64,
    overruns: u64,
    dropped_samples: u64,
    dropped_events: u64,
}

impl Decimator {
    /// Windows of `loop_rate_hz / rate_hz` ticks (at least one).
    pub fn new(loop_rate_hz: f64, rate_hz: f64) -> Self {
        let every = (loop_rate_hz / rate_hz).round().max(1.0) as u64;
        Self {
            every,
            n: 0,
            first_tick: 0,
            first_time_s: 0.0,
            last_time_s: 0.0,
            stage_first: StageKind::Preflight,
            stage: StageKind::Preflight,
            gap: MinMax::new(),
            current: MinMax::new(),
            flux: MinMax::new(),
            lateral: MinMax::new(),
            reaction: Reaction::None,
            first_fault: Fault::None,
            active_faults: 0,
            amplifier_enable: false,
            stage_time_s: 0.0,
            setpoint_gap_m: [0.0; MAGNETS],
            magnet_valid: [true; MAGNETS],
            lateral_valid: [true; LATERALS],
            compute_ns_max: 0,
            wake_latency_ns_max: 0,
            overruns: 0,
            dropped_samples: 0,
            dropped_events: 0,
        }
    }

    pub fn ticks_per_window(&self) -> u64 {
        self.every
    }

    /// Folds `s` in; returns the window's line when it is complete.
    pub fn push(&mut self, s: &Sample, tap_dropped: u64) -> Option<Value> {
        if self.n == 0 {
            self.first_tick = s.tick;
            self.first_time_s = s.time_s;
            self.stage_first = s.stage;
            self.gap = MinMax::new();
            self.current = MinMax::new();
            self.flux = MinMax::new();
            self.lateral = MinMax::new();
            self.reaction = Reaction::None;
            self.active_faults = 0;
            self.magnet_valid = [true; MAGNETS];
            self.lateral_valid = [true; LATERALS];
            self.compute_ns_max = 0;
            self.wake_latency_ns_max = 0;
        }
        self.n += 1;
        self.last_time_s = s.time_s;
        self.stage = s.stage;
        self.gap.add(&s.gap_m);
        self.current.add(&s.current_a);
        self.flux.add(&s.flux_density_t);
        self.lateral.add(&s.lateral_m);
        self.reaction = self.reaction.max(s.reaction);
        self.first_fault = s.first_fault;
        self.active_faults |= s.active_faults;
        self.amplifier_enable = s.amplifier_enable;
        self.stage_time_s = s.stage_time_s;
        self.setpoint_gap_m = s.setpoint_gap_m;
        for (all, v) in self.magnet_valid.iter_mut().zip(&s.magnet_valid) {
            *all &= *v;
        }
        for (all, v) in self.lateral_valid.iter_mut().zip(&s.lateral_valid) {
            *all &= *v;
        }
        self.compute_ns_max = self.compute_ns_max.max(s.compute_ns);
        self.wake_latency_ns_max = self.wake_latency_ns_max.max(s.wake_latency_ns);
        self.overruns = s.overruns;
        self.dropped_samples = s.dropped_samples;
        self.dropped_events = s.dropped_events;
        if self.n < self.every {
            return None;
        }
        Some(self.take_line(tap_dropped))
    }

    /// The window folded so far, short of its length, when the run has
    /// ended: a run stopped at once (an e-stop) still shows its last ticks.
    pub fn flush(&mut self, tap_dropped: u64) -> Option<Value> {
        (self.n > 0).then(|| self.take_line(tap_dropped))
    }

    /// The window's line; the next sample starts a new window.
    fn take_line(&mut self, tap_dropped: u64) -> Value {
        let ticks = self.n;
        self.n = 0;
        let faults: Vec<&str> = Fault::ALL
            .iter()
            .filter(|f| **f != Fault::None && self.active_faults & (1u32 << (**f as u32)) != 0)
            .map(|f| f.name())
            .collect();
        json!({
            "v": VERSION,
            "stream": "telemetry",
            "tick": self.first_tick,
            "ticks": ticks,
            "time_s": self.first_time_s,
            "end_time_s": self.last_time_s,
            "stage": self.stage.name(),
            "stage_first": self.stage_first.name(),
            "gap_m": self.gap.json(),
            "current_a": self.current.json(),
            "flux_density_t": self.flux.json(),
            "lateral_m": self.lateral.json(),
            "reaction": self.reaction.name(),
            "first_fault": self.first_fault.name(),
            "active_faults": faults,
            "amplifier_enable": self.amplifier_enable,
            "tap_dropped": tap_dropped,
            "stage_time_s": self.stage_time_s,
            "setpoint_gap_m": self.setpoint_gap_m,
            "magnet_valid": self.magnet_valid,
            "lateral_valid": self.lateral_valid,
            "loop": {
                "compute_ns_max": self.compute_ns_max,
                "wake_latency_ns_max": self.wake_latency_ns_max,
                "overruns": self.overruns,
                "dropped_samples": self.dropped_samples,
                "dropped_events": self.dropped_events,
            },
        })
    }
}

/// A procedure's stages in order with the time each takes when its exit
/// conditions hold at once (`expected_s`) and its timeout (`timeout_s`,
/// null for the hold, which ends by its duration; the hold also carries
/// its `max_gap_error_m`): what `start` and `status` report so a client
/// can show the run's progress and color the gaps.
pub fn stage_plan(p: &ProcedureFile) -> Value {
    let stage = |s: StageKind, expected_s: f64, timeout_s: Option<f64>| json!({"stage": s.name(), "expected_s": expected_s, "timeout_s": timeout_s});
    let mut hold = stage(StageKind::Hold, p.hold.duration_s, None);
    hold["max_gap_error_m"] = json!(p.hold.max_gap_error_m);
    json!([
        stage(
            StageKind::Preflight,
            p.preflight.settle_s,
            Some(p.preflight.timeout_s)
        ),
        stage(StageKind::Arm, p.arm.duration_s, Some(p.arm.timeout_s)),
        stage(
            StageKind::Lift,
            p.lift.duration_s + p.lift.settle_s,
            Some(p.lift.timeout_s)
        ),
        hold,
        stage(
            StageKind::Land,
            p.land.duration_s + p.land.settle_s,
            Some(p.land.timeout_s)
        ),
        stage(
            StageKind::Disarm,
            p.disarm.current_ramp_s,
            Some(p.disarm.timeout_s)
        ),
    ])
}

/// What a subscriber does after a delivery.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// Remove this subscriber (it stopped reading, or went away).
    Drop,
}

/// One subscriber of the runs' stream: it receives, in the log's order,
/// each run's samples and events (events after the samples of their tick),
/// the end of each run (after its last sample, before its `finished`
/// event), and every change of the server's e-stop latch (the present
/// state first). The JSON lines of `subscribe_telemetry` are one kind
/// ([`LineSubscriber`]); another server (a Foxglove live view) is another.
/// Calls come from the hub's task: they must not block.
pub trait Subscriber: Send + 'static {
    fn run_started(&mut self, loop_rate_hz: f64) -> Flow;
    /// `tap_dropped`: samples the tap has dropped in this run so far.
    fn sample(&mut self, s: &Sample, tap_dropped: u64) -> Flow;
    fn event(&mut self, e: &Event, period_ns: u64) -> Flow;
    fn run_ended(&mut self, tap_dropped: u64) -> Flow;
    fn latch(&mut self, latch: Latch) -> Flow;
}

/// A shared line of bytes (JSON and its newline).
pub type LineBytes = std::sync::Arc<[u8]>;

/// `v` as one line.
pub fn line(v: &Value) -> LineBytes {
    let mut l = serde_json::to_vec(v).unwrap_or_else(|_| b"{}".to_vec());
    l.push(b'\n');
    l.into()
}

/// `subscribe_telemetry`'s subscriber: windows of `rate_hz` folded by a
/// [`Decimator`], event lines (with `events`), latch lines, into the
/// client's bounded queue, shared with its replies. A full queue means
/// the client stopped reading: it is cut off (`kill`) and dropped.
pub struct LineSubscriber {
    pub client: u64,
    pub rate_hz: f64,
    pub events: bool,
    pub lines: mpsc::Sender<LineBytes>,
    /// Shuts the client's connection down.
    pub kill: Box<dyn Fn() + Send>,
    window: Option<Decimator>,
}

impl LineSubscriber {
    pub fn new(
        client: u64,
        rate_hz: f64,
        events: bool,
        lines: mpsc::Sender<LineBytes>,
        kill: Box<dyn Fn() + Send>,
    ) -> Self {
        Self {
            client,
            rate_hz,
            events,
            lines,
            kill,
            window: None,
        }
    }

    fn send(&mut self, v: Option<Value>) -> Flow {
        let Some(v) = v else {
            return Flow::Continue;
        };
        match self.lines.try_send(line(&v)) {
            Ok(()) => Flow::Continue,
            Err(TrySendError::Full(_)) => {
                tracing::warn!(
                    client = self.client,
                    "telemetry subscriber stopped reading ({CLIENT_QUEUE_LINES} lines queued): dropped"
                );
                (self.kill)();
                Flow::Drop
            }
            Err(TrySendError::Closed(_)) => Flow::Drop,
        }
    }
}

impl Subscriber for LineSubscriber {
    fn run_started(&mut self, loop_rate_hz: f64) -> Flow {
        self.window = Some(Decimator::new(loop_rate_hz, self.rate_hz));
        Flow::Continue
    }

    fn sample(&mut self, s: &Sample, tap_dropped: u64) -> Flow {
        let line = self.window.as_mut().and_then(|w| w.push(s, tap_dropped));
        self.send(line)
    }

    fn event(&mut self, e: &Event, period_ns: u64) -> Flow {
        if !self.events {
            return Flow::Continue;
        }
        let mut v = event_json(e, period_ns);
        v["v"] = json!(VERSION);
        v["stream"] = json!("event");
        self.send(Some(v))
    }

    fn run_ended(&mut self, tap_dropped: u64) -> Flow {
        let line = self.window.take().and_then(|mut w| w.flush(tap_dropped));
        self.send(line)
    }

    fn latch(&mut self, latch: Latch) -> Flow {
        self.send(Some(latch_json(latch)))
    }
}

/// The `latch` stream line: the server's e-stop latch, sent at
/// subscription and whenever it changes, run or no run.
pub fn latch_json(latch: Latch) -> Value {
    json!({
        "v": VERSION,
        "stream": "latch",
        "estop_latched": latch.latched(),
        "latched_by": latch.latched_by.map(|b| b.name()),
    })
}

enum HubMsg {
    Subscribe(u64, Box<dyn Subscriber>),
    Unsubscribe(u64, oneshot::Sender<bool>),
    Run(TapReader, f64, Arc<AtomicU8>),
}

/// The telemetry fan-out: one task owns the subscribers, drains each
/// run's tap (the logger's copy of the loop's rings, never the loop's)
/// every [`DRAIN_EVERY`] while a run streams, and passes the latch's
/// changes on. Cloned handles talk to it over a bounded channel.
#[derive(Clone)]
pub struct Hub {
    tx: mpsc::Sender<HubMsg>,
}

/// How often the hub drains a run's tap (the tap is an SPSC ring without
/// a wake-up): a latched fault reaches the subscribers this long after
/// the logger has it, at most one window late.
pub const DRAIN_EVERY: Duration = Duration::from_millis(2);

impl Hub {
    /// Starts the hub's task on the present runtime.
    pub fn spawn(latch: watch::Receiver<Latch>) -> Self {
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(run_hub(rx, latch));
        Self { tx }
    }

    /// Subscribes `key` (replacing its earlier subscription).
    pub async fn subscribe(&self, key: u64, sub: Box<dyn Subscriber>) {
        let _ = self.tx.send(HubMsg::Subscribe(key, sub)).await;
    }

    /// Whether `key` was subscribed.
    pub async fn unsubscribe(&self, key: u64) -> bool {
        let (tx, rx) = oneshot::channel();
        if self.tx.send(HubMsg::Unsubscribe(key, tx)).await.is_err() {
            return false;
        }
        rx.await.unwrap_or(false)
    }

    /// Streams a run's tap to every subscriber until the logger abandons
    /// it, keeping `stage` at the last sample's stage (`StageKind as u8`).
    pub async fn feed(&self, tap: TapReader, loop_rate_hz: f64, stage: Arc<AtomicU8>) {
        let _ = self.tx.send(HubMsg::Run(tap, loop_rate_hz, stage)).await;
    }
}

/// A run being streamed: its tap and where the merge stands.
struct RunStream {
    tap: TapReader,
    stage: Arc<AtomicU8>,
    period_ns: u64,
    /// Whether the subscribers have had the run's end.
    ended: bool,
}

struct HubState {
    subs: Vec<(u64, Box<dyn Subscriber>)>,
}

impl HubState {
    fn each(&mut self, mut f: impl FnMut(&mut dyn Subscriber) -> Flow) {
        self.subs
            .retain_mut(|(_, s)| f(s.as_mut()) == Flow::Continue);
    }

    /// Drains what the tap holds: samples in order, each tick's events
    /// after its sample, the run's end before its `finished` (or, if the
    /// loop died without one, when the tap is abandoned). Returns whether
    /// the run's stream is over.
    fn drain(&mut self, run: &mut RunStream) -> bool {
        let abandoned = run.tap.samples.is_abandoned();
        let dropped = run.tap.dropped.load(Ordering::Relaxed);
        let mut n = 0;
        while let Ok(s) = run.tap.samples.pop() {
            // Events of earlier ticks are in their ring before this sample
            // was in its (the logger pushes them in that order).
            self.events_before(run, Some(s.tick), dropped);
            run.stage.store(s.stage as u8, Ordering::Relaxed);
            self.each(|sub| sub.sample(&s, dropped));
            n += 1;
            if n == 4096 {
                return false;
            }
        }
        if !(abandoned && run.tap.samples.is_empty()) {
            return false;
        }
        self.events_before(run, None, dropped);
        if !run.ended {
            self.each(|sub| sub.run_ended(dropped));
            run.ended = true;
        }
        true
    }

    /// Delivers the events of ticks before `tick` (all of them: `None`).
    fn events_before(&mut self, run: &mut RunStream, tick: Option<u64>, dropped: u64) {
        while let Ok(e) = run.tap.events.peek() {
            if tick.is_some_and(|t| e.tick >= t) {
                return;
            }
            let Ok(e) = run.tap.events.pop() else {
                return;
            };
            if matches!(e.kind, EventKind::Finished { .. }) && !run.ended {
                // The run's last window goes out before its end.
                self.each(|sub| sub.run_ended(dropped));
                run.ended = true;
            }
            self.each(|sub| sub.event(&e, run.period_ns));
        }
    }
}

async fn run_hub(mut rx: mpsc::Receiver<HubMsg>, mut latch: watch::Receiver<Latch>) {
    let mut st = HubState { subs: Vec::new() };
    let mut run: Option<RunStream> = None;
    let mut tick = tokio::time::interval(DRAIN_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            msg = rx.recv() => match msg {
                None => return,
                Some(HubMsg::Subscribe(key, mut sub)) => {
                    st.subs.retain(|(k, _)| *k != key);
                    let mut ok = sub.latch(*latch.borrow()) == Flow::Continue;
                    if let (true, Some(r)) = (ok, &run) {
                        ok = sub.run_started(1e9 / r.period_ns as f64) == Flow::Continue;
                    }
                    if ok {
                        st.subs.push((key, sub));
                    }
                }
                Some(HubMsg::Unsubscribe(key, reply)) => {
                    let n = st.subs.len();
                    st.subs.retain(|(k, _)| *k != key);
                    let _ = reply.send(st.subs.len() != n);
                }
                Some(HubMsg::Run(tap, loop_rate_hz, stage)) => {
                    if let Some(mut old) = run.take() {
                        // The old run's logger has let go of its tap (one
                        // run at a time): what is left goes out now, a
                        // bounded number of batches.
                        for _ in 0..=TAP_SAMPLES / 4096 + 1 {
                            if st.drain(&mut old) {
                                break;
                            }
                        }
                    }
                    st.each(|sub| sub.run_started(loop_rate_hz));
                    run = Some(RunStream {
                        tap,
                        stage,
                        period_ns: (1e9 / loop_rate_hz).round() as u64,
                        ended: false,
                    });
                }
            },
            changed = latch.changed() => {
                if changed.is_err() {
                    return;
                }
                let now = *latch.borrow_and_update();
                st.each(|sub| sub.latch(now));
            }
            _ = tick.tick(), if run.is_some() => {
                if let Some(r) = &mut run {
                    if st.drain(r) {
                        run = None;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_runs_last_partial_window_is_flushed_once() {
        let mut d = Decimator::new(10_000.0, 1000.0);
        let lines: Vec<Value> = (0..15u64)
            .filter_map(|tick| {
                let s = Sample {
                    tick,
                    time_s: tick as f64 * 1e-4,
                    first_fault: if tick == 14 {
                        Fault::SoftwareEStop
                    } else {
                        Fault::None
                    },
                    ..Sample::default()
                };
                d.push(&s, 0)
            })
            .collect();
        assert_eq!(lines.len(), 1);
        let last = d.flush(0).expect("the partial window");
        assert_eq!(last["tick"], json!(10));
        assert_eq!(last["ticks"], json!(5));
        assert_eq!(last["first_fault"], json!("software_estop"));
        assert!(d.flush(0).is_none(), "flushed twice");
    }

    #[test]
    fn windows_keep_the_spike_and_the_extremes() {
        let mut d = Decimator::new(10_000.0, 1000.0);
        assert_eq!(d.ticks_per_window(), 10);
        let mut out = Vec::new();
        for tick in 0..30u64 {
            let mut s = Sample {
                tick,
                time_s: tick as f64 * 1e-4,
                ..Sample::default()
            };
            s.gap_m = [0.010; MAGNETS];
            if tick == 13 {
                s.gap_m[2] = 0.002; // a one-tick spike
                s.active_faults = 1 << (Fault::GapBelowMinSafe as u32);
            }
            s.current_a[0] = tick as f64;
            if let Some(v) = d.push(&s, 0) {
                out.push(v);
            }
        }
        assert_eq!(out.len(), 3);
        assert_eq!(out[1]["tick"], json!(10));
        assert_eq!(out[1]["gap_m"]["min"][2], json!(0.002));
        assert_eq!(out[1]["gap_m"]["max"][2], json!(0.010));
        assert_eq!(out[1]["current_a"]["min"][0], json!(10.0));
        assert_eq!(out[1]["current_a"]["max"][0], json!(19.0));
        assert_eq!(out[1]["active_faults"], json!(["gap_below_min_safe"]));
        assert_eq!(out[2]["active_faults"], json!([]));
        assert_eq!(out[0]["gap_m"]["min"][2], json!(0.010));
        // One window per tick above the loop's rate.
        assert_eq!(Decimator::new(10_000.0, 20_000.0).ticks_per_window(), 1);
        assert_eq!(Decimator::new(10_000.0, 1.0).ticks_per_window(), 10_000);
    }

    #[test]
    fn windows_carry_loop_health_maxima_validity_and_stage_time() {
        let mut d = Decimator::new(10_000.0, 2000.0);
        let mut out = Vec::new();
        for tick in 0..10u64 {
            let mut s = Sample {
                tick,
                time_s: tick as f64 * 1e-4,
                stage_time_s: 1.0 + tick as f64 * 1e-4,
                magnet_valid: [true; MAGNETS],
                lateral_valid: [true; LATERALS],
                compute_ns: 5_000 + tick,
                wake_latency_ns: if tick == 2 { 90_000 } else { 1_000 },
                overruns: tick / 3,
                dropped_samples: tick,
                ..Sample::default()
            };
            s.setpoint_gap_m = [0.010 + tick as f64 * 1e-5; MAGNETS];
            if tick == 1 {
                s.magnet_valid[4] = false; // one invalid tick marks the window
            }
            if let Some(v) = d.push(&s, 0) {
                out.push(v);
            }
        }
        assert_eq!(out.len(), 2);
        assert_eq!(out[0]["loop"]["wake_latency_ns_max"], json!(90_000));
        assert_eq!(out[0]["loop"]["compute_ns_max"], json!(5_004));
        assert_eq!(out[0]["loop"]["overruns"], json!(1));
        assert_eq!(out[0]["loop"]["dropped_samples"], json!(4));
        assert_eq!(out[0]["magnet_valid"][4], json!(false));
        assert_eq!(out[0]["magnet_valid"][3], json!(true));
        assert_eq!(out[1]["magnet_valid"][4], json!(true));
        assert_eq!(out[1]["loop"]["wake_latency_ns_max"], json!(1_000));
        assert_eq!(out[1]["loop"]["compute_ns_max"], json!(5_009));
        assert_eq!(out[1]["stage_time_s"], json!(1.0 + 9.0 * 1e-4));
        assert_eq!(out[1]["setpoint_gap_m"][0], json!(0.010 + 9.0 * 1e-5));
    }

    #[test]
    fn the_stage_plan_adds_the_settling_times_and_has_no_hold_timeout() {
        let path = crate::procedure::procedures_dir().join("six-decentralized.toml");
        let text = std::fs::read_to_string(&path).expect("procedure file");
        let p: ProcedureFile = toml::from_str(&text).expect("valid");
        let plan = stage_plan(&p);
        let stages: Vec<&str> = plan
            .as_array()
            .expect("array")
            .iter()
            .map(|s| s["stage"].as_str().expect("name"))
            .collect();
        assert_eq!(
            stages,
            ["preflight", "arm", "lift", "hold", "land", "disarm"]
        );
        assert_eq!(
            plan[2]["expected_s"],
            json!(p.lift.duration_s + p.lift.settle_s)
        );
        assert_eq!(plan[3]["expected_s"], json!(p.hold.duration_s));
        assert_eq!(plan[3]["timeout_s"], Value::Null);
        assert_eq!(plan[3]["max_gap_error_m"], json!(p.hold.max_gap_error_m));
        assert_eq!(plan[5]["timeout_s"], json!(p.disarm.timeout_s));
    }
}
