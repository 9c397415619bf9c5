//! The event log: stage changes, faults, reactions, the end of a run, and
//! the replies to the operator's requests (`>` done, `!` refused); newest
//! at the bottom.

use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::text::Line;
use ratatui::widgets::Paragraph;
use ratatui::Frame;

use crate::app::{App, Level};
use crate::views::{level_style, panel};

fn line_level(l: &str) -> Level {
    if l.starts_with('!') || l.contains("FAIL") || l.contains("fault ") || l.contains("E-STOP") {
        Level::Alarm
    } else if l.contains("reaction") {
        Level::Warn
    } else {
        Level::Ok
    }
}

pub fn render(f: &mut Frame, area: Rect, app: &App) {
    let rows = area.height.saturating_sub(2) as usize;
    let skip = app.events.len().saturating_sub(rows);
    let lines: Vec<Line> = app
        .events
        .iter()
        .skip(skip)
        .map(|l| {
            let style = match line_level(l) {
                Level::Ok => Style::default(),
                level => level_style(level),
            };
            Line::styled(l.clone(), style)
        })
        .collect();
    f.render_widget(Paragraph::new(lines).block(panel("Events")), area);
}
