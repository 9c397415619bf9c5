//! Replay: an MCAP log of a run (finalized, or cut short by a crash or a
//! full disk: read up to its last whole chunk), turned into the same stream lines the
//! server sends (telemetry windows folded by the server's own
//! `Decimator`, the stage and event channels' JSON as they are), so the
//! views show a log as they show a live run. The bogie's parameters and
//! the procedure come from the log's attachments.

use std::path::Path;

use maglev_calibration::BogieParams;
use maglevd::api::telemetry::{stage_plan, Decimator};
use maglevd::logger::{EVENTS_TOPIC, SAMPLE_TOPIC, STAGE_TOPIC, SUMMARY_TOPIC};
use maglevd::logread::Log;
use maglevd::procedure::ProcedureFile;
use serde_json::{json, Value};

use crate::app::{run_outcome, App, Limits, Source};
use maglevd::sample::decode_cdr;

/// The rate the log's samples are folded at, as the console subscribes live.
pub const REPLAY_RATE_HZ: f64 = 50.0;

/// A loaded log.
#[derive(Debug, Clone)]
pub struct Replay {
    pub file: String,
    pub limits: Limits,
    pub procedure: Option<String>,
    plan: Option<Value>,
    /// (time (s), stream line) in log order.
    lines: Vec<(f64, Value)>,
    /// The last sample's time (s).
    pub end_s: f64,
    /// The log's run summary.
    pub summary: Option<Value>,
}

/// The attachment of `role` (named `role:path`) as text, with its path.
fn attachment_text(log: &Log, role: &str, file: &str) -> Result<Option<(String, String)>, String> {
    for (name, data) in log.attachments() {
        let Some((r, path)) = name.split_once(':') else {
            continue;
        };
        if r == role {
            let text = String::from_utf8(data)
                .map_err(|_| format!("{file}: attachment {name} is not UTF-8"))?;
            return Ok(Some((path.to_string(), text)));
        }
    }
    Ok(None)
}

impl Replay {
    /// Reads the log at `path`.
    pub fn open(path: &Path) -> Result<Self, String> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| format!("cannot read {file}: {e}"))?;
        // Finalized or cut short (kill -9, power loss, full disk): up to its last whole chunk.
        let log = Log::new(&bytes).map_err(|e| format!("{file}: {e}"))?;
        let params = match attachment_text(&log, "params", &file)? {
            Some((origin, text)) => BogieParams::from_toml_str(&text, Path::new(&origin))
                .map_err(|e| format!("{file}: the attached parameter file: {e}"))?,
            None => {
                return Err(format!(
                    "{file}: no `params` attachment (not a maglevd log?)"
                ))
            }
        };
        let limits = Limits::from_params(&params);
        let mut plan = None;
        let mut procedure = None;
        if let Some((origin, text)) = attachment_text(&log, "procedure", &file)? {
            let p: ProcedureFile = toml::from_str(&text)
                .map_err(|e| format!("{file}: the attached procedure {origin}: {e}"))?;
            plan = Some(stage_plan(&p));
            procedure = Path::new(&origin)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned());
        }
        let mut samples = Vec::new();
        let mut events: Vec<(u64, Value)> = Vec::new();
        let mut summary = None;
        let mut bad = None;
        log.for_each_message(|m| {
            if bad.is_some() {
                return;
            }
            match m.topic {
                SAMPLE_TOPIC => match decode_cdr(m.data) {
                    Ok(s) => samples.push(s),
                    Err(e) => bad = Some(format!("{file}: {SAMPLE_TOPIC} #{}: {e}", m.sequence)),
                },
                STAGE_TOPIC | EVENTS_TOPIC => match serde_json::from_slice::<Value>(m.data) {
                    Ok(mut v) => {
                        v["stream"] = json!("event");
                        events.push((v["tick"].as_u64().unwrap_or(0), v));
                    }
                    Err(e) => bad = Some(format!("{file}: {} #{}: {e}", m.topic, m.sequence)),
                },
                SUMMARY_TOPIC => summary = serde_json::from_slice(m.data).ok(),
                _ => {}
            }
        });
        if let Some(e) = bad {
            return Err(e);
        }
        let Some(last) = samples.last() else {
            return Err(format!("{file}: no {SAMPLE_TOPIC} messages"));
        };
        let end_s = last.time_s;
        let loop_rate_hz = if last.time_s > 0.0 {
            last.tick as f64 / last.time_s
        } else {
            1.0
        };
        // Samples and events merged as the server streams them: the events
        // of a tick after its sample.
        let mut d = Decimator::new(loop_rate_hz, REPLAY_RATE_HZ);
        let mut lines = Vec::with_capacity(samples.len() / 100 + events.len());
        let mut ev = events.into_iter().peekable();
        for s in &samples {
            if let Some(mut w) = d.push(s, 0) {
                w["v"] = json!(1);
                lines.push((s.time_s, w));
            }
            while let Some((_, e)) = ev.next_if(|(tick, _)| *tick <= s.tick) {
                lines.push((s.time_s, e));
            }
        }
        lines.extend(ev.map(|(_, e)| (end_s, e)));
        Ok(Self {
            file,
            limits,
            procedure,
            plan,
            lines,
            end_s,
            summary,
        })
    }

    /// The screen at `time_s` into the run (clamped to the log): every
    /// line up to then applied to a fresh state.
    pub fn state_at(&self, time_s: f64) -> App {
        let t = time_s.clamp(0.0, self.end_s);
        let mut app = App::new(
            Source::Replay {
                file: self.file.clone(),
                time_s: t,
                end_s: self.end_s,
            },
            self.limits.clone(),
        );
        app.procedure = self.procedure.clone();
        if let Some(p) = &self.plan {
            app.set_plan(p);
        }
        for (_, line) in self.lines.iter().take_while(|(at, _)| *at <= t) {
            app.apply_line(line);
        }
        if t >= self.end_s {
            app.last_run = self.summary.as_ref().and_then(run_outcome);
        }
        app
    }
}
