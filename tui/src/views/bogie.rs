//! The bogie seen from above, front at the top, left rail on the left: each
//! magnet in its place (rows by x, columns by the side of y) with its gap,
//! current, flux density and health, each colored against its limits; the
//! lateral lasers' readings at their stations.

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use ratatui::Frame;

use crate::app::{App, Level};
use crate::views::{level_style, panel};

/// `Some(0.01)` as `10.00 mm`, `None` as `--`.
pub fn mm(v: Option<f64>) -> String {
    v.map_or("--".into(), |x| format!("{:.2} mm", x * 1e3))
}

fn amps(v: Option<f64>) -> String {
    v.map_or("--".into(), |x| format!("{x:.1} A"))
}

fn tesla(v: Option<f64>) -> String {
    v.map_or("--".into(), |x| format!("{x:.2} T"))
}

/// A magnet's row (0 = front) and column (0 = left) from its place.
pub fn grid_place(places_m: &[(f64, f64)], i: usize) -> (usize, usize) {
    let mut xs: Vec<f64> = places_m.iter().map(|p| p.0).collect();
    xs.sort_by(|a, b| b.total_cmp(a));
    xs.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    let (x, y) = places_m[i];
    let row = xs.iter().position(|r| (r - x).abs() < 1e-6).unwrap_or(0);
    (row, usize::from(y < 0.0))
}

fn health_text(app: &App, i: usize) -> String {
    let m = &app.magnets[i];
    match (&m.fault, m.valid) {
        (Some(f), _) => f.clone(),
        (None, Some(false)) => "INVALID".into(),
        (None, Some(true)) => "ok".into(),
        (None, None) => "no data".into(),
    }
}

/// The lines of one magnet's cell, most important first.
fn cell_lines(app: &App, i: usize) -> Vec<Line<'static>> {
    let m = &app.magnets[i];
    let title = Style::default().add_modifier(Modifier::BOLD);
    vec![
        Line::from(vec![
            Span::styled(
                format!("M{} ", i + 1),
                level_style(app.magnet_level(i)).patch(title),
            ),
            Span::styled(health_text(app, i), level_style(app.health_level(i))),
        ]),
        Line::from(Span::styled(
            format!("gap {}", mm(m.gap_m.mid())),
            level_style(app.gap_level(i)),
        )),
        Line::from(vec![
            Span::styled(
                format!("I {}", amps(m.current_a.mid())),
                level_style(app.current_level(i)),
            ),
            Span::raw("  "),
            Span::styled(
                format!("B {}", tesla(m.flux_density_t.mid())),
                level_style(app.flux_level(i)),
            ),
        ]),
        Line::from(Span::styled(
            format!(
                "{}..{} sp {}",
                mm(m.gap_m.min).trim_end_matches(" mm"),
                mm(m.gap_m.max),
                mm(m.setpoint_gap_m)
            ),
            level_style(Level::Unknown),
        )),
    ]
}

fn lateral_line(app: &App, k: usize, label: &str) -> Line<'static> {
    let s = app.lateral_m.get(k).copied().unwrap_or_default();
    let [lo, hi] = app.limits.lateral_range_m;
    let level = match (s.min, s.max) {
        (Some(a), Some(b)) if a <= lo || b >= hi => Level::Alarm,
        (Some(_), Some(_)) => Level::Ok,
        _ => Level::Unknown,
    };
    let at = app
        .limits
        .lateral_x_m
        .get(k)
        .map_or(String::new(), |x| format!(" (x {x:+.2} m)"));
    Line::from(vec![
        Span::raw(format!("{label}{at} lateral ")),
        Span::styled(mm(s.mid()), level_style(level)),
    ])
}

pub fn render(f: &mut Frame, area: Rect, app: &App) {
    let block = panel("Bogie from above (front up, left rail left)");
    let inner = block.inner(area);
    f.render_widget(block, area);
    if inner.height < 3 {
        return;
    }
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(1),
            Constraint::Min(1),
            Constraint::Length(1),
        ])
        .split(inner);
    f.render_widget(Paragraph::new(lateral_line(app, 0, "front")), parts[0]);
    f.render_widget(Paragraph::new(lateral_line(app, 1, "rear ")), parts[2]);
    let places = &app.limits.places_m;
    let rows = places
        .iter()
        .enumerate()
        .map(|(i, _)| grid_place(places, i).0 + 1)
        .max()
        .unwrap_or(1);
    let row_areas = Layout::default()
        .direction(Direction::Vertical)
        .constraints(vec![Constraint::Ratio(1, rows as u32); rows])
        .split(parts[1]);
    for i in 0..places.len().min(app.magnets.len()) {
        let (row, col) = grid_place(places, i);
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)])
            .split(row_areas[row]);
        let cell = cols[col];
        let cell = Rect {
            x: cell.x + 1,
            width: cell.width.saturating_sub(1),
            ..cell
        };
        f.render_widget(Paragraph::new(cell_lines(app, i)), cell);
    }
}
