//! The keys: one map for live and replay. `Space` is the e-stop, sent at
//! once without a question in every state of the screen (dialogs included);
//! start, abort and acknowledge ask y/n first.

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use crate::app::{Action, App, Overlay, Source, CHART_WINDOWS_S};

/// The key that sends the e-stop, as the status bar names it.
pub const ESTOP_KEY: &str = "SPACE";

/// A replay scrub (s), or a jump to an end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Seek {
    By(f64),
    Start,
    End,
}

/// What a key asks the program to do, beyond the screen's own state.
#[derive(Debug, Clone, PartialEq)]
pub enum Intent {
    Nothing,
    Send(Action),
    Seek(Seek),
    Quit,
}

/// The procedures whose names contain `filter`: the exact name first,
/// then the names starting with it, then the rest, each in list order.
pub fn matching(procedures: &[(String, String)], filter: &str) -> Vec<usize> {
    let rank = |name: &str| {
        if name == filter {
            0
        } else if name.starts_with(filter) {
            1
        } else {
            2
        }
    };
    let mut m: Vec<usize> = (0..procedures.len())
        .filter(|&i| procedures[i].0.contains(filter))
        .collect();
    m.sort_by_key(|&i| rank(&procedures[i].0));
    m
}

/// Updates the screen's state for `key` and says what else to do.
pub fn on_key(app: &mut App, key: KeyEvent) -> Intent {
    let live = matches!(app.source, Source::Live { .. });
    if live && key.code == KeyCode::Char(' ') {
        return Intent::Send(Action::EStop);
    }
    if key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL) {
        return quit(app);
    }
    match app.ui.overlay.clone() {
        Overlay::Help => {
            app.ui.overlay = Overlay::None;
            Intent::Nothing
        }
        Overlay::Confirm(action) => {
            app.ui.overlay = Overlay::None;
            match key.code {
                KeyCode::Char('y') | KeyCode::Char('Y') => Intent::Send(action),
                _ => Intent::Nothing,
            }
        }
        Overlay::ConfirmQuit => {
            app.ui.overlay = Overlay::None;
            match key.code {
                KeyCode::Char('y') | KeyCode::Char('Y') => Intent::Quit,
                _ => Intent::Nothing,
            }
        }
        Overlay::Chooser {
            mut filter,
            mut selected,
        } => {
            let n = matching(&app.session.procedures, &filter).len();
            match key.code {
                KeyCode::Esc => {
                    app.ui.overlay = Overlay::None;
                    return Intent::Nothing;
                }
                KeyCode::Enter => {
                    let m = matching(&app.session.procedures, &filter);
                    app.ui.overlay = match m.get(selected) {
                        Some(&i) => {
                            Overlay::Confirm(Action::Start(app.session.procedures[i].0.clone()))
                        }
                        None => Overlay::None,
                    };
                    return Intent::Nothing;
                }
                KeyCode::Up => selected = selected.saturating_sub(1),
                KeyCode::Down => selected = (selected + 1).min(n.saturating_sub(1)),
                KeyCode::Backspace => {
                    filter.pop();
                    selected = 0;
                }
                KeyCode::Char(c) => {
                    filter.push(c);
                    selected = 0;
                }
                _ => {}
            }
            app.ui.overlay = Overlay::Chooser { filter, selected };
            Intent::Nothing
        }
        Overlay::None => main_key(app, key, live),
    }
}

fn quit(app: &mut App) -> Intent {
    if app.session.you_control && app.running {
        app.ui.overlay = Overlay::ConfirmQuit;
        Intent::Nothing
    } else {
        Intent::Quit
    }
}

fn ask(app: &mut App, action: Action) -> Intent {
    match action.confirmation() {
        Some(_) => {
            app.ui.overlay = Overlay::Confirm(action);
            Intent::Nothing
        }
        None => Intent::Send(action),
    }
}

fn main_key(app: &mut App, key: KeyEvent, live: bool) -> Intent {
    let shift = key.modifiers.contains(KeyModifiers::SHIFT);
    match key.code {
        KeyCode::Char('q') => quit(app),
        KeyCode::Char('?') | KeyCode::Char('h') | KeyCode::F(1) => {
            app.ui.overlay = Overlay::Help;
            Intent::Nothing
        }
        KeyCode::Char('w') => {
            app.ui.window = (app.ui.window + 1) % CHART_WINDOWS_S.len();
            Intent::Nothing
        }
        KeyCode::Char('W') => {
            app.ui.window = (app.ui.window + CHART_WINDOWS_S.len() - 1) % CHART_WINDOWS_S.len();
            Intent::Nothing
        }
        _ if live => match key.code {
            KeyCode::Char('t') => Intent::Send(Action::TakeControl),
            KeyCode::Char('r') => Intent::Send(Action::ReleaseControl),
            KeyCode::Char('p') | KeyCode::Char('s') => {
                app.ui.overlay = Overlay::Chooser {
                    filter: String::new(),
                    selected: 0,
                };
                Intent::Nothing
            }
            KeyCode::Char('a') => ask(app, Action::Abort),
            KeyCode::Char('k') => ask(app, Action::Acknowledge),
            _ => Intent::Nothing,
        },
        KeyCode::Left if shift => Intent::Seek(Seek::By(-1.0)),
        KeyCode::Right if shift => Intent::Seek(Seek::By(1.0)),
        KeyCode::Left => Intent::Seek(Seek::By(-0.1)),
        KeyCode::Right => Intent::Seek(Seek::By(0.1)),
        KeyCode::PageUp => Intent::Seek(Seek::By(-10.0)),
        KeyCode::PageDown => Intent::Seek(Seek::By(10.0)),
        KeyCode::Home => Intent::Seek(Seek::Start),
        KeyCode::End => Intent::Seek(Seek::End),
        _ => Intent::Nothing,
    }
}
