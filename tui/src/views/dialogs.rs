//! The overlays: the help, the procedure chooser, and the y/n dialogs for
//! the actions that move the bogie.

use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Clear, Paragraph};
use ratatui::Frame;

use crate::app::{App, Overlay, Source};
use crate::keys::{matching, ESTOP_KEY};
use crate::views::panel;

/// A box of `w` x `h` centered in `area` (clipped to it).
pub fn centered(area: Rect, w: u16, h: u16) -> Rect {
    let w = w.min(area.width);
    let h = h.min(area.height);
    Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    }
}

/// The help's lines for the screen's source.
pub fn help_lines(app: &App) -> Vec<String> {
    let mut l = Vec::new();
    if let Source::Live { .. } = app.source {
        l.extend([
            format!("{ESTOP_KEY:<9} E-STOP: at once, no question, from any screen"),
            "t         take control (one operator at a time)".to_string(),
            "r         release control".to_string(),
            "p         choose a procedure (type to filter, Enter), then y/n".to_string(),
            "a         abort the run: controlled landing (y/n)".to_string(),
            "k         acknowledge the e-stop latch (y/n)".to_string(),
        ]);
    } else {
        l.extend([
            "<- ->     scrub 0.1 s".to_string(),
            "Shift <-> scrub 1 s".to_string(),
            "PgUp PgDn scrub 10 s".to_string(),
            "Home End  the start, the end of the run".to_string(),
        ]);
    }
    l.extend([
        "w / W     chart window longer / shorter (2 5 10 30 60 s)".to_string(),
        "? h F1    this help (any key closes it)".to_string(),
        "q Ctrl-C  quit (y/n if you hold control of a run: it lands)".to_string(),
        String::new(),
        "Colors: green within limits, yellow near them, red beyond.".to_string(),
        "Gap: safe band, then the hold's max gap error; I: continuous".to_string(),
        "and peak rating; B: 80 % of and saturation.".to_string(),
    ]);
    l
}

fn dialog(f: &mut Frame, area: Rect, title: &str, lines: Vec<Line>, w: u16) {
    let h = lines.len() as u16 + 2;
    let r = centered(area, w, h);
    f.render_widget(Clear, r);
    f.render_widget(
        Paragraph::new(lines).block(panel(title).border_style(Style::default().fg(Color::Yellow))),
        r,
    );
}

/// The question, one sentence a line, then the keys.
fn yes_no(question: &str) -> Vec<Line<'static>> {
    let mut lines: Vec<Line> = question
        .split_inclusive(['?', '.'])
        .map(|s| Line::from(s.trim().to_string()))
        .collect();
    lines.extend([
        Line::from(""),
        Line::from(vec![
            Span::styled("[y] yes", Style::default().add_modifier(Modifier::BOLD)),
            Span::raw("   any other key: no"),
        ]),
    ]);
    lines
}

pub fn render(f: &mut Frame, area: Rect, app: &App) {
    let wide = area.width.saturating_sub(4).min(72);
    match &app.ui.overlay {
        Overlay::None => {}
        Overlay::Help => {
            let lines = help_lines(app).into_iter().map(Line::from).collect();
            dialog(f, area, "Help", lines, wide);
        }
        Overlay::Confirm(action) => {
            let q = action.confirmation().unwrap_or_default();
            dialog(f, area, "Confirm", yes_no(&q), wide.min(60));
        }
        Overlay::ConfirmQuit => dialog(
            f,
            area,
            "Confirm",
            yes_no("Quit? You hold control of a running procedure: it will land."),
            wide.min(60),
        ),
        Overlay::Chooser { filter, selected } => {
            let procs = &app.session.procedures;
            let m = matching(procs, filter);
            let rows = (area.height.saturating_sub(6) as usize).clamp(1, 14);
            let first = selected.saturating_sub(rows - 1);
            let mut lines = vec![Line::from(format!("filter: {filter}_"))];
            for (k, &i) in m.iter().enumerate().skip(first).take(rows) {
                let style = if k == *selected {
                    Style::default().add_modifier(Modifier::REVERSED)
                } else {
                    Style::default()
                };
                lines.push(Line::styled(
                    format!("{:<34} {}", procs[i].0, procs[i].1),
                    style,
                ));
            }
            if m.is_empty() {
                lines.push(Line::from("(no procedure matches)"));
            }
            dialog(f, area, "Start which procedure? (Enter, Esc)", lines, wide);
        }
    }
}
