//! The interlock panel: the reaction in force, the latched first fault (red
//! once anything tripped), the faults active in the last window, the
//! amplifiers, and the server's e-stop latch that refuses a start until
//! the operator acknowledges.

use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Wrap};
use ratatui::Frame;

use crate::app::{App, Level, Source};
use crate::views::{level_style, panel};

fn reaction_level(r: &str) -> Level {
    match r {
        "none" => Level::Ok,
        "warn" => Level::Warn,
        "" => Level::Unknown,
        _ => Level::Alarm,
    }
}

pub fn render(f: &mut Frame, area: Rect, app: &App) {
    let il = &app.interlocks;
    let label = |s: &str| Span::raw(format!("{s:<12}"));
    let first = if il.first_fault.is_empty() {
        "--"
    } else {
        &il.first_fault
    };
    let first_style = if first == "none" || first == "--" {
        level_style(Level::Ok)
    } else {
        Style::default()
            .fg(Color::White)
            .bg(Color::Red)
            .add_modifier(Modifier::BOLD)
    };
    let mut lines = vec![
        Line::from(vec![
            label("first fault"),
            Span::styled(first.to_string(), first_style),
        ]),
        Line::from(vec![
            label("reaction"),
            Span::styled(
                if il.reaction.is_empty() {
                    "--"
                } else {
                    &il.reaction
                }
                .to_string(),
                level_style(reaction_level(&il.reaction)),
            ),
        ]),
    ];
    if let Source::Live { .. } = app.source {
        let latch = match app.session.estop_latched {
            None => Span::styled(
                "UNKNOWN (the server has not said)",
                level_style(Level::Warn),
            ),
            Some(true) if app.session.latched_at_boot => Span::styled(
                "LATCHED at start (k: acknowledge)",
                level_style(Level::Alarm),
            ),
            Some(true) => Span::styled("LATCHED (k: acknowledge)", level_style(Level::Alarm)),
            Some(false) => Span::styled("clear", level_style(Level::Ok)),
        };
        lines.push(Line::from(vec![label("e-stop"), latch]));
    }
    let active = if il.active_faults.is_empty() {
        "none".to_string()
    } else {
        il.active_faults.join(", ")
    };
    let active_level = if il.active_faults.is_empty() {
        Level::Ok
    } else {
        Level::Alarm
    };
    lines.push(Line::from(vec![
        label("active"),
        Span::styled(active, level_style(active_level)),
    ]));
    let amps = match il.amplifier_enable {
        Some(true) => ("enabled", Level::Warn),
        Some(false) => ("disabled", Level::Ok),
        None => ("--", Level::Unknown),
    };
    lines.push(Line::from(vec![
        label("amplifiers"),
        Span::styled(amps.0, level_style(amps.1)),
    ]));
    if let Some(d) = &il.first_fault_detail {
        lines.push(Line::from(vec![label("tripped"), Span::raw(d.clone())]));
    }
    if let Some(last) = &app.last_run {
        lines.push(Line::from(vec![label("last run"), Span::raw(last.clone())]));
    }
    f.render_widget(
        Paragraph::new(lines)
            .block(panel("Interlocks"))
            .wrap(Wrap { trim: true }),
        area,
    );
}
