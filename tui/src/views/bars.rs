//! The top bar (source, role, who holds control, the run) and the status
//! bar (the keys, with the e-stop first and always shown in live mode).

use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;
use ratatui::Frame;

use crate::app::{App, Source};
use crate::keys::ESTOP_KEY;

/// The role line: `OPERATOR` or `observer`, and who holds control.
pub fn role_text(app: &App) -> String {
    let s = &app.session;
    let you = s.you.map_or("?".to_string(), |id| id.to_string());
    let role = if s.you_control {
        "OPERATOR"
    } else {
        "observer"
    };
    let holder = s.controller.as_deref().unwrap_or("nobody");
    format!("you: client {you} {role} | control: {holder}")
}

pub fn render_top(f: &mut Frame, area: Rect, app: &App) {
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let mut spans = match &app.source {
        Source::Live { address, connected } => {
            let mut v = vec![
                Span::styled("LIVE ", bold.fg(Color::Cyan)),
                Span::raw(format!("{address} ")),
            ];
            if !connected {
                v.push(Span::styled(
                    "DISCONNECTED (reconnecting) ",
                    bold.fg(Color::Red),
                ));
            }
            v.push(Span::raw(format!("| {} ", role_text(app))));
            v
        }
        Source::Replay {
            file,
            time_s,
            end_s,
        } => vec![
            Span::styled("REPLAY ", bold.fg(Color::Magenta)),
            Span::raw(format!("{file} | t {time_s:.2} / {end_s:.2} s ")),
        ],
    };
    let run = match (&app.procedure, app.running) {
        (Some(p), true) => format!("| run: {p} {:.1} s", app.time_s.unwrap_or(0.0)),
        (Some(p), false) => format!("| last: {p}"),
        (None, _) => "| no run".to_string(),
    };
    spans.push(Span::raw(run));
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

pub fn render_status(f: &mut Frame, area: Rect, app: &App) {
    let window = format!("w chart {:.0}s", app.ui.window_s());
    let line = match &app.source {
        Source::Live { .. } if app.estop.failure.is_some() => Line::from(Span::styled(
            "E-STOP NOT CONFIRMED: THE API CANNOT BE REACHED. PRESS THE HARDWARE E-STOP. (retrying)",
            Style::default()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD | Modifier::SLOW_BLINK),
        )),
        Source::Live { .. } => Line::from(vec![
            Span::styled(
                if app.estop.pending {
                    format!("[{ESTOP_KEY}] E-STOP (sending)")
                } else {
                    format!("[{ESTOP_KEY}] E-STOP")
                },
                Style::default()
                    .fg(Color::White)
                    .bg(Color::Red)
                    .add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!(
                " t take r release p start a abort k ack {window} ? help q quit"
            )),
        ]),
        Source::Replay { .. } => Line::from(Span::raw(format!(
            "<-/-> 0.1s S-<-/-> 1s PgUp/PgDn 10s Home/End {window} ? help q quit"
        ))),
    };
    f.render_widget(Paragraph::new(line), area);
}
