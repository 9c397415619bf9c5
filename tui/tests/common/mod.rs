//! Shared by the tui's tests: a deterministic screen state built from the
//! server's own line formats, and checked-in text snapshots.

#![allow(dead_code)]

use std::path::PathBuf;

use maglev_calibration::BogieParams;
use maglev_tui::app::{App, Limits, Source};
use maglevd::api::telemetry::stage_plan;
use maglevd::procedure::{procedures_dir, ProcedureFile};
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::style::Color;
use ratatui::{Frame, Terminal};
use serde_json::{json, Value};

pub fn limits() -> Limits {
    Limits::from_params(&BogieParams::odu_bogie().expect("the shipped parameter file"))
}

pub fn plan(procedure: &str) -> Value {
    let path = procedures_dir().join(format!("{procedure}.toml"));
    let text = std::fs::read_to_string(&path).expect("procedure file");
    let p: ProcedureFile = toml::from_str(&text).expect("valid procedure");
    stage_plan(&p)
}

/// A telemetry window as `maglevd serve` streams it, 20 ms long, with every
/// magnet at `gap_m(i)` +- 20 um and a current that follows it.
pub fn window(tick: u64, stage: &str, stage_time_s: f64, gap_m: impl Fn(usize) -> f64) -> Value {
    let t = tick as f64 * 1e-4;
    let gaps: Vec<f64> = (0..6).map(&gap_m).collect();
    let span = |v: &[f64], d: f64| {
        json!({"min": v.iter().map(|x| x - d).collect::<Vec<_>>(),
                                          "max": v.iter().map(|x| x + d).collect::<Vec<_>>()})
    };
    let currents: Vec<f64> = gaps.iter().map(|g| 12.33 * g / 0.010).collect();
    let flux: Vec<f64> = gaps.iter().map(|_| 0.52).collect();
    json!({
        "v": 1, "stream": "telemetry", "tick": tick, "ticks": 200, "time_s": t,
        "end_time_s": t + 199e-4, "stage": stage, "stage_first": stage,
        "stage_time_s": stage_time_s,
        "gap_m": span(&gaps, 20e-6), "current_a": span(&currents, 0.1),
        "flux_density_t": span(&flux, 0.005),
        "lateral_m": span(&[1.0e-4 * (t * 2.0).sin(), -0.5e-4], 5e-6),
        "setpoint_gap_m": vec![0.010; 6], "magnet_valid": vec![true; 6], "lateral_valid": vec![true; 2],
        "reaction": "none", "first_fault": "none", "active_faults": [],
        "amplifier_enable": true, "tap_dropped": 0,
        "loop": {"compute_ns_max": 14_200 + tick % 1000, "wake_latency_ns_max": 38_000,
                 "overruns": 0, "dropped_samples": 0, "dropped_events": 0},
    })
}

pub fn event(tick: u64, body: Value) -> Value {
    let mut v = json!({"v": 1, "stream": "event", "tick": tick, "time_s": tick as f64 * 1e-4});
    for (k, x) in body.as_object().expect("object") {
        v[k] = x.clone();
    }
    v
}

fn stage_event(tick: u64, kind: &str, stage: &str) -> Value {
    event(
        tick,
        json!({"event": kind, "stage": stage, "controlled_landing": false}),
    )
}

/// A live operator's screen during a six-decentralized hold in which
/// magnet 3 closed below `gap.min_safe_m` and tripped a landing.
pub fn live_app() -> App {
    let mut app = App::new(
        Source::Live {
            address: "unix:/run/maglevd.sock".into(),
            connected: true,
        },
        limits(),
    );
    let me = json!({"id": 3, "uid": 1000, "gid": 1000, "pid": 4242});
    app.apply_reply(
        "status",
        &json!({"v": 1, "ok": true, "you": me, "you_control": true,
                "controller": {"id": 3, "uid": 1000, "user": "ada"},
                "clients": 2, "run": null, "runs": 0, "last_run": null,
                "estop_latched": false, "latched_by": null}),
    );
    app.apply_reply(
        "procedures",
        &json!({"v": 1, "ok": true, "procedures": [
            {"name": "four-centralized", "description": "Lift, hold 4 s, land: four magnets"},
            {"name": "six-decentralized", "description": "Lift, hold 4 s, land: six magnets"},
            {"name": "six-decentralized-flux", "description": "The same with flux feedback"},
            {"name": "wind-gust-six-decentralized", "description": "Sec. 3.5.3"}]}),
    );
    app.apply_reply(
        "start",
        &json!({"v": 1, "ok": true, "started": "six-decentralized", "stages": plan("six-decentralized")}),
    );
    app.apply_line(&stage_event(0, "stage_entered", "preflight"));
    app.apply_line(&stage_event(500, "stage_completed", "preflight"));
    app.apply_line(&stage_event(500, "stage_entered", "arm"));
    app.apply_line(&stage_event(1500, "stage_completed", "arm"));
    app.apply_line(&stage_event(1500, "stage_entered", "lift"));
    for k in 0..110u64 {
        let tick = 1500 + k * 200;
        let s = (tick - 1500) as f64 * 1e-4;
        let g = 0.019 - 0.009 * (s / 2.2).min(1.0);
        app.apply_line(&window(tick, "lift", s, |i| g + i as f64 * 2e-5));
    }
    app.apply_line(&stage_event(23_500, "stage_completed", "lift"));
    app.apply_line(&stage_event(23_500, "stage_entered", "hold"));
    for k in 0..100u64 {
        let tick = 23_500 + k * 200;
        let s = (tick - 23_500) as f64 * 1e-4;
        app.apply_line(&window(tick, "hold", s, |i| {
            0.010 + 1e-4 * (s * 6.0 + i as f64).sin() - if i == 2 { 3e-4 * s } else { 0.0 }
        }));
    }
    // Magnet 3 closes below min_safe: the loop trips a landing.
    let mut w = window(
        43_500,
        "hold",
        2.0,
        |i| if i == 2 { 0.0035 } else { 0.0101 },
    );
    w["first_fault"] = json!("gap_below_min_safe");
    w["reaction"] = json!("land");
    w["active_faults"] = json!(["gap_below_min_safe"]);
    app.apply_line(&event(
        43_510,
        json!({"event": "fault", "fault": "gap_below_min_safe", "reaction": "land",
               "magnet": 3, "value": 0.0035}),
    ));
    app.apply_line(&event(
        43_510,
        json!({"event": "reaction", "reaction": "land"}),
    ));
    app.apply_line(&w);
    app
}

pub fn snapshot_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/snapshots")
}

/// The buffer as text, one line per row, trailing blanks trimmed.
pub fn text(b: &Buffer) -> String {
    let mut out = String::new();
    for y in 0..b.area.height {
        let mut line = String::new();
        for x in 0..b.area.width {
            line.push_str(b[(x, y)].symbol());
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// Renders `draw` at `w` x `h` into a test backend.
pub fn render(w: u16, h: u16, draw: impl FnOnce(&mut Frame)) -> Buffer {
    let mut t = Terminal::new(TestBackend::new(w, h)).expect("test terminal");
    t.draw(draw).expect("draw");
    t.backend().buffer().clone()
}

/// Compares `b` with `tests/snapshots/NAME.txt`; `UPDATE_SNAPSHOTS=1`
/// rewrites the file instead. A mismatch fails with the differing lines.
pub fn check_snapshot(name: &str, b: &Buffer) {
    let got = text(b);
    let path = snapshot_dir().join(format!("{name}.txt"));
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some_and(|v| v == "1") {
        std::fs::create_dir_all(snapshot_dir()).expect("snapshot dir");
        std::fs::write(&path, &got).expect("write snapshot");
        return;
    }
    let want = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (run with UPDATE_SNAPSHOTS=1 to create it); rendered:\n{got}",
            path.display()
        )
    });
    if want == got {
        return;
    }
    let mut diff = String::new();
    let (w, g): (Vec<&str>, Vec<&str>) = (want.lines().collect(), got.lines().collect());
    for i in 0..w.len().max(g.len()) {
        let (a, b) = (
            w.get(i).copied().unwrap_or(""),
            g.get(i).copied().unwrap_or(""),
        );
        if a != b {
            diff.push_str(&format!(
                "line {:>3} want |{a}\n         got  |{b}\n",
                i + 1
            ));
        }
    }
    panic!(
        "{} differs (UPDATE_SNAPSHOTS=1 accepts the new rendering):\n{diff}",
        path.display()
    );
}

/// Where `needle` starts in the buffer, if it is on one row.
pub fn find(b: &Buffer, needle: &str) -> Option<(u16, u16)> {
    let t = text(b);
    for (y, line) in t.lines().enumerate() {
        // Cells are one column each here (ASCII needles).
        let chars: Vec<char> = line.chars().collect();
        let n: Vec<char> = needle.chars().collect();
        if let Some(x) = chars.windows(n.len()).position(|w| w == n.as_slice()) {
            return Some((x as u16, y as u16));
        }
    }
    None
}

/// The foreground color of the cell where `needle` starts.
pub fn fg_at(b: &Buffer, needle: &str) -> Color {
    let (x, y) =
        find(b, needle).unwrap_or_else(|| panic!("`{needle}` not on screen:\n{}", text(b)));
    b[(x, y)].fg
}
