//! Loop health: the tick's compute time and wake-up latency (the last
//! window's maximum and the run's), overruns and dropped samples, against
//! the control period.

use ratatui::layout::Rect;
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use ratatui::Frame;

use crate::app::{micros, App, Level};
use crate::views::{level_style, panel};

/// Compute time or latency against the control period: over half is a
/// warning, over all of it an overrun.
fn time_level(ns: Option<u64>, period_ns: Option<u64>) -> Level {
    match (ns, period_ns) {
        (None, _) => Level::Unknown,
        (Some(n), Some(p)) if n > p => Level::Alarm,
        (Some(n), Some(p)) if n > p / 2 => Level::Warn,
        (Some(_), _) => Level::Ok,
    }
}

fn count_level(n: u64) -> Level {
    if n == 0 {
        Level::Ok
    } else {
        Level::Warn
    }
}

fn opt_micros(ns: Option<u64>) -> String {
    ns.map_or("--".into(), micros)
}

fn label(s: &str) -> Span<'static> {
    Span::raw(format!("{s:<13}"))
}

/// A time against the control period: green, yellow past half of it, red past it.
fn time_line(name: &'static str, ns: Option<u64>, period_ns: Option<u64>) -> Line<'static> {
    Line::from(vec![
        label(name),
        Span::styled(opt_micros(ns), level_style(time_level(ns, period_ns))),
    ])
}

/// A count that should stay zero: green at zero, colored above.
fn count_line(name: &'static str, n: u64) -> Line<'static> {
    Line::from(vec![
        label(name),
        Span::styled(n.to_string(), level_style(count_level(n))),
    ])
}

pub fn render(f: &mut Frame, area: Rect, app: &App) {
    let h = &app.health;
    let p = h.period_ns;
    let title = format!("Loop (period {})", opt_micros(p));
    let lines = vec![
        time_line("compute max", h.compute_ns_max, p),
        time_line("  run max", Some(h.run_compute_ns_max), p),
        time_line("wake-up max", h.wake_latency_ns_max, p),
        time_line("  run max", Some(h.run_wake_latency_ns_max), p),
        count_line("overruns", h.overruns),
        count_line("dropped", h.dropped_samples),
        count_line("tap dropped", h.tap_dropped),
        Line::from(vec![label("windows"), Span::raw(h.windows.to_string())]),
    ];
    f.render_widget(Paragraph::new(lines).block(panel(&title)), area);
}

/// One line for the compact layout.
pub fn render_line(f: &mut Frame, area: Rect, app: &App) {
    let h = &app.health;
    let p = h.period_ns;
    let line = Line::from(vec![
        Span::raw("loop: compute "),
        Span::styled(
            opt_micros(h.compute_ns_max),
            level_style(time_level(h.compute_ns_max, p)),
        ),
        Span::raw(" wake "),
        Span::styled(
            opt_micros(h.wake_latency_ns_max),
            level_style(time_level(h.wake_latency_ns_max, p)),
        ),
        Span::raw(" overruns "),
        Span::styled(h.overruns.to_string(), level_style(count_level(h.overruns))),
        Span::raw(" dropped "),
        Span::styled(
            (h.dropped_samples + h.tap_dropped).to_string(),
            level_style(count_level(h.dropped_samples + h.tap_dropped)),
        ),
    ]);
    f.render_widget(Paragraph::new(line), area);
}
