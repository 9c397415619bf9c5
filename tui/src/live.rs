//! The connection to `maglevd serve`: a reader thread turns the server's
//! lines into [`Incoming`] messages on a channel; requests are written from
//! the UI thread, each with an `id` so its reply is told from the stream.
//! The e-stop goes on a connection of its own ([`send_estop`]).

use std::collections::HashMap;
use std::io::{self, BufRead, BufReader, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use maglevd::api::VERSION;
use serde_json::{json, Value};

/// Where the server listens.
#[derive(Debug, Clone, PartialEq)]
pub enum Address {
    Unix(PathBuf),
    /// `HOST:PORT` and the token (the token file's text, trimmed).
    Tcp {
        addr: String,
        token: String,
    },
}

impl Address {
    pub fn describe(&self) -> String {
        match self {
            Self::Unix(p) => format!("unix:{}", p.display()),
            Self::Tcp { addr, .. } => format!("tcp:{addr}"),
        }
    }
}

/// What the reader thread passes on.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    /// A reply to our request `kind`.
    Reply { kind: String, value: Value },
    /// A telemetry window or an event.
    Stream(Value),
    /// The connection ended (the reason).
    Closed(String),
}

/// The UI thread's end of the connection.
pub struct Connection {
    out: Box<dyn Write + Send>,
    pub incoming: Receiver<Incoming>,
    next_id: u64,
    pending: Pending,
}

/// The requests sent and not yet answered: id -> request name.
type Pending = Arc<Mutex<HashMap<u64, String>>>;

fn read_lines(reader: impl BufRead, pending: Pending, tx: Sender<Incoming>) {
    for line in reader.lines() {
        let line = match line {
            Ok(l) => l,
            Err(e) => {
                let _ = tx.send(Incoming::Closed(format!("read error: {e}")));
                return;
            }
        };
        let Ok(value) = serde_json::from_str::<Value>(&line) else {
            continue;
        };
        let msg = if value.get("stream").is_some() {
            Incoming::Stream(value)
        } else {
            let kind = value["id"]
                .as_u64()
                .and_then(|id| pending.lock().ok()?.remove(&id))
                .unwrap_or_else(|| "reply".to_string());
            Incoming::Reply { kind, value }
        };
        if tx.send(msg).is_err() {
            return;
        }
    }
    let _ = tx.send(Incoming::Closed("the server closed the connection".into()));
}

/// How long one e-stop attempt may take: connect, (auth,) send, reply.
pub const ESTOP_ATTEMPT: Duration = Duration::from_millis(1000);

/// Opens `address` (TCP within `timeout`); the reader and writer halves.
fn connect(
    address: &Address,
    timeout: Duration,
) -> io::Result<(Box<dyn BufRead + Send>, Box<dyn Write + Send>)> {
    Ok(match address {
        Address::Unix(p) => {
            let s = UnixStream::connect(p).map_err(|e| {
                io::Error::new(e.kind(), format!("cannot connect to {}: {e}", p.display()))
            })?;
            s.set_write_timeout(Some(timeout))?;
            (Box::new(BufReader::new(s.try_clone()?)), Box::new(s))
        }
        Address::Tcp { addr, .. } => {
            let a = addr
                .to_socket_addrs()
                .ok()
                .and_then(|mut a| a.next())
                .ok_or_else(|| {
                    io::Error::new(
                        io::ErrorKind::InvalidInput,
                        format!("{addr}: not an address"),
                    )
                })?;
            let s = TcpStream::connect_timeout(&a, timeout)
                .map_err(|e| io::Error::new(e.kind(), format!("cannot connect to {addr}: {e}")))?;
            s.set_write_timeout(Some(timeout))?;
            s.set_nodelay(true)?;
            (Box::new(BufReader::new(s.try_clone()?)), Box::new(s))
        }
    })
}

/// One software e-stop on a connection of its own, as its first request
/// (after `auth` on TCP): the server obeys it before admission, however
/// many clients it has. The reply, or why there was none.
pub fn send_estop(address: &Address) -> Result<Value, String> {
    let deadline = std::time::Instant::now() + ESTOP_ATTEMPT;
    let fail = |e: io::Error| e.to_string();
    let (mut reader, mut out) = connect(address, ESTOP_ATTEMPT).map_err(fail)?;
    let mut lines = String::new();
    if let Address::Tcp { token, .. } = address {
        lines.push_str(&json!({"v": VERSION, "req": "auth", "token": token}).to_string());
        lines.push('\n');
    }
    lines.push_str(&json!({"v": VERSION, "req": "estop", "id": "estop"}).to_string());
    lines.push('\n');
    out.write_all(lines.as_bytes()).map_err(fail)?;
    out.flush().map_err(fail)?;
    drop(out);
    // The reader's timeout: whatever is left of the attempt.
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("maglev-tui-estop".into())
        .spawn(move || {
            let mut line = String::new();
            loop {
                line.clear();
                match reader.read_line(&mut line) {
                    Ok(0) | Err(_) => {
                        let _ = tx.send(Err("the server closed the connection".to_string()));
                        return;
                    }
                    Ok(_) => {}
                }
                let Ok(v) = serde_json::from_str::<Value>(&line) else {
                    continue;
                };
                if v["id"] == "estop" || v["ok"] == Value::Bool(false) {
                    let _ = tx.send(Ok(v));
                    return;
                }
            }
        })
        .map_err(fail)?;
    let left = deadline.saturating_duration_since(std::time::Instant::now());
    rx.recv_timeout(left)
        .map_err(|_| format!("no reply within {} s", ESTOP_ATTEMPT.as_secs_f64()))?
}

impl Connection {
    /// Connects (and authenticates over TCP) and starts the reader thread.
    pub fn open(address: &Address) -> io::Result<Self> {
        let (reader, out) = connect(address, Duration::from_secs(2))?;
        let (tx, rx) = channel();
        let pending: Pending = Default::default();
        let p = pending.clone();
        std::thread::Builder::new()
            .name("maglev-tui-reader".into())
            .spawn(move || read_lines(reader, p, tx))?;
        let mut c = Self {
            out,
            incoming: rx,
            next_id: 1,
            pending,
        };
        if let Address::Tcp { token, .. } = address {
            c.send("auth", json!({ "token": token }))?;
        }
        Ok(c)
    }

    /// Sends request `req` with the fields of `args` (an object, or null).
    pub fn send(&mut self, req: &str, args: Value) -> io::Result<()> {
        let id = self.next_id;
        self.next_id += 1;
        let mut v = json!({"v": VERSION, "req": req, "id": id});
        if let Value::Object(extra) = args {
            for (k, x) in extra {
                v[k] = x;
            }
        }
        if let Ok(mut p) = self.pending.lock() {
            p.insert(id, req.to_string());
        }
        let mut line = v.to_string();
        line.push('\n');
        self.out.write_all(line.as_bytes())?;
        self.out.flush()
    }
}
