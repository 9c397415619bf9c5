//! The terminal loop: draws at most 30 frames per second and only when
//! something changed (a line from the server, a key, a resize), into
//! ratatui's double buffer, so the screen never flickers. Live, it
//! reconnects by itself ([`RECONNECT_EVERY`]) and sends the e-stop on a
//! connection of its own, again every [`ESTOP_RETRY`] until the server
//! confirms it (the screen tells the operator to press the hardware
//! e-stop meanwhile).

use std::io;
use std::time::{Duration, Instant};

use ratatui::crossterm::event::{self, Event, KeyEventKind};
use ratatui::DefaultTerminal;
use serde_json::{json, Value};

use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};

use crate::app::{Action, App, Source};
use crate::keys::{on_key, Intent, Seek};
use crate::live::{send_estop, Address, Connection, Incoming};
use crate::replay::Replay;
use crate::views;

/// The shortest time between two frames: 30 frames per second.
pub const FRAME: Duration = Duration::from_millis(33);
/// How often the live console asks for `status` (role, control, latch).
pub const STATUS_EVERY: Duration = Duration::from_secs(1);
/// The live console's telemetry rate.
pub const TELEMETRY_RATE_HZ: f64 = 50.0;

/// How long after losing the server the console tries again.
pub const RECONNECT_EVERY: Duration = Duration::from_secs(1);
/// How soon an e-stop that was not confirmed is sent again.
pub const ESTOP_RETRY: Duration = Duration::from_millis(250);

/// Where the screen's data comes from.
pub enum Driver {
    Live(Box<Live>),
    Replay(Box<Replay>),
}

/// The live console's link to the server: its connection (when up), the
/// reconnection schedule, and the e-stop attempts on connections of their own.
pub struct Live {
    address: Address,
    conn: Option<Connection>,
    /// A connection attempt is out (on its own thread: a connect may block).
    connecting: Option<Receiver<io::Result<Connection>>>,
    /// The present connection has had a reply that was not a refusal.
    answered: bool,
    retry_at: Instant,
    /// Why the last connection attempt failed, said once per reason.
    last_failure: Option<String>,
    estop_tx: Sender<Result<Value, String>>,
    estop_rx: Receiver<Result<Value, String>>,
    /// An attempt is out.
    estop_in_flight: bool,
    /// Space came again while it was.
    estop_again: bool,
    estop_retry_at: Option<Instant>,
}

impl Live {
    /// The link to `address`, connected at once if the server answers.
    pub fn new(address: Address, app: &mut App) -> Self {
        let (estop_tx, estop_rx) = channel();
        let mut live = Self {
            address,
            conn: None,
            connecting: None,
            answered: false,
            retry_at: Instant::now(),
            last_failure: None,
            estop_tx,
            estop_rx,
            estop_in_flight: false,
            estop_again: false,
            estop_retry_at: None,
        };
        live.reconnect(app);
        live
    }

    /// Starts one connection attempt (greeting the server when it answers).
    fn reconnect(&mut self, app: &mut App) {
        self.retry_at = Instant::now() + RECONNECT_EVERY;
        let (tx, rx) = channel();
        let address = self.address.clone();
        let spawned = std::thread::Builder::new()
            .name("maglev-tui-connect".into())
            .spawn(move || {
                let up = Connection::open(&address).and_then(|mut c| greet(&mut c).map(|()| c));
                let _ = tx.send(up);
            });
        match spawned {
            Ok(_) => self.connecting = Some(rx),
            Err(e) => self.failed(app, format!("cannot start the connection's thread: {e}")),
        }
    }

    /// The outcome of the attempt, when it came.
    fn connected(&mut self, app: &mut App) -> bool {
        let Some(rx) = &self.connecting else {
            return false;
        };
        match rx.try_recv() {
            Err(TryRecvError::Empty) => false,
            Ok(Ok(c)) => {
                self.connecting = None;
                self.answered = false;
                self.conn = Some(c);
                app.set_connected(true);
                true
            }
            Ok(Err(e)) => {
                self.connecting = None;
                self.failed(app, e.to_string());
                true
            }
            Err(TryRecvError::Disconnected) => {
                self.connecting = None;
                self.failed(app, "the connection's thread ended".into());
                true
            }
        }
    }

    /// Says why the server was lost or not reached, once per reason.
    fn failed(&mut self, app: &mut App, why: String) {
        self.conn = None;
        self.retry_at = Instant::now() + RECONNECT_EVERY;
        app.set_connected(false);
        if self.last_failure.as_deref() != Some(why.as_str()) {
            app.log(format!(
                "! {why} (trying again every {} s)",
                RECONNECT_EVERY.as_secs()
            ));
        }
        self.last_failure = Some(why);
    }

    /// Space: sends an e-stop now (on its own connection), unless one is out.
    pub fn estop(&mut self, app: &mut App) {
        app.estop_pressed();
        if self.estop_in_flight {
            // Pressed again while one is out: another goes when it is back
            // (the latch may have been acknowledged in between).
            self.estop_again = true;
            return;
        }
        self.estop_in_flight = true;
        self.estop_retry_at = None;
        let address = self.address.clone();
        let tx = self.estop_tx.clone();
        let spawned = std::thread::Builder::new()
            .name("maglev-tui-estop".into())
            .spawn(move || {
                let _ = tx.send(send_estop(&address));
            });
        if let Err(e) = spawned {
            self.estop_in_flight = false;
            app.estop_result(Err(format!("cannot start the e-stop's thread: {e}")));
            self.estop_retry_at = Some(Instant::now() + ESTOP_RETRY);
        }
    }

    /// Everything that came, the reconnection and the e-stop's retries;
    /// whether the screen changed.
    pub fn poll(&mut self, app: &mut App, last_status: &mut Instant) -> bool {
        let mut any = false;
        while let Ok(r) = self.estop_rx.try_recv() {
            any = true;
            self.estop_in_flight = false;
            app.estop_result(r);
            if std::mem::take(&mut self.estop_again) {
                self.estop(app);
            } else if app.estop.pending {
                self.estop_retry_at = Some(Instant::now() + ESTOP_RETRY);
            }
        }
        if app.estop.pending
            && !self.estop_in_flight
            && self.estop_retry_at.is_some_and(|t| Instant::now() >= t)
        {
            self.estop(app);
        }
        match &mut self.conn {
            Some(c) => {
                let mut closed = None;
                while let Ok(m) = c.incoming.try_recv() {
                    any = true;
                    match m {
                        // A first reply that refuses is the server's refusal
                        // of the connection (too many clients): the close's reason.
                        Incoming::Reply { value, .. }
                            if !self.answered && value["ok"] == Value::Bool(false) =>
                        {
                            closed = value["error"].as_str().map(str::to_string);
                        }
                        Incoming::Reply { kind, value } => {
                            self.answered = true;
                            self.last_failure = None;
                            app.apply_reply(&kind, &value)
                        }
                        Incoming::Stream(v) => app.apply_line(&v),
                        Incoming::Closed(why) => {
                            closed.get_or_insert(why);
                        }
                    }
                    if closed.is_some() {
                        break;
                    }
                }
                if closed.is_none() && last_status.elapsed() >= STATUS_EVERY {
                    *last_status = Instant::now();
                    if let Err(e) = c.send("status", Value::Null) {
                        closed = Some(format!("status: {e}"));
                    }
                }
                if let Some(why) = closed {
                    self.failed(app, why);
                    any = true;
                }
            }
            None if self.connecting.is_some() => any |= self.connected(app),
            None if Instant::now() >= self.retry_at => self.reconnect(app),
            None => {}
        }
        any
    }

    /// Sends the operator's action (the e-stop has its own way).
    fn send(&mut self, app: &mut App, action: &Action) {
        if *action == Action::EStop {
            self.estop(app);
            return;
        }
        let (req, args) = action.request();
        let Some(c) = &mut self.conn else {
            app.log(format!("! {req}: not connected to the server"));
            return;
        };
        if let Err(e) = c.send(req, args) {
            app.log(format!("! {req}: {e}"));
        }
        if matches!(action, Action::TakeControl | Action::ReleaseControl) {
            // The status names the new holder at once.
            let _ = c.send("status", Value::Null);
        }
    }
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

/// Runs the console until the operator quits.
pub fn run(terminal: &mut DefaultTerminal, mut app: App, mut driver: Driver) -> io::Result<()> {
    let mut dirty = true;
    let mut last_draw = Instant::now() - FRAME;
    let mut last_status = Instant::now();
    loop {
        if let Driver::Live(live) = &mut driver {
            dirty |= live.poll(&mut app, &mut last_status);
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
                        if let Driver::Live(live) = &mut driver {
                            live.send(&mut app, &action);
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
