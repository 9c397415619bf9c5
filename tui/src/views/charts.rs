//! Strip charts over the selected window (`w`): gaps, lateral displacement
//! and currents. Each telemetry window is drawn as its min and its max, so
//! a one-tick spike the server kept shows as a spike here too.

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Chart, Dataset, GraphType};
use ratatui::Frame;

use crate::app::{App, HistoryPoint, Span as MinMax};
use crate::views::panel;

/// One color per magnet (and per laser), in order.
pub const SERIES_COLORS: [Color; 6] = [
    Color::LightRed,
    Color::LightGreen,
    Color::LightYellow,
    Color::LightBlue,
    Color::LightMagenta,
    Color::LightCyan,
];

/// The points of series `k`: (time before the newest window (s, <= 0),
/// value x `scale`), each window's min then max.
fn series(app: &App, pick: impl Fn(&HistoryPoint) -> MinMax, scale: f64) -> Vec<(f64, f64)> {
    let Some(newest) = app.history.back().map(|p| p.time_s) else {
        return Vec::new();
    };
    let window = app.ui.window_s();
    app.history
        .iter()
        .filter(|p| p.time_s >= newest - window)
        .flat_map(|p| {
            let s = pick(p);
            let t = p.time_s - newest;
            [s.min, s.max]
                .into_iter()
                .flatten()
                .map(move |v| (t, v * scale))
        })
        .collect()
}

/// Bounds around every point, at least `min_span` wide, padded by 10 %.
fn bounds(all: &[Vec<(f64, f64)>], min_span: f64, center: f64) -> [f64; 2] {
    let (lo, hi) = all
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
    let (lo, hi) = if lo.is_finite() {
        (lo, hi)
    } else {
        (center, center)
    };
    let span = (hi - lo).max(min_span);
    let mid = 0.5 * (hi + lo);
    [mid - 0.55 * span, mid + 0.55 * span]
}

fn chart(f: &mut Frame, area: Rect, app: &App, title: &str, data: &[Vec<(f64, f64)>], y: [f64; 2]) {
    let mut spans = vec![Span::raw(format!("{title} ({:.0} s) ", app.ui.window_s()))];
    for (k, _) in data.iter().enumerate() {
        spans.push(Span::styled(
            format!("{} ", k + 1),
            Style::default().fg(SERIES_COLORS[k % SERIES_COLORS.len()]),
        ));
    }
    let datasets: Vec<Dataset> = data
        .iter()
        .enumerate()
        .map(|(k, d)| {
            Dataset::default()
                .marker(Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(SERIES_COLORS[k % SERIES_COLORS.len()]))
                .data(d)
        })
        .collect();
    let window = app.ui.window_s();
    let label = |v: f64| Span::raw(format!("{v:.2}"));
    let c = Chart::new(datasets)
        .block(panel("").title(Line::from(spans)))
        .x_axis(
            Axis::default()
                .bounds([-window, 0.0])
                .labels([format!("-{window:.0}s"), "now".to_string()]),
        )
        .y_axis(Axis::default().bounds(y).labels([label(y[0]), label(y[1])]))
        .legend_position(None);
    f.render_widget(c, area);
}

/// The gaps (mm), their range kept at least 1 mm around nominal.
pub fn render_gaps(f: &mut Frame, area: Rect, app: &App) {
    let data: Vec<Vec<(f64, f64)>> = (0..app.magnets.len())
        .map(|i| series(app, |p| p.gap_m[i], 1e3))
        .collect();
    let y = bounds(&data, 1.0, app.limits.nominal_gap_m * 1e3);
    chart(f, area, app, "Gaps mm", &data, y);
}

/// The two lasers' lateral displacement (mm).
pub fn render_lateral(f: &mut Frame, area: Rect, app: &App) {
    let data: Vec<Vec<(f64, f64)>> = (0..app.lateral_m.len())
        .map(|k| series(app, |p| p.lateral_m[k], 1e3))
        .collect();
    let y = bounds(&data, 0.2, 0.0);
    chart(f, area, app, "Lateral mm", &data, y);
}

/// The coil currents (A).
pub fn render_currents(f: &mut Frame, area: Rect, app: &App) {
    let data: Vec<Vec<(f64, f64)>> = (0..app.magnets.len())
        .map(|i| series(app, |p| p.current_a[i], 1.0))
        .collect();
    let y = bounds(&data, 2.0, 0.0);
    chart(f, area, app, "Currents A", &data, y);
}

/// The three charts stacked.
pub fn render_all(f: &mut Frame, area: Rect, app: &App) {
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Ratio(1, 3); 3])
        .split(area);
    render_gaps(f, parts[0], app);
    render_lateral(f, parts[1], app);
    render_currents(f, parts[2], app);
}
