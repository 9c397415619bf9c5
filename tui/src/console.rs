//! The terminal loop: draws at most 30 frames per second and only when
//! something changed (a line from the server, a key, a resize), into
//! ratatui's double buffer, so the screen never flickers.

use std::io;
use std::time::{Duration, Instant};

use ratatui::crossterm::event::{self, Event, KeyEventKind};
use ratatui::DefaultTerminal;
use serde_json::{json, Value};

use crate::app::{Action, App, Source};
use crate::keys::{on_key, Intent, Seek};
use crate::live::{Connection, Incoming};
use crate::replay::Replay;
use crate::views;

/// The shortest time between two frames: 30 frames per second.
pub const FRAME: Duration = Duration::from_millis(33);
/// How often the live console asks for `status` (role, control, latch).
pub const STATUS_EVERY: Duration = Duration::from_secs(1);
/// The live console's telemetry rate.
pub const TELEMETRY_RATE_HZ: f64 = 50.0;

/// Where the screen's data comes from.
pub enum Driver {
    Live(Connection),
    Replay(Box<Replay>),
}

/// Sends the requests a live console starts with.
pub fn greet(c: &mut Connection) -> io::Result<()> {
    c.send("status", Value::Null)?;
    c.send("procedures", Value::Null)?;
    c.send(
        "subscribe_telemetry",
        json!({"rate_hz": TELEMETRY_RATE_HZ, "events": true}),
    )
}

fn send(app: &mut App, c: &mut Connection, action: &Action) {
    let (req, args) = action.request();
    if let Err(e) = c.send(req, args) {
        app.log(format!("! {req}: {e}"));
    }
    if matches!(action, Action::TakeControl | Action::ReleaseControl) {
        // The status names the new holder at once.
        let _ = c.send("status", Value::Null);
    }
}

fn set_connected(app: &mut App, up: bool) {
    if let Source::Live { connected, .. } = &mut app.source {
        *connected = up;
    }
}

/// Drains the connection into the state; whether anything came.
fn drain(app: &mut App, c: &mut Connection) -> bool {
    let mut any = false;
    while let Ok(m) = c.incoming.try_recv() {
        any = true;
        match m {
            Incoming::Reply { kind, value } => app.apply_reply(&kind, &value),
            Incoming::Stream(v) => app.apply_line(&v),
            Incoming::Closed(why) => {
                set_connected(app, false);
                app.log(format!("! {why}"));
            }
        }
    }
    any
}

/// Runs the console until the operator quits.
pub fn run(terminal: &mut DefaultTerminal, mut app: App, mut driver: Driver) -> io::Result<()> {
    let mut dirty = true;
    let mut last_draw = Instant::now() - FRAME;
    let mut last_status = Instant::now();
    loop {
        if let Driver::Live(c) = &mut driver {
            dirty |= drain(&mut app, c);
            let up = matches!(
                app.source,
                Source::Live {
                    connected: true,
                    ..
                }
            );
            if up && last_status.elapsed() >= STATUS_EVERY {
                last_status = Instant::now();
                if c.send("status", Value::Null).is_err() {
                    set_connected(&mut app, false);
                }
            }
        }
        if dirty && last_draw.elapsed() >= FRAME {
            terminal.draw(|f| views::draw(f, &app))?;
            last_draw = Instant::now();
            dirty = false;
        }
        let wait = FRAME
            .saturating_sub(last_draw.elapsed())
            .max(Duration::from_millis(5));
        if !event::poll(wait)? {
            continue;
        }
        match event::read()? {
            Event::Key(k) if k.kind == KeyEventKind::Press => {
                dirty = true;
                match on_key(&mut app, k) {
                    Intent::Quit => return Ok(()),
                    Intent::Nothing => {}
                    Intent::Send(action) => {
                        if let Driver::Live(c) = &mut driver {
                            send(&mut app, c, &action);
                        }
                    }
                    Intent::Seek(seek) => {
                        if let Driver::Replay(r) = &driver {
                            app = seek_to(r, &app, seek);
                        }
                    }
                }
            }
            Event::Resize(..) => dirty = true,
            _ => {}
        }
    }
}

/// The replay's state after `seek`, keeping the screen's own state.
pub fn seek_to(r: &Replay, app: &App, seek: Seek) -> App {
    let now = match app.source {
        Source::Replay { time_s, .. } => time_s,
        Source::Live { .. } => 0.0,
    };
    let t = match seek {
        Seek::By(dt) => now + dt,
        Seek::Start => 0.0,
        Seek::End => r.end_s,
    };
    let mut next = r.state_at(t);
    next.ui = app.ui.clone();
    next
}
