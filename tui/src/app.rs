//! The screen's state, pure: updated from the server's JSON lines (replies,
//! telemetry windows, events), which replay builds from the MCAP log in
//! the same shape, so live and replay share every view.

use std::collections::VecDeque;

use maglev_calibration::BogieParams;
use maglevd::sample::{LATERALS, MAGNETS};
use maglevd::StageKind;
use serde_json::Value;

/// Telemetry windows kept for the strip charts: 60 s at the 50 Hz the
/// console subscribes at.
pub const HISTORY_WINDOWS: usize = 3000;
/// Event-log lines kept.
pub const EVENT_LINES: usize = 200;
/// The strip charts' selectable windows (s).
pub const CHART_WINDOWS_S: [f64; 5] = [2.0, 5.0, 10.0, 30.0, 60.0];

/// The limits the views color against, from the bogie's parameter file and
/// the procedure's hold.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    pub nominal_gap_m: f64,
    pub resting_gap_m: f64,
    pub min_safe_gap_m: f64,
    pub max_safe_gap_m: f64,
    /// The hold's `max_gap_error_m`, once the procedure is known.
    pub max_gap_error_m: Option<f64>,
    pub continuous_current_a: f64,
    pub peak_current_a: f64,
    pub saturation_flux_density_t: f64,
    /// Each magnet's place seen from above (x forward, y left, m), in
    /// magnet order.
    pub places_m: Vec<(f64, f64)>,
    /// The lateral lasers' stations along the bogie (x, m).
    pub lateral_x_m: Vec<f64>,
    /// The lasers' range (m): their reading's limit.
    pub lateral_range_m: [f64; 2],
}

impl Limits {
    pub fn from_params(p: &BogieParams) -> Self {
        Self {
            nominal_gap_m: p.gap.nominal_m,
            resting_gap_m: p.gap.resting_m,
            min_safe_gap_m: p.gap.min_safe_m,
            max_safe_gap_m: p.gap.max_safe_m,
            max_gap_error_m: None,
            continuous_current_a: p.magnet.max_continuous_current_a,
            peak_current_a: p.magnet.max_peak_current_a,
            saturation_flux_density_t: p.magnet.saturation_flux_density_t,
            places_m: p.layout.magnets.iter().map(|m| (m.x, m.y)).collect(),
            lateral_x_m: p.sensors.lateral_sensor.x_m.clone(),
            lateral_range_m: p.sensors.lateral_sensor.range_m,
        }
    }
}

/// How a reading stands against its limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// No reading yet.
    Unknown,
    Ok,
    Warn,
    Alarm,
}

/// The min and max of a quantity over the last telemetry window.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Span {
    pub min: Option<f64>,
    pub max: Option<f64>,
}

impl Span {
    fn of(v: &Value, i: usize) -> Self {
        Self {
            min: v["min"][i].as_f64(),
            max: v["max"][i].as_f64(),
        }
    }

    /// The midpoint, for a one-number display.
    pub fn mid(&self) -> Option<f64> {
        match (self.min, self.max) {
            (Some(a), Some(b)) => Some(0.5 * (a + b)),
            (a, b) => a.or(b),
        }
    }
}

/// One magnet's readings over the last window.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MagnetReading {
    pub gap_m: Span,
    pub current_a: Span,
    pub flux_density_t: Span,
    pub setpoint_gap_m: Option<f64>,
    /// Valid on every tick of the window.
    pub valid: Option<bool>,
    /// The last fault the loop reported for this magnet.
    pub fault: Option<String>,
}

/// One telemetry window for the strip charts.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryPoint {
    pub time_s: f64,
    pub gap_m: [Span; MAGNETS],
    pub lateral_m: [Span; LATERALS],
    pub current_a: [Span; MAGNETS],
}

#[derive(Debug, Clone, PartialEq)]
pub enum StageState {
    Pending,
    Running { controlled_landing: bool },
    Completed { took_s: f64 },
    Failed { why: String },
}

/// One row of the procedure's stages.
#[derive(Debug, Clone, PartialEq)]
pub struct StageRow {
    pub stage: String,
    /// How long it takes when its exit conditions hold at once (s).
    pub expected_s: Option<f64>,
    pub timeout_s: Option<f64>,
    pub state: StageState,
    pub entered_s: Option<f64>,
}

/// The interlocks as the loop reports them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InterlockState {
    pub reaction: String,
    pub first_fault: String,
    /// The first fault's event (time, magnet, value), when it was seen.
    pub first_fault_detail: Option<String>,
    pub active_faults: Vec<String>,
    pub amplifier_enable: Option<bool>,
}

/// Loop health: the last window's maxima and the run's.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopHealth {
    pub compute_ns_max: Option<u64>,
    pub wake_latency_ns_max: Option<u64>,
    pub run_compute_ns_max: u64,
    pub run_wake_latency_ns_max: u64,
    pub overruns: u64,
    pub dropped_samples: u64,
    pub tap_dropped: u64,
    pub windows: u64,
    /// The control period, from the windows' tick count and times (ns).
    pub period_ns: Option<u64>,
}

/// Where the data comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    Live {
        address: String,
        connected: bool,
    },
    Replay {
        file: String,
        time_s: f64,
        end_s: f64,
    },
}

/// This client's session with the server (live only).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Session {
    pub you: Option<u64>,
    pub you_control: bool,
    /// Who holds control, as `status` names them.
    pub controller: Option<String>,
    pub clients: usize,
    /// The server's e-stop latch; `None` until the server has said (a
    /// console that is not connected does not know).
    pub estop_latched: Option<bool>,
    /// What set the latch (`status.latched_by`): the server's start
    /// (`boot`: it starts faulted) or an e-stop.
    pub latched_at_boot: bool,
    pub procedures: Vec<(String, String)>,
}

/// The software e-stop the console is sending over a connection of its
/// own (the server obeys an e-stop before admission, whatever the
/// console's own connection is doing): pressed, then retried until the
/// server confirms it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EStopSend {
    /// Pressed and not yet confirmed.
    pub pending: bool,
    /// Why the last attempt failed (the API cannot be reached).
    pub failure: Option<String>,
    pub attempts: u32,
}

/// What the operator asks of the server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    EStop,
    TakeControl,
    ReleaseControl,
    Start(String),
    Abort,
    Acknowledge,
}

impl Action {
    /// The request's name and arguments on the wire.
    pub fn request(&self) -> (&'static str, Value) {
        match self {
            Self::EStop => ("estop", Value::Null),
            Self::TakeControl => ("take_control", Value::Null),
            Self::ReleaseControl => ("release_control", Value::Null),
            Self::Start(p) => ("start", serde_json::json!({ "procedure": p })),
            Self::Abort => ("abort", Value::Null),
            Self::Acknowledge => ("acknowledge", Value::Null),
        }
    }

    /// The question a y/n dialog asks first, for the actions that move
    /// the bogie or re-allow it to move; `None`: sent at once.
    pub fn confirmation(&self) -> Option<String> {
        match self {
            Self::Start(p) => Some(format!("Start {p}? The bogie will lift.")),
            Self::Abort => Some("Abort the run? The bogie lands (controlled landing).".into()),
            Self::Acknowledge => {
                Some("Acknowledge the e-stop latch? Starting a run becomes possible again.".into())
            }
            Self::EStop | Self::TakeControl | Self::ReleaseControl => None,
        }
    }
}

/// A dialog or overlay over the views.
#[derive(Debug, Clone, PartialEq)]
pub enum Overlay {
    None,
    Help,
    /// Choosing a procedure: the typed filter and the highlighted row.
    Chooser {
        filter: String,
        selected: usize,
    },
    Confirm(Action),
    /// Quitting while holding control of a run lands it.
    ConfirmQuit,
}

/// The screen's own state, kept across replay's rebuilds.
#[derive(Debug, Clone, PartialEq)]
pub struct Ui {
    pub overlay: Overlay,
    /// Index into [`CHART_WINDOWS_S`].
    pub window: usize,
}

impl Default for Ui {
    fn default() -> Self {
        Self {
            overlay: Overlay::None,
            window: 2,
        }
    }
}

impl Ui {
    pub fn window_s(&self) -> f64 {
        CHART_WINDOWS_S[self.window]
    }
}

/// Everything the views show.
#[derive(Debug, Clone, PartialEq)]
pub struct App {
    pub source: Source,
    pub limits: Limits,
    pub session: Session,
    /// The run's procedure, when known.
    pub procedure: Option<String>,
    pub running: bool,
    pub stage: Option<String>,
    pub stage_time_s: Option<f64>,
    /// The end of the last telemetry window (s since the run's start).
    pub time_s: Option<f64>,
    pub magnets: Vec<MagnetReading>,
    pub lateral_m: [Span; LATERALS],
    pub history: VecDeque<HistoryPoint>,
    pub stages: Vec<StageRow>,
    pub interlocks: InterlockState,
    pub health: LoopHealth,
    pub events: VecDeque<String>,
    /// The last finished run's outcome, one line.
    pub last_run: Option<String>,
    pub ui: Ui,
    pub estop: EStopSend,
    last_tick: Option<u64>,
    /// The last event's text and how often it came in a row (a flood of
    /// overrun warnings takes one line).
    repeat: Option<(String, u64)>,
}

fn default_stages() -> Vec<StageRow> {
    StageKind::STAGES
        .iter()
        .map(|s| StageRow {
            stage: s.name().to_string(),
            expected_s: None,
            timeout_s: None,
            state: StageState::Pending,
            entered_s: None,
        })
        .collect()
}

/// A run summary (`status`'s `last_run`, the log's `/maglevd/summary`) in
/// one line: the procedure, the outcome and the first fault.
pub fn run_outcome(summary: &Value) -> Option<String> {
    let last = summary.as_object()?;
    let name = last.get("procedure").and_then(Value::as_str).unwrap_or("?");
    let ok = last.get("succeeded").and_then(Value::as_bool) == Some(true);
    let first = last
        .get("first_fault")
        .and_then(Value::as_str)
        .filter(|f| *f != "none")
        .map_or(String::new(), |f| format!(", first fault {f}"));
    Some(format!(
        "{name}: {}{first}",
        if ok { "succeeded" } else { "failed" }
    ))
}

/// Nanoseconds as microseconds: `12.3 us`.
pub fn micros(ns: u64) -> String {
    format!("{:.1} us", ns as f64 * 1e-3)
}

impl App {
    pub fn new(source: Source, limits: Limits) -> Self {
        let magnets = vec![MagnetReading::default(); limits.places_m.len()];
        Self {
            source,
            limits,
            session: Session::default(),
            procedure: None,
            running: false,
            stage: None,
            stage_time_s: None,
            time_s: None,
            magnets,
            lateral_m: [Span::default(); LATERALS],
            history: VecDeque::with_capacity(HISTORY_WINDOWS),
            stages: default_stages(),
            interlocks: InterlockState::default(),
            health: LoopHealth::default(),
            events: VecDeque::with_capacity(EVENT_LINES),
            last_run: None,
            ui: Ui::default(),
            estop: EStopSend::default(),
            last_tick: None,
            repeat: None,
        }
    }

    /// A new run: its readings, charts, stages, interlocks and loop health
    /// start afresh (the event log goes on).
    fn new_run(&mut self) {
        self.running = true;
        self.stage = None;
        self.stage_time_s = None;
        self.time_s = None;
        self.magnets = vec![MagnetReading::default(); self.limits.places_m.len()];
        self.lateral_m = [Span::default(); LATERALS];
        self.history.clear();
        for row in &mut self.stages {
            row.state = StageState::Pending;
            row.entered_s = None;
        }
        self.interlocks = InterlockState::default();
        self.health = LoopHealth::default();
        self.last_tick = None;
    }

    /// Appends a line to the event log (bounded).
    pub fn log(&mut self, line: String) {
        self.repeat = None;
        if self.events.len() == EVENT_LINES {
            self.events.pop_front();
        }
        self.events.push_back(line);
    }

    /// The procedure's stage plan (`start`'s and `status`'s `stages`), and
    /// the hold's `max_gap_error_m` from it.
    pub fn set_plan(&mut self, stages: &Value) {
        let Some(list) = stages.as_array() else {
            return;
        };
        let rows: Vec<StageRow> = list
            .iter()
            .filter_map(|s| {
                let name = s["stage"].as_str()?.to_string();
                let old = self.stages.iter().find(|r| r.stage == name);
                Some(StageRow {
                    expected_s: s["expected_s"].as_f64(),
                    timeout_s: s["timeout_s"].as_f64(),
                    state: old.map_or(StageState::Pending, |r| r.state.clone()),
                    entered_s: old.and_then(|r| r.entered_s),
                    stage: name,
                })
            })
            .collect();
        if !rows.is_empty() {
            self.stages = rows;
        }
        if let Some(e) = list.iter().find_map(|s| s["max_gap_error_m"].as_f64()) {
            self.limits.max_gap_error_m = Some(e);
        }
    }

    /// A stream line: a telemetry window, an event, or the server's latch.
    pub fn apply_line(&mut self, v: &Value) {
        match v["stream"].as_str() {
            Some("telemetry") => self.apply_telemetry(v),
            Some("event") => self.apply_event(v),
            Some("latch") => self.apply_latch(v),
            _ => {}
        }
    }

    /// The latch as the server reports it (`latch` lines, `status`).
    fn apply_latch(&mut self, v: &Value) {
        self.session.estop_latched = v["estop_latched"].as_bool();
        self.session.latched_at_boot = v["latched_by"] == "boot";
    }

    /// The connection to the server came up (`true`) or went away: away,
    /// everything the server said about this session is unknown again.
    pub fn set_connected(&mut self, up: bool) {
        if let Source::Live { connected, .. } = &mut self.source {
            *connected = up;
        }
        if !up {
            let procedures = std::mem::take(&mut self.session.procedures);
            self.session = Session {
                procedures,
                ..Session::default()
            };
        }
    }

    /// Space: an e-stop to send, and to send again until confirmed.
    pub fn estop_pressed(&mut self) {
        self.estop.pending = true;
    }

    /// An e-stop attempt's outcome: the server's reply, or why it could
    /// not be reached (then the operator must press the hardware button).
    pub fn estop_result(&mut self, result: Result<Value, String>) {
        self.estop.attempts += 1;
        match result {
            Ok(v) if v["ok"] == Value::Bool(true) => {
                self.estop = EStopSend::default();
                self.apply_reply("estop", &v);
            }
            Ok(v) => self.estop_unconfirmed(v["error"].as_str().unwrap_or("refused").to_string()),
            Err(e) => self.estop_unconfirmed(e),
        }
    }

    fn estop_unconfirmed(&mut self, why: String) {
        if self.estop.failure.is_none() {
            self.log(format!(
                "! E-STOP NOT CONFIRMED ({why}): PRESS THE HARDWARE E-STOP; retrying"
            ));
        }
        self.estop.failure = Some(why);
    }

    fn apply_telemetry(&mut self, v: &Value) {
        let tick = v["tick"].as_u64().unwrap_or(0);
        if self.last_tick.is_some_and(|t| tick < t) || !self.running {
            // Windows restart with each run.
            self.new_run();
        }
        self.last_tick = Some(tick);
        self.stage = v["stage"].as_str().map(str::to_string);
        self.stage_time_s = v["stage_time_s"].as_f64();
        let t = v["end_time_s"].as_f64().or(v["time_s"].as_f64());
        self.time_s = t;
        for (i, m) in self.magnets.iter_mut().enumerate() {
            m.gap_m = Span::of(&v["gap_m"], i);
            m.current_a = Span::of(&v["current_a"], i);
            m.flux_density_t = Span::of(&v["flux_density_t"], i);
            m.setpoint_gap_m = v["setpoint_gap_m"][i].as_f64();
            m.valid = v["magnet_valid"][i].as_bool();
        }
        for (i, l) in self.lateral_m.iter_mut().enumerate() {
            *l = Span::of(&v["lateral_m"], i);
        }
        let il = &mut self.interlocks;
        il.reaction = v["reaction"].as_str().unwrap_or("none").to_string();
        il.first_fault = v["first_fault"].as_str().unwrap_or("none").to_string();
        il.active_faults = v["active_faults"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|f| f.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        il.amplifier_enable = v["amplifier_enable"].as_bool();
        let h = &mut self.health;
        h.windows += 1;
        let ticks = v["ticks"].as_u64().unwrap_or(0);
        if let (Some(t0), Some(t1)) = (v["time_s"].as_f64(), v["end_time_s"].as_f64()) {
            if ticks > 1 && t1 > t0 {
                h.period_ns = Some(((t1 - t0) / (ticks - 1) as f64 * 1e9).round() as u64);
            }
        }
        h.tap_dropped = v["tap_dropped"].as_u64().unwrap_or(h.tap_dropped);
        let lp = &v["loop"];
        h.compute_ns_max = lp["compute_ns_max"].as_u64();
        h.wake_latency_ns_max = lp["wake_latency_ns_max"].as_u64();
        h.run_compute_ns_max = h.run_compute_ns_max.max(h.compute_ns_max.unwrap_or(0));
        h.run_wake_latency_ns_max = h
            .run_wake_latency_ns_max
            .max(h.wake_latency_ns_max.unwrap_or(0));
        h.overruns = lp["overruns"].as_u64().unwrap_or(h.overruns);
        h.dropped_samples = lp["dropped_samples"].as_u64().unwrap_or(h.dropped_samples);
        if let Some(t) = t {
            if self.history.len() == HISTORY_WINDOWS {
                self.history.pop_front();
            }
            let spans = |key: &str, n: usize| -> Vec<Span> {
                (0..n).map(|i| Span::of(&v[key], i)).collect()
            };
            let mut point = HistoryPoint {
                time_s: t,
                gap_m: [Span::default(); MAGNETS],
                lateral_m: [Span::default(); LATERALS],
                current_a: [Span::default(); MAGNETS],
            };
            point.gap_m.copy_from_slice(&spans("gap_m", MAGNETS));
            point
                .lateral_m
                .copy_from_slice(&spans("lateral_m", LATERALS));
            point
                .current_a
                .copy_from_slice(&spans("current_a", MAGNETS));
            self.history.push_back(point);
        }
    }

    fn row(&mut self, stage: &str) -> Option<&mut StageRow> {
        self.stages.iter_mut().find(|r| r.stage == stage)
    }

    fn apply_event(&mut self, v: &Value) {
        let time_s = v["time_s"].as_f64().unwrap_or(0.0);
        let kind = v["event"].as_str().unwrap_or("?");
        let stage = v["stage"].as_str().unwrap_or("").to_string();
        if kind == "stage_entered" && stage == StageKind::Preflight.name() && v["tick"] == 0 {
            self.new_run();
        }
        let text = match kind {
            "stage_entered" => {
                let landing = v["controlled_landing"].as_bool().unwrap_or(false);
                if let Some(r) = self.row(&stage) {
                    r.state = StageState::Running {
                        controlled_landing: landing,
                    };
                    r.entered_s = Some(time_s);
                }
                self.stage = Some(stage.clone());
                let how = if landing { " (controlled landing)" } else { "" };
                format!("stage {stage} entered{how}")
            }
            "stage_completed" => {
                if let Some(r) = self.row(&stage) {
                    let took_s = time_s - r.entered_s.unwrap_or(time_s);
                    r.state = StageState::Completed { took_s };
                }
                format!("stage {stage} completed")
            }
            "stage_failed" => {
                let reason = v["reason"].as_str().unwrap_or("?");
                let cond = v["condition"].as_str().unwrap_or("none");
                let why = if cond == "none" {
                    reason.to_string()
                } else {
                    format!("{reason}: {cond}")
                };
                if let Some(r) = self.row(&stage) {
                    r.state = StageState::Failed { why: why.clone() };
                }
                format!("stage {stage} FAILED ({why})")
            }
            "fault" => {
                let fault = v["fault"].as_str().unwrap_or("?").to_string();
                let reaction = v["reaction"].as_str().unwrap_or("?");
                let magnet = v["magnet"].as_u64().unwrap_or(0);
                let value = v["value"].as_f64();
                let at = if magnet > 0 {
                    format!(" magnet {magnet}")
                } else {
                    String::new()
                };
                let val = value.map_or(String::new(), |x| format!(" value {x:.6}"));
                if magnet > 0 {
                    if let Some(m) = self.magnets.get_mut(magnet as usize - 1) {
                        m.fault = Some(fault.clone());
                    }
                }
                let latched_first = self.interlocks.first_fault_detail.is_none()
                    && (reaction == "land" || reaction == "safe_off");
                if latched_first {
                    self.interlocks.first_fault = fault.clone();
                    self.interlocks.first_fault_detail = Some(format!("at {time_s:.3} s{at}{val}"));
                }
                format!("fault {fault} -> {reaction}{at}{val}")
            }
            "reaction" => format!("reaction {}", v["reaction"].as_str().unwrap_or("?")),
            "finished" => {
                self.running = false;
                let ok = v["succeeded"].as_bool().unwrap_or(false);
                format!("finished: {}", if ok { "succeeded" } else { "FAILED" })
            }
            other => other.replace('_', " "),
        };
        match &mut self.repeat {
            Some((last, n)) if *last == text && !self.events.is_empty() => {
                *n += 1;
                let line = format!("{time_s:8.3} s  {text} (x{n})");
                if let Some(l) = self.events.back_mut() {
                    *l = line;
                }
            }
            _ => {
                self.log(format!("{time_s:8.3} s  {text}"));
                self.repeat = Some((text, 1));
            }
        }
    }

    /// A reply to a request of ours (`kind` is the request's name).
    pub fn apply_reply(&mut self, kind: &str, v: &Value) {
        if v["ok"] != Value::Bool(true) {
            let e = v["error"].as_str().unwrap_or("refused");
            self.log(format!("! {kind}: {e}"));
            return;
        }
        match kind {
            "status" => self.apply_status(v),
            "procedures" => {
                self.session.procedures = v["procedures"]
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter_map(|p| {
                                Some((
                                    p["name"].as_str()?.to_string(),
                                    p["description"].as_str().unwrap_or("").to_string(),
                                ))
                            })
                            .collect()
                    })
                    .unwrap_or_default();
            }
            "take_control" | "release_control" => {
                self.session.you_control = v["you_control"].as_bool().unwrap_or(false);
                self.log(format!("> {kind}: ok"));
            }
            "start" => {
                self.procedure = v["started"].as_str().map(str::to_string);
                self.set_plan(&v["stages"]);
                self.log(format!(
                    "> started {}",
                    self.procedure.as_deref().unwrap_or("?")
                ));
            }
            "estop" => {
                self.session.estop_latched = Some(true);
                self.session.latched_at_boot = false;
                let stopped = v["run_stopped"].as_bool().unwrap_or(false);
                self.log(format!(
                    "> E-STOP sent{}",
                    if stopped {
                        ": run stopped"
                    } else {
                        " (no run)"
                    }
                ));
            }
            "acknowledge" => {
                self.session.estop_latched = Some(false);
                self.session.latched_at_boot = false;
                self.log("> acknowledged".into());
            }
            "abort" => self.log("> abort: landing".into()),
            _ => {}
        }
    }

    fn apply_status(&mut self, v: &Value) {
        let s = &mut self.session;
        s.you = v["you"]["id"].as_u64();
        s.you_control = v["you_control"].as_bool().unwrap_or(false);
        s.controller = match &v["controller"] {
            Value::Null => None,
            c if c["id"].as_u64() == s.you => Some("you".into()),
            c if c["tcp"] == Value::Bool(true) => Some(format!("client {} (TCP)", c["id"])),
            c => Some(match c["user"].as_str() {
                Some(u) => format!("client {} ({u}, uid {})", c["id"], c["uid"]),
                None => format!("client {} (uid {})", c["id"], c["uid"]),
            }),
        };
        s.clients = v["clients"].as_u64().unwrap_or(0) as usize;
        self.apply_latch(v);
        match &v["run"] {
            Value::Null => {}
            run => {
                self.procedure = run["procedure"].as_str().map(str::to_string);
                self.set_plan(&run["stages"]);
            }
        }
        if let Some(line) = run_outcome(&v["last_run"]) {
            self.last_run = Some(line);
        }
        // Between runs the finished run's latch stands: a run stopped at
        // once (an e-stop) may end before a telemetry window shows it.
        let latched = v["last_run"]["first_fault"]
            .as_str()
            .filter(|f| *f != "none");
        if let (false, Some(f)) = (self.running, latched) {
            self.interlocks.first_fault = f.to_string();
        }
    }

    /// The worst level of a magnet's gap in the last window: outside the
    /// safe band is an alarm; off its setpoint by more than the hold's
    /// `max_gap_error_m` is an alarm in the hold, by more than half of it a
    /// warning.
    pub fn gap_level(&self, i: usize) -> Level {
        let m = &self.magnets[i];
        let l = &self.limits;
        let (Some(lo), Some(hi)) = (m.gap_m.min, m.gap_m.max) else {
            return Level::Unknown;
        };
        if lo < l.min_safe_gap_m || hi > l.max_safe_gap_m {
            return Level::Alarm;
        }
        let in_hold = self.stage.as_deref() == Some(StageKind::Hold.name());
        match (m.setpoint_gap_m, l.max_gap_error_m) {
            (Some(sp), Some(max_err)) if in_hold => {
                let err = (lo - sp).abs().max((hi - sp).abs());
                if err > max_err {
                    Level::Alarm
                } else if err > 0.5 * max_err {
                    Level::Warn
                } else {
                    Level::Ok
                }
            }
            _ => Level::Ok,
        }
    }

    /// Current against the coil's continuous rating (warn) and peak (alarm).
    pub fn current_level(&self, i: usize) -> Level {
        let Some(hi) = self.magnets[i].current_a.max else {
            return Level::Unknown;
        };
        let lo = self.magnets[i].current_a.min.unwrap_or(hi);
        let peak = hi.abs().max(lo.abs());
        if peak >= self.limits.peak_current_a {
            Level::Alarm
        } else if peak >= self.limits.continuous_current_a {
            Level::Warn
        } else {
            Level::Ok
        }
    }

    /// Flux density against saturation (alarm) and 80 % of it (warn).
    pub fn flux_level(&self, i: usize) -> Level {
        let Some(hi) = self.magnets[i].flux_density_t.max else {
            return Level::Unknown;
        };
        let lo = self.magnets[i].flux_density_t.min.unwrap_or(hi);
        let peak = hi.abs().max(lo.abs());
        let sat = self.limits.saturation_flux_density_t;
        if peak >= sat {
            Level::Alarm
        } else if peak >= 0.8 * sat {
            Level::Warn
        } else {
            Level::Ok
        }
    }

    /// Health: an invalid sensor or a fault reported for the magnet.
    pub fn health_level(&self, i: usize) -> Level {
        let m = &self.magnets[i];
        match (m.valid, &m.fault) {
            (Some(false), _) | (_, Some(_)) => Level::Alarm,
            (Some(true), None) => Level::Ok,
            (None, None) => Level::Unknown,
        }
    }

    /// The worst of a magnet's levels.
    pub fn magnet_level(&self, i: usize) -> Level {
        self.gap_level(i)
            .max(self.current_level(i))
            .max(self.flux_level(i))
            .max(self.health_level(i))
    }
}
