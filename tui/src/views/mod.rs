//! The panels, one module each, and the screen's layout: the full layout
//! from 120x40 up, a compact one below (80x24 shows the bogie, the stages,
//! the interlocks, the gap chart, the events and a loop-health line).

pub mod bars;
pub mod bogie;
pub mod charts;
pub mod dialogs;
pub mod events;
pub mod interlocks;
pub mod loop_health;
pub mod stages;

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::widgets::{Block, Borders};
use ratatui::Frame;

use crate::app::{App, Level};

/// The smallest screen that gets the full layout.
pub const FULL_WIDTH: u16 = 120;
pub const FULL_HEIGHT: u16 = 40;

/// A level's color: green within limits, yellow near them, red beyond.
pub fn level_style(level: Level) -> Style {
    match level {
        Level::Unknown => Style::default().fg(Color::DarkGray),
        Level::Ok => Style::default().fg(Color::Green),
        Level::Warn => Style::default().fg(Color::Yellow),
        Level::Alarm => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
    }
}

/// A panel's frame with its title.
pub fn panel(title: &str) -> Block<'_> {
    Block::default().borders(Borders::ALL).title(title)
}

/// Whether the screen gets the full layout.
pub fn is_full(area: Rect) -> bool {
    area.width >= FULL_WIDTH && area.height >= FULL_HEIGHT
}

fn split(dir: Direction, area: Rect, c: &[Constraint]) -> Vec<Rect> {
    Layout::default()
        .direction(dir)
        .constraints(c.to_vec())
        .split(area)
        .to_vec()
}

/// Draws the whole screen, then the overlay in force.
pub fn draw(f: &mut Frame, app: &App) {
    let area = f.area();
    let full = is_full(area);
    let rows = if full {
        split(
            Direction::Vertical,
            area,
            &[
                Constraint::Length(1),
                Constraint::Min(10),
                Constraint::Length(12),
                Constraint::Length(1),
            ],
        )
    } else {
        split(
            Direction::Vertical,
            area,
            &[
                Constraint::Length(1),
                Constraint::Length(14),
                Constraint::Min(4),
                Constraint::Length(1),
                Constraint::Length(1),
            ],
        )
    };
    bars::render_top(f, rows[0], app);
    if full {
        let upper = split(
            Direction::Horizontal,
            rows[1],
            &[Constraint::Percentage(45), Constraint::Percentage(55)],
        );
        let left = split(
            Direction::Vertical,
            upper[0],
            &[Constraint::Min(10), Constraint::Length(9)],
        );
        bogie::render(f, left[0], app);
        stages::render(f, left[1], app);
        charts::render_all(f, upper[1], app);
        let lower = split(
            Direction::Horizontal,
            rows[2],
            &[
                Constraint::Percentage(32),
                Constraint::Percentage(23),
                Constraint::Percentage(45),
            ],
        );
        interlocks::render(f, lower[0], app);
        loop_health::render(f, lower[1], app);
        events::render(f, lower[2], app);
        bars::render_status(f, rows[3], app);
    } else {
        let upper = split(
            Direction::Horizontal,
            rows[1],
            &[Constraint::Percentage(55), Constraint::Percentage(45)],
        );
        let right = split(
            Direction::Vertical,
            upper[1],
            &[Constraint::Length(8), Constraint::Min(3)],
        );
        bogie::render(f, upper[0], app);
        stages::render(f, right[0], app);
        interlocks::render(f, right[1], app);
        let lower = split(
            Direction::Horizontal,
            rows[2],
            &[Constraint::Percentage(55), Constraint::Percentage(45)],
        );
        charts::render_gaps(f, lower[0], app);
        events::render(f, lower[1], app);
        loop_health::render_line(f, rows[3], app);
        bars::render_status(f, rows[4], app);
    }
    dialogs::render(f, area, app);
}
