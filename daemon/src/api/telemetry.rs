//! `subscribe_telemetry`: the run's samples, from the logger's [`Tap`]
//! (never from the loop), decimated per subscriber to its rate with the min
//! and max over each window (a spike is never hidden), one JSON line per
//! window, plus one line per event. Each subscriber has a bounded queue of
//! lines ([`CLIENT_QUEUE_LINES`], shared with its replies); a subscriber
//! whose queue is full has stopped reading: it is dropped (its connection
//! shut down), so it never slows the other clients, the logger or the loop.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Mutex;
use std::time::Duration;

use serde_json::{json, Value};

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

struct Subscriber {
    client: u64,
    rate_hz: f64,
    events: bool,
    lines: SyncSender<Vec<u8>>,
    /// Shuts the client's connection down (it has stopped reading).
    kill: Box<dyn Fn() + Send>,
    window: Option<Decimator>,
}

/// The server's subscribers; fed by one thread per run ([`Hub::feed`]).
#[derive(Default)]
pub struct Hub {
    subs: Mutex<Vec<Subscriber>>,
}

fn line(v: &Value) -> Vec<u8> {
    let mut l = serde_json::to_vec(v).unwrap_or_else(|_| b"{}".to_vec());
    l.push(b'\n');
    l
}

impl Hub {
    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Subscriber>> {
        self.subs.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Subscribes `client` (replacing its earlier subscription).
    pub fn subscribe(
        &self,
        client: u64,
        rate_hz: f64,
        events: bool,
        lines: SyncSender<Vec<u8>>,
        kill: Box<dyn Fn() + Send>,
    ) {
        let mut subs = self.lock();
        subs.retain(|s| s.client != client);
        subs.push(Subscriber {
            client,
            rate_hz,
            events,
            lines,
            kill,
            window: None,
        });
    }

    /// Whether `client` was subscribed.
    pub fn unsubscribe(&self, client: u64) -> bool {
        let mut subs = self.lock();
        let n = subs.len();
        subs.retain(|s| s.client != client);
        subs.len() != n
    }

    pub fn subscribers(&self) -> usize {
        self.lock().len()
    }

    /// Queues a line per subscriber; drops the ones whose queue is full.
    fn send_all(
        subs: &mut Vec<Subscriber>,
        mut make: impl FnMut(&mut Subscriber) -> Option<Value>,
    ) {
        subs.retain_mut(|sub| {
            let Some(v) = make(sub) else {
                return true;
            };
            match sub.lines.try_send(line(&v)) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) => {
                    tracing::warn!(
                        client = sub.client,
                        "telemetry subscriber stopped reading ({CLIENT_QUEUE_LINES} lines queued): dropped"
                    );
                    (sub.kill)();
                    false
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
    }

    fn samples(&self, batch: &[Sample], loop_rate_hz: f64, dropped: u64) {
        let mut subs = self.lock();
        for s in batch {
            Self::send_all(&mut subs, |sub| {
                let rate = sub.rate_hz;
                sub.window
                    .get_or_insert_with(|| Decimator::new(loop_rate_hz, rate))
                    .push(s, dropped)
            });
        }
    }

    fn events(&self, batch: &[Event], period_ns: u64) {
        let mut subs = self.lock();
        for e in batch {
            let mut v = event_json(e, period_ns);
            v["v"] = json!(VERSION);
            v["stream"] = json!("event");
            Self::send_all(&mut subs, |sub| sub.events.then(|| v.clone()));
        }
    }

    /// Every subscriber's partial window, at the run's end.
    fn flush(&self, dropped: u64) {
        Self::send_all(&mut self.lock(), |sub| {
            sub.window.as_mut().and_then(|w| w.flush(dropped))
        });
    }

    /// Drains a run's tap until the logger abandons it: the run's stream.
    /// Subscribers' windows start afresh with each run.
    pub fn feed(&self, mut tap: TapReader, loop_rate_hz: f64) {
        for sub in self.lock().iter_mut() {
            sub.window = None;
        }
        let period_ns = (1e9 / loop_rate_hz).round() as u64;
        let mut batch: Vec<Sample> = Vec::with_capacity(256);
        let mut evs: Vec<Event> = Vec::with_capacity(16);
        let mut last_tick = 0u64;
        loop {
            let abandoned = tap.samples.is_abandoned();
            batch.clear();
            while batch.len() < 256 {
                match tap.samples.pop() {
                    Ok(s) => batch.push(s),
                    Err(_) => break,
                }
            }
            if let Some(s) = batch.last() {
                last_tick = s.tick;
            }
            // Events after the samples of their tick, as in the log.
            let mut start = 0;
            evs.clear();
            while let Ok(e) = tap.events.peek() {
                if e.tick > last_tick && !(abandoned && batch.is_empty()) {
                    break;
                }
                evs.push(*e);
                let _ = tap.events.pop();
            }
            if !evs.is_empty() {
                // Samples up to the first event's tick, the events, the rest.
                let cut = batch
                    .iter()
                    .position(|s| s.tick > evs[0].tick)
                    .unwrap_or(batch.len());
                self.samples(
                    &batch[..cut],
                    loop_rate_hz,
                    tap.dropped.load(Ordering::Relaxed),
                );
                if evs
                    .iter()
                    .any(|e| matches!(e.kind, EventKind::Finished { .. }))
                {
                    // The run's last window goes out before its end.
                    self.flush(tap.dropped.load(Ordering::Relaxed));
                }
                self.events(&evs, period_ns);
                start = cut;
            }
            self.samples(
                &batch[start..],
                loop_rate_hz,
                tap.dropped.load(Ordering::Relaxed),
            );
            if batch.is_empty() {
                if abandoned && tap.samples.is_empty() && tap.events.is_empty() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(2));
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
