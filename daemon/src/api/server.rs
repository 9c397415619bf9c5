//! `maglevd serve`: the Unix socket server. One thread accepts, one thread
//! per client (at most [`MAX_CLIENTS`]) reads requests and writes replies,
//! one worker thread at a time runs a procedure with the existing run
//! machinery ([`crate::run::execute_controlled`]), its abort, e-stop and
//! acknowledgement relayed through a [`RunControl`] into the loop's command
//! ring. Roles: every client observes; one client at a time holds control
//! (the operator) and only it may start, abort and acknowledge. The e-stop
//! is open to every client.

use std::collections::BTreeMap;
use std::io::{self, BufReader, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::io::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::protocol::{error_reply, ok_reply, parse_request, read_line_bounded, Line, Request};
use super::MAX_LINE_BYTES;
use crate::run::{self, RunControl, RunOptions};

/// The most clients connected at once; one more is told so and closed.
pub const MAX_CLIENTS: usize = 16;

/// What `maglevd serve` is asked to do.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub socket: PathBuf,
    pub config: Option<PathBuf>,
    /// Where the runs' MCAP logs go (default: the config's log.dir).
    pub log_dir: Option<PathBuf>,
    /// Run the simulated bogie in lockstep instead of paced (tests, demos).
    pub lockstep: bool,
    pub seed: u64,
}

/// `$XDG_RUNTIME_DIR/maglevd.sock`, or `/tmp/maglevd-$UID.sock` without one.
pub fn default_socket_path() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d).join("maglevd.sock"),
        // SAFETY: getuid(2) has no preconditions and cannot fail.
        _ => PathBuf::from(format!("/tmp/maglevd-{}.sock", unsafe { libc::getuid() })),
    }
}

/// A connected client, identified by the kernel (SO_PEERCRED).
#[derive(Debug, Clone, Copy)]
struct Peer {
    id: u64,
    uid: u32,
    gid: u32,
    pid: i32,
}

impl Peer {
    fn json(&self) -> Value {
        json!({"id": self.id, "uid": self.uid, "gid": self.gid, "pid": self.pid})
    }
}

struct RunSlot {
    procedure: String,
    started_by: u64,
    started: Instant,
    /// `None` while the files are being prepared.
    control: Option<Arc<RunControl>>,
}

#[derive(Default)]
struct State {
    next_id: u64,
    clients: BTreeMap<u64, Peer>,
    controller: Option<u64>,
    run: Option<RunSlot>,
    last_run: Option<Value>,
    runs: u64,
    /// Set by an e-stop, cleared by the operator's acknowledge: no start until then.
    estop_latched: bool,
}

struct Shared {
    opts: ServeOptions,
    state: Mutex<State>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panicking client thread must not take the server down with it.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn peer_cred(s: &UnixStream) -> Option<(u32, u32, i32)> {
    // SAFETY: a zeroed ucred is valid; getsockopt writes at most `len` bytes into it.
    let mut cred: libc::ucred = unsafe { std::mem::zeroed() };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    let r = unsafe {
        libc::getsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (r == 0).then_some((cred.uid, cred.gid, cred.pid))
}

fn bind(path: &Path) -> io::Result<UnixListener> {
    if path.exists() {
        if UnixStream::connect(path).is_ok() {
            return Err(io::Error::new(
                io::ErrorKind::AddrInUse,
                format!("another server answers on {}", path.display()),
            ));
        }
        // A stale socket left by a server that died.
        std::fs::remove_file(path)?;
    }
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    let listener = UnixListener::bind(path)?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))?;
    Ok(listener)
}

/// Serves until `stop` is set (SIGINT/SIGTERM): then a run in progress is
/// aborted and waited for (its landing), and the socket file removed.
pub fn serve(opts: ServeOptions, stop: Arc<AtomicBool>) -> io::Result<()> {
    let listener = bind(&opts.socket)?;
    listener.set_nonblocking(true)?;
    tracing::info!(socket = %opts.socket.display(), lockstep = opts.lockstep, "maglevd serving");
    let socket = opts.socket.clone();
    let shared = Arc::new(Shared {
        opts,
        state: Mutex::new(State::default()),
    });
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => accept(&shared, stream),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10))
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                tracing::warn!("accept: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    tracing::info!("stopping: aborting any run and waiting for its landing");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        {
            let st = shared.lock();
            match &st.run {
                None => break,
                Some(slot) => {
                    if let Some(c) = &slot.control {
                        c.abort();
                    }
                }
            }
        }
        if Instant::now() > deadline {
            tracing::error!("the run did not end within 60 s of the abort");
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = std::fs::remove_file(&socket);
    Ok(())
}

fn accept(shared: &Arc<Shared>, stream: UnixStream) {
    if stream.set_nonblocking(false).is_err() {
        return;
    }
    let (uid, gid, pid) = peer_cred(&stream).unwrap_or((u32::MAX, u32::MAX, -1));
    let peer = {
        let mut st = shared.lock();
        if st.clients.len() >= MAX_CLIENTS {
            None
        } else {
            st.next_id += 1;
            let peer = Peer {
                id: st.next_id,
                uid,
                gid,
                pid,
            };
            st.clients.insert(peer.id, peer);
            Some(peer)
        }
    };
    let Some(peer) = peer else {
        let mut s = stream;
        let _ = write_reply(
            &mut s,
            &error_reply(None, format!("too many clients (at most {MAX_CLIENTS})")),
        );
        return;
    };
    tracing::info!(client = peer.id, uid, pid, "client connected");
    let shared = Arc::clone(shared);
    let spawned = std::thread::Builder::new()
        .name(format!("maglevd-client-{}", peer.id))
        .spawn({
            let shared = Arc::clone(&shared);
            move || {
                client(&shared, peer, stream);
                disconnect(&shared, peer.id);
            }
        });
    if spawned.is_err() {
        disconnect(&shared, peer.id);
    }
}

fn disconnect(shared: &Shared, id: u64) {
    let mut st = shared.lock();
    st.clients.remove(&id);
    if st.controller == Some(id) {
        // Losing the operator during a run is an interlock: the run aborts
        // into a controlled landing. Control is released either way.
        st.controller = None;
        match &st.run {
            Some(RunSlot {
                control: Some(c),
                procedure,
                ..
            }) => {
                c.abort();
                tracing::warn!(client = id, %procedure, "the operator disconnected during a run: aborting, landing");
            }
            _ => tracing::warn!(client = id, "the operator disconnected: control released"),
        }
    }
    tracing::info!(client = id, "client disconnected");
}

fn write_reply(w: &mut impl Write, reply: &Value) -> io::Result<()> {
    let mut line = serde_json::to_vec(reply).unwrap_or_else(|_| b"{}".to_vec());
    line.push(b'\n');
    w.write_all(&line)?;
    w.flush()
}

fn client(shared: &Arc<Shared>, peer: Peer, stream: UnixStream) {
    let Ok(mut out) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::new(stream);
    let mut buf = Vec::with_capacity(1024);
    loop {
        let reply = match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES) {
            Ok(Line::Eof) | Err(_) => return,
            Ok(Line::TooLong) => error_reply(
                None,
                format!("request line longer than {MAX_LINE_BYTES} bytes: discarded"),
            ),
            Ok(Line::Line) => {
                if buf.iter().all(u8::is_ascii_whitespace) {
                    continue;
                }
                let (id, req) = parse_request(&buf);
                match req {
                    Ok(req) => handle(shared, peer, id, req),
                    Err(e) => error_reply(id, e),
                }
            }
        };
        if write_reply(&mut out, &reply).is_err() {
            return;
        }
    }
}

fn holder_text(st: &State, id: u64) -> String {
    match st.clients.get(&id) {
        Some(p) => format!("client {} (uid {}, pid {})", p.id, p.uid, p.pid),
        None => format!("client {id}"),
    }
}

/// Refuses an operator's request from a client without control.
fn require_control(st: &State, peer: Peer, what: &str) -> Result<(), String> {
    match st.controller {
        Some(c) if c == peer.id => Ok(()),
        Some(c) => Err(format!(
            "{what} refused: you observe; {} holds control",
            holder_text(st, c)
        )),
        None => Err(format!(
            "{what} refused: you observe; take_control first (nobody holds it)"
        )),
    }
}

fn status(st: &State, peer: Peer) -> Value {
    json!({
        "you": peer.json(),
        "you_control": st.controller == Some(peer.id),
        "controller": st.controller.and_then(|c| st.clients.get(&c)).map(Peer::json),
        "clients": st.clients.values().map(Peer::json).collect::<Vec<_>>(),
        "run": st.run.as_ref().map(|r| json!({
            "procedure": r.procedure,
            "started_by": r.started_by,
            "elapsed_s": r.started.elapsed().as_secs_f64(),
            "preparing": r.control.is_none(),
        })),
        "runs": st.runs,
        "last_run": st.last_run,
        "estop_latched": st.estop_latched,
    })
}

fn handle(shared: &Arc<Shared>, peer: Peer, id: Option<Value>, req: Request) -> Value {
    let result = match req {
        Request::Status => Ok(status(&shared.lock(), peer)),
        Request::Procedures => procedures(&shared.opts),
        Request::TakeControl => {
            let mut st = shared.lock();
            match st.controller {
                Some(c) if c != peer.id => Err(format!(
                    "control is held by {}; it must release_control first",
                    holder_text(&st, c)
                )),
                _ => {
                    st.controller = Some(peer.id);
                    tracing::info!(client = peer.id, uid = peer.uid, "control taken");
                    Ok(json!({"you_control": true}))
                }
            }
        }
        Request::ReleaseControl => {
            let mut st = shared.lock();
            if st.controller == Some(peer.id) {
                st.controller = None;
                tracing::info!(client = peer.id, "control released");
                Ok(json!({"you_control": false}))
            } else {
                Err("release_control refused: you do not hold control".into())
            }
        }
        Request::Start { procedure } => start(shared, peer, procedure),
        Request::Abort => {
            let st = shared.lock();
            require_control(&st, peer, "abort").and_then(|()| match &st.run {
                Some(RunSlot {
                    control: Some(c),
                    procedure,
                    ..
                }) => {
                    c.abort();
                    tracing::warn!(client = peer.id, "abort requested");
                    Ok(json!({"aborting": procedure}))
                }
                Some(_) => Err("the run is still being prepared; try again".into()),
                None => Err("abort: no run in progress".into()),
            })
        }
        Request::EStop => {
            // Open to every client: safety first.
            let mut st = shared.lock();
            st.estop_latched = true;
            let running = match &st.run {
                Some(RunSlot {
                    control: Some(c), ..
                }) => {
                    c.estop();
                    true
                }
                _ => false,
            };
            tracing::warn!(
                client = peer.id,
                uid = peer.uid,
                pid = peer.pid,
                "software e-stop"
            );
            Ok(json!({"estop": true, "run_stopped": running}))
        }
        Request::Acknowledge => {
            let mut st = shared.lock();
            require_control(&st, peer, "acknowledge").map(|()| {
                st.estop_latched = false;
                if let Some(RunSlot {
                    control: Some(c), ..
                }) = &st.run
                {
                    c.acknowledge();
                }
                json!({"estop_latched": false})
            })
        }
        Request::SubscribeTelemetry { .. } => {
            Err("subscribe_telemetry is not implemented yet in this version of maglevd".into())
        }
    };
    match result {
        Ok(v) => ok_reply(id, v),
        Err(e) => error_reply(id, e),
    }
}

fn procedures(opts: &ServeOptions) -> Result<Value, String> {
    let text = run::procedures(opts.config.as_deref()).map_err(|e| e.to_string())?;
    let list: Vec<Value> = text
        .lines()
        .filter_map(|l| {
            let (name, desc) = l.split_once(char::is_whitespace).unwrap_or((l, ""));
            (!name.is_empty()).then(|| json!({"name": name, "description": desc.trim()}))
        })
        .collect();
    Ok(json!({ "procedures": list }))
}

fn start(shared: &Arc<Shared>, peer: Peer, procedure: String) -> Result<Value, String> {
    {
        let mut st = shared.lock();
        require_control(&st, peer, "start")?;
        if st.estop_latched {
            return Err("start refused: the e-stop is latched; acknowledge first".into());
        }
        if let Some(r) = &st.run {
            return Err(format!("start refused: {} is running", r.procedure));
        }
        st.run = Some(RunSlot {
            procedure: procedure.clone(),
            started_by: peer.id,
            started: Instant::now(),
            control: None,
        });
    }
    let o = &shared.opts;
    let mut opts = RunOptions::new(&procedure);
    opts.config = o.config.clone();
    opts.log_dir = o.log_dir.clone();
    opts.paced = !o.lockstep;
    opts.seed = o.seed;
    // The files are checked here, so that a bad name is this reply's error.
    let prepared = match run::prepare(&opts) {
        Ok(p) => p,
        Err(e) => {
            shared.lock().run = None;
            return Err(format!("start refused: {e}"));
        }
    };
    let control = Arc::new(RunControl::default());
    {
        let mut st = shared.lock();
        if let Some(slot) = &mut st.run {
            slot.control = Some(Arc::clone(&control));
            // An e-stop pressed while the files were read stops this run at once.
            if st.estop_latched {
                control.estop();
            }
        }
    }
    let worker = Arc::clone(shared);
    let spawned = std::thread::Builder::new()
        .name("maglevd-run".into())
        .spawn(move || {
            let result = run::execute_controlled(&opts, prepared, None, Some(control));
            let last = match result {
                Ok(report) => {
                    let mut j = report.summary_json();
                    j["error"] = Value::Null;
                    j
                }
                Err(e) => {
                    json!({"procedure": opts.procedure, "succeeded": false, "error": e.to_string()})
                }
            };
            tracing::info!(result = %last, "run ended");
            let mut st = worker.lock();
            st.run = None;
            st.runs += 1;
            st.last_run = Some(last);
        });
    match spawned {
        Ok(_) => {
            tracing::info!(client = peer.id, %procedure, "run started");
            Ok(json!({"started": procedure}))
        }
        Err(e) => {
            shared.lock().run = None;
            Err(format!("start failed: cannot spawn the run's thread: {e}"))
        }
    }
}
