//! The procedure's stages: done, the current one (`NOW`) with its progress
//! against the time it takes when its exit conditions hold at once, failed
//! ones with their reason, and the ones to come with their plan.

use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use ratatui::Frame;

use crate::app::{App, StageRow, StageState};
use crate::views::panel;

/// A text progress bar of `width` cells for `fraction` (clamped to 0..=1).
pub fn progress_bar(fraction: f64, width: usize) -> String {
    let filled = (fraction.clamp(0.0, 1.0) * width as f64).round() as usize;
    format!("[{}{}]", "#".repeat(filled), "-".repeat(width - filled))
}

fn plan_text(r: &StageRow) -> String {
    let expected = r.expected_s.map_or(String::new(), |e| format!("{e:.2} s"));
    match r.timeout_s {
        Some(t) => format!("{expected}, timeout {t:.1} s"),
        None => expected,
    }
}

fn row_line(app: &App, r: &StageRow, width: u16) -> Line<'static> {
    let name = format!("{:<10}", r.stage);
    let (mark, style, rest) = match &r.state {
        StageState::Completed { took_s } => (
            "done ",
            Style::default().fg(Color::Green),
            format!("{took_s:.2} s"),
        ),
        StageState::Failed { why } => (
            "FAIL ",
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
            why.clone(),
        ),
        StageState::Running { controlled_landing } => {
            let t = app.stage_time_s.unwrap_or(0.0);
            let progress = match r.expected_s {
                Some(e) if e > 0.0 => {
                    let bar = (width as usize).saturating_sub(34).clamp(4, 20);
                    format!("{} {t:.2}/{e:.2} s", progress_bar(t / e, bar))
                }
                _ => format!("{t:.2} s"),
            };
            let landing = if *controlled_landing { " LANDING" } else { "" };
            (
                "NOW  ",
                Style::default()
                    .fg(Color::Cyan)
                    .add_modifier(Modifier::BOLD),
                format!("{progress}{landing}"),
            )
        }
        StageState::Pending => ("     ", Style::default().fg(Color::DarkGray), plan_text(r)),
    };
    Line::from(vec![
        Span::styled(mark, style),
        Span::styled(name, style),
        Span::styled(rest, style),
    ])
}

pub fn render(f: &mut Frame, area: Rect, app: &App) {
    let title = match &app.procedure {
        Some(p) => format!("Stages: {p}"),
        None => "Stages".to_string(),
    };
    let lines: Vec<Line> = app
        .stages
        .iter()
        .map(|r| row_line(app, r, area.width))
        .collect();
    f.render_widget(Paragraph::new(lines).block(panel(&title)), area);
}
