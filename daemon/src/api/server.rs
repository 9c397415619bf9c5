//! `maglevd serve`: the Unix socket server. One thread accepts, one thread
//! per client (at most [`MAX_CLIENTS`]) reads requests and writes replies,
//! one worker thread at a time runs a procedure with the existing run
//! machinery ([`crate::run::execute_controlled`]), its abort, e-stop and
//! acknowledgement relayed through a [`RunControl`] into the loop's command
//! ring. Roles: every client observes; one client at a time holds control
//! (the operator) and only it may start, abort and acknowledge. The e-stop
//! is open to every client.
//!
//! Each client has a writer thread fed by a bounded queue of lines
//! ([`CLIENT_QUEUE_LINES`]): replies wait for room, telemetry does not (a
//! client whose queue is full is dropped, see [`super::telemetry`]).
//! Opt-in TCP on 127.0.0.1 (`--tcp PORT --token-file FILE`): the first line
//! must be `{"v":1,"req":"auth","token":"..."}`.

use std::collections::BTreeMap;
use std::io::{self, BufReader, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::io::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::protocol::{error_reply, ok_reply, parse_request, read_line_bounded, Line, Request};
use super::telemetry::{stage_plan, Hub, CLIENT_QUEUE_LINES, TAP_EVENTS, TAP_SAMPLES};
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
    /// Also listen on 127.0.0.1:PORT (0: any free port, see `status`),
    /// clients authenticating with the token in `token_file`.
    pub tcp_port: Option<u16>,
    pub token_file: Option<PathBuf>,
    /// `--group NAME`: only root and this group's members (primary or
    /// supplementary) may take control over the Unix socket; others observe.
    pub group: Option<String>,
}

/// A group resolved at startup (`getgrnam`): its id and listed members.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Group {
    pub name: String,
    pub gid: u32,
    pub members: Vec<String>,
}

/// Looks `name` up in the group database; an unknown name is an error
/// that says so in one sentence.
pub fn lookup_group(name: &str) -> io::Result<Group> {
    let bad = || {
        io::Error::new(
            io::ErrorKind::NotFound,
            format!("there is no group named `{name}` on this machine (--group)"),
        )
    };
    let c = std::ffi::CString::new(name).map_err(|_| bad())?;
    // SAFETY: getgrnam returns null or a pointer to a static entry, read at
    // once and copied; serve calls this before it starts any thread.
    unsafe {
        let g = libc::getgrnam(c.as_ptr());
        if g.is_null() {
            return Err(bad());
        }
        let mut members = Vec::new();
        let mut m = (*g).gr_mem;
        while !m.is_null() && !(*m).is_null() {
            members.push(std::ffi::CStr::from_ptr(*m).to_string_lossy().into_owned());
            m = m.add(1);
        }
        Ok(Group {
            name: name.to_string(),
            gid: (*g).gr_gid,
            members,
        })
    }
}

/// Whether a Unix peer may hold control under `--group`: root, or the
/// group among its primary and supplementary groups, or its user name in
/// the group's member list.
pub fn group_allows(
    group: &Group,
    uid: u32,
    gid: u32,
    supplementary: &[u32],
    user: Option<&str>,
) -> bool {
    uid == 0
        || gid == group.gid
        || supplementary.contains(&group.gid)
        || user.is_some_and(|u| group.members.iter().any(|m| m == u))
}

/// The peer's supplementary groups (Linux SO_PEERGROUPS), empty if refused.
fn peer_groups(s: &UnixStream) -> Vec<u32> {
    const SO_PEERGROUPS: libc::c_int = 59;
    let mut groups = vec![0u32; 256];
    let mut len = (groups.len() * 4) as libc::socklen_t;
    // SAFETY: the buffer holds `len` bytes; the kernel writes at most that many.
    let r = unsafe {
        libc::getsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            SO_PEERGROUPS,
            groups.as_mut_ptr().cast(),
            &mut len,
        )
    };
    if r != 0 {
        return Vec::new();
    }
    groups.truncate(len as usize / 4);
    groups
}

/// The user name of `uid` (getpwuid_r), if it has one.
fn user_name(uid: u32) -> Option<String> {
    let mut buf = vec![0 as libc::c_char; 4096];
    // SAFETY: a zeroed passwd is valid; getpwuid_r writes into it and `buf`.
    let mut pw: libc::passwd = unsafe { std::mem::zeroed() };
    let mut out: *mut libc::passwd = std::ptr::null_mut();
    let r = unsafe { libc::getpwuid_r(uid, &mut pw, buf.as_mut_ptr(), buf.len(), &mut out) };
    if r != 0 || out.is_null() || pw.pw_name.is_null() {
        return None;
    }
    // SAFETY: pw_name points into `buf`, NUL-terminated.
    Some(
        unsafe { std::ffi::CStr::from_ptr(pw.pw_name) }
            .to_string_lossy()
            .into_owned(),
    )
}

/// How long a TCP client has to send its `auth` line.
pub const AUTH_TIMEOUT: Duration = Duration::from_secs(10);

/// A client's connection: the Unix socket or an authenticated TCP one.
enum Stream {
    Unix(UnixStream),
    Tcp(TcpStream),
}

impl Stream {
    fn try_clone(&self) -> io::Result<Stream> {
        Ok(match self {
            Stream::Unix(s) => Stream::Unix(s.try_clone()?),
            Stream::Tcp(s) => Stream::Tcp(s.try_clone()?),
        })
    }
    fn shutdown(&self) {
        let _ = match self {
            Stream::Unix(s) => s.shutdown(Shutdown::Both),
            Stream::Tcp(s) => s.shutdown(Shutdown::Both),
        };
    }
}

impl Read for Stream {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Stream::Unix(s) => s.read(buf),
            Stream::Tcp(s) => s.read(buf),
        }
    }
}

impl Write for Stream {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Stream::Unix(s) => s.write(buf),
            Stream::Tcp(s) => s.write(buf),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        match self {
            Stream::Unix(s) => s.flush(),
            Stream::Tcp(s) => s.flush(),
        }
    }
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
    /// A TCP client's address (no kernel credentials: uid, gid, pid are null).
    tcp: Option<SocketAddr>,
    /// Under `--group`: whether this peer may take control.
    may_control: bool,
}

impl Peer {
    fn json(&self) -> Value {
        match self.tcp {
            None => json!({"id": self.id, "uid": self.uid, "gid": self.gid, "pid": self.pid}),
            Some(a) => json!({"id": self.id, "uid": null, "gid": null, "pid": null,
                              "tcp": a.to_string()}),
        }
    }
}

struct RunSlot {
    procedure: String,
    started_by: u64,
    started: Instant,
    /// `None` while the files are being prepared.
    control: Option<Arc<RunControl>>,
    /// What `set_gap` may ask for: (lowest, highest, the text naming them).
    gap_range: Option<(f64, f64, String)>,
    /// The procedure's stages ([`stage_plan`]), once its files are read.
    stages: Option<Value>,
}

#[derive(Default)]
struct State {
    next_id: u64,
    clients: BTreeMap<u64, Peer>,
    controller: Option<u64>,
    run: Option<RunSlot>,
    last_run: Option<Value>,
    runs: u64,
    /// Set at boot and by an e-stop, cleared by the operator's acknowledge:
    /// no start until then (the daemon starts faulted, SAFETY.md).
    estop_latched: bool,
    /// What set the latch: `boot` (the server started: after a crash the
    /// bench may have tripped) or `estop`.
    latched_by: &'static str,
    /// The TCP port listened on, if any.
    tcp_port: Option<u16>,
}

struct Shared {
    opts: ServeOptions,
    state: Mutex<State>,
    hub: Hub,
    /// The TCP clients' token.
    token: Option<Vec<u8>>,
    /// `--group`, resolved.
    group: Option<Group>,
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
/// The token in `path`, trimmed; refused when empty.
fn read_token(path: &Path) -> io::Result<Vec<u8>> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        io::Error::new(
            e.kind(),
            format!("cannot read the token file {}: {e}", path.display()),
        )
    })?;
    let token = text.trim();
    if token.is_empty() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("the token file {} is empty", path.display()),
        ));
    }
    if let Ok(m) = std::fs::metadata(path) {
        if m.permissions().mode() & 0o077 != 0 {
            tracing::warn!(file = %path.display(), "the token file is readable by others than its owner");
        }
    }
    Ok(token.as_bytes().to_vec())
}

/// Compares without an early exit on the first differing byte.
fn token_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = (a.len() != b.len()) as u8;
    for (i, x) in a.iter().enumerate() {
        diff |= x ^ b.get(i).copied().unwrap_or(!x);
    }
    diff == 0
}

/// With `[realtime] cpu` in the config, the accept loop and every thread
/// it spawns (clients, runs, logger, telemetry) stay off the loop's CPU
/// (`crate::affinity`). A config that does not load is left to the runs,
/// whose preflight names the error.
fn keep_off_the_loops_cpu(config: Option<&Path>) {
    let path = config.map_or_else(crate::config::default_config_path, Path::to_path_buf);
    let Ok((config, _)) = crate::config::Config::load(&path) else {
        return;
    };
    if let Some(cpu) = config.realtime.cpu {
        if let Err(e) = crate::affinity::keep_current_thread_off(cpu) {
            tracing::warn!("cannot keep the API's threads off the loop's CPU {cpu}: {e}");
        }
    }
}

/// Serves until `stop` is set (SIGINT/SIGTERM): then a run in progress is
/// aborted and waited for (its landing), and the socket file removed.
pub fn serve(opts: ServeOptions, stop: Arc<AtomicBool>) -> io::Result<()> {
    keep_off_the_loops_cpu(opts.config.as_deref());
    let group = opts.group.as_deref().map(lookup_group).transpose()?;
    let (token, tcp) = match opts.tcp_port {
        None => (None, None),
        Some(port) => {
            let Some(file) = &opts.token_file else {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    "--tcp needs --token-file",
                ));
            };
            let token = read_token(file)?;
            let l = TcpListener::bind(("127.0.0.1", port))?;
            l.set_nonblocking(true)?;
            (Some(token), Some(l))
        }
    };
    let listener = bind(&opts.socket)?;
    listener.set_nonblocking(true)?;
    let tcp_port = tcp
        .as_ref()
        .and_then(|l| l.local_addr().ok())
        .map(|a| a.port());
    tracing::info!(socket = %opts.socket.display(), tcp_port, lockstep = opts.lockstep, "maglevd serving");
    let socket = opts.socket.clone();
    let shared = Arc::new(Shared {
        opts,
        state: Mutex::new(State {
            tcp_port,
            estop_latched: true,
            latched_by: "boot",
            ..State::default()
        }),
        hub: Hub::default(),
        token,
        group,
    });
    while !stop.load(Ordering::Relaxed) {
        let mut idle = true;
        match listener.accept() {
            Ok((stream, _)) => {
                idle = false;
                accept(&shared, stream)
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                tracing::warn!("accept: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        if let Some(l) = &tcp {
            match l.accept() {
                Ok((stream, addr)) => {
                    idle = false;
                    accept_tcp(&shared, stream, addr)
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    tracing::warn!("tcp accept: {e}");
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
        if idle {
            std::thread::sleep(Duration::from_millis(10));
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
    let may_control = match &shared.group {
        None => true,
        Some(g) => {
            group_allows(g, uid, gid, &peer_groups(&stream), None)
                || group_allows(g, uid, gid, &[], user_name(uid).as_deref())
        }
    };
    let stream = Stream::Unix(stream);
    let Ok(reader) = stream.try_clone() else {
        return;
    };
    register(
        shared,
        stream,
        BufReader::new(reader),
        (uid, gid, pid),
        None,
        may_control,
    );
}

/// A TCP client: its first line must authenticate it (within [`AUTH_TIMEOUT`]).
fn accept_tcp(shared: &Arc<Shared>, stream: TcpStream, addr: SocketAddr) {
    let shared = Arc::clone(shared);
    let _ = std::thread::Builder::new()
        .name("maglevd-auth".into())
        .spawn(move || {
            if stream.set_nonblocking(false).is_err()
                || stream.set_read_timeout(Some(AUTH_TIMEOUT)).is_err()
            {
                return;
            }
            let _ = stream.set_nodelay(true);
            let Ok(r) = stream.try_clone() else {
                return;
            };
            let mut reader = BufReader::new(Stream::Tcp(r));
            let mut out = Stream::Tcp(stream);
            let mut buf = Vec::with_capacity(256);
            let refusal = match read_line_bounded(&mut reader, &mut buf, 4096) {
                Ok(Line::Line) => match parse_request(&buf) {
                    (_, Ok(Request::Auth { token })) => {
                        let expected = shared.token.as_deref().unwrap_or_default();
                        if token_eq(token.as_bytes(), expected) {
                            None
                        } else {
                            Some("authentication failed: wrong token")
                        }
                    }
                    _ => Some("authentication required: the first line must be {\"v\":1,\"req\":\"auth\",\"token\":\"...\"}"),
                },
                Ok(Line::TooLong) => Some("authentication required: the first line is too long"),
                Ok(Line::Eof) | Err(_) => Some("authentication required: no auth line in time"),
            };
            if let Some(why) = refusal {
                tracing::warn!(%addr, why, "tcp client refused");
                let _ = write_reply(&mut out, &error_reply(None, why));
                out.shutdown();
                return;
            }
            if let Stream::Tcp(s) = &out {
                if s.set_read_timeout(None).is_err() {
                    return;
                }
            }
            let _ = write_reply(&mut out, &ok_reply(None, json!({"authenticated": true})));
            // TCP clients authenticate by the token; the group is a Unix-socket rule.
            register(&shared, out, reader, (u32::MAX, u32::MAX, -1), Some(addr), true);
        });
}

fn register(
    shared: &Arc<Shared>,
    stream: Stream,
    reader: BufReader<Stream>,
    (uid, gid, pid): (u32, u32, i32),
    tcp: Option<SocketAddr>,
    may_control: bool,
) {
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
                tcp,
                may_control,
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
                client(&shared, peer, stream, reader);
                disconnect(&shared, peer.id);
            }
        });
    if spawned.is_err() {
        disconnect(&shared, peer.id);
    }
}

fn disconnect(shared: &Shared, id: u64) {
    shared.hub.unsubscribe(id);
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

fn encode(reply: &Value) -> Vec<u8> {
    let mut line = serde_json::to_vec(reply).unwrap_or_else(|_| b"{}".to_vec());
    line.push(b'\n');
    line
}

/// The client's writer: lines from its queue to its socket, flushed when
/// the queue is empty; on a write error the connection is shut down.
fn writer(out: Stream, lines: Receiver<Vec<u8>>) {
    let mut w = io::BufWriter::with_capacity(64 * 1024, out);
    while let Ok(line) = lines.recv() {
        let mut ok = w.write_all(&line).is_ok();
        while ok {
            match lines.try_recv() {
                Ok(l) => ok = w.write_all(&l).is_ok(),
                Err(_) => break,
            }
        }
        if !ok || w.flush().is_err() {
            w.get_ref().shutdown();
            return;
        }
    }
}

fn client(shared: &Arc<Shared>, peer: Peer, stream: Stream, mut reader: BufReader<Stream>) {
    let Ok(kill) = stream.try_clone() else {
        return;
    };
    let (tx, rx): (SyncSender<Vec<u8>>, _) = sync_channel(CLIENT_QUEUE_LINES);
    if std::thread::Builder::new()
        .name(format!("maglevd-client-{}-w", peer.id))
        .spawn(move || writer(stream, rx))
        .is_err()
    {
        return;
    }
    let kill = Arc::new(kill);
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
                    Ok(Request::SubscribeTelemetry { rate_hz, events }) => {
                        // The reply goes first, then the stream's lines.
                        let reply = ok_reply(
                            id,
                            json!({"subscribed": {"rate_hz": rate_hz, "events": events}}),
                        );
                        if tx.send(encode(&reply)).is_err() {
                            return;
                        }
                        let k = Arc::clone(&kill);
                        shared.hub.subscribe(
                            peer.id,
                            rate_hz,
                            events,
                            tx.clone(),
                            Box::new(move || k.shutdown()),
                        );
                        tracing::info!(client = peer.id, rate_hz, events, "telemetry subscribed");
                        continue;
                    }
                    Ok(req) => handle(shared, peer, id, req),
                    Err(e) => error_reply(id, e),
                }
            }
        };
        if tx.send(encode(&reply)).is_err() {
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
            "stages": r.stages,
        })),
        "runs": st.runs,
        "last_run": st.last_run,
        "estop_latched": st.estop_latched,
        "latched_by": st.estop_latched.then_some(st.latched_by),
        "tcp_port": st.tcp_port,
        "you_may_control": peer.may_control,
    })
}

fn handle(shared: &Arc<Shared>, peer: Peer, id: Option<Value>, req: Request) -> Value {
    let result = match req {
        Request::Status => Ok(status(&shared.lock(), peer)),
        Request::Procedures => procedures(&shared.opts),
        Request::TakeControl => {
            let mut st = shared.lock();
            let group = shared.group.as_ref().filter(|_| !peer.may_control);
            match st.controller {
                _ if group.is_some() => Err(format!(
                    "take_control refused: you may only observe; control is for root and \
                     the members of the group `{}` (gid {}), and uid {} is not one",
                    group.map_or("", |g| g.name.as_str()),
                    group.map_or(0, |g| g.gid),
                    peer.uid
                )),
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
            st.latched_by = "estop";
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
        Request::SetGap { gap_m, magnet } => {
            let st = shared.lock();
            require_control(&st, peer, "set_gap").and_then(|()| match &st.run {
                Some(RunSlot {
                    control: Some(c),
                    gap_range: Some((lo, hi, why)),
                    ..
                }) => {
                    if gap_m < *lo {
                        Err(format!(
                            "set_gap refused: {gap_m} m is below the lower limit {lo} m ({why})"
                        ))
                    } else if gap_m > *hi {
                        Err(format!(
                            "set_gap refused: {gap_m} m is above the upper limit {hi} m ({why})"
                        ))
                    } else {
                        c.set_gap(magnet.unwrap_or(0), gap_m);
                        tracing::info!(client = peer.id, gap_m, ?magnet, "set_gap");
                        Ok(json!({
                            "set_gap": {"gap_m": gap_m, "magnet": magnet},
                            "applies": "in the hold only (ignored in other stages), ramped",
                            "rate_m_s": crate::rt::SET_GAP_RATE_M_S,
                        }))
                    }
                }
                Some(_) => Err("the run is still being prepared; try again".into()),
                None => Err("set_gap: no run in progress".into()),
            })
        }
        Request::SubscribeTelemetry { .. } => unreachable!("handled by the client's loop"),
        Request::UnsubscribeTelemetry => {
            Ok(json!({"unsubscribed": shared.hub.unsubscribe(peer.id)}))
        }
        Request::Auth { .. } => Err(match peer.tcp {
            Some(_) => "auth: this connection is already authenticated",
            None => "auth is for TCP connections; the Unix socket needs none",
        }
        .into()),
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
            return Err(if st.latched_by == "boot" {
                "start refused: maglevd starts faulted (a crash may have tripped the bench); acknowledge first"
            } else {
                "start refused: the e-stop is latched; acknowledge first"
            }
            .into());
        }
        if let Some(r) = &st.run {
            return Err(format!("start refused: {} is running", r.procedure));
        }
        st.run = Some(RunSlot {
            procedure: procedure.clone(),
            started_by: peer.id,
            started: Instant::now(),
            control: None,
            gap_range: None,
            stages: None,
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
    let loop_rate_hz = prepared.config.rt_loop.rate_hz;
    let stages = stage_plan(&prepared.procedure.file.value);
    let (tap, tap_reader) = crate::logger::tap(TAP_SAMPLES, TAP_EVENTS);
    {
        let mut st = shared.lock();
        if let Some(slot) = &mut st.run {
            slot.control = Some(Arc::clone(&control));
            slot.stages = Some(stages.clone());
            let plan = crate::rt::Plan::new(&prepared.procedure.file.value, &prepared.params);
            let (lo, hi) = plan.set_gap_range();
            let margin = plan.file.hold.max_gap_error_m;
            slot.gap_range = Some((
                lo,
                hi,
                format!(
                    "the limits are gap.min_safe_m {} + hold.max_gap_error_m {margin} = {lo} m \
                     and gap.max_safe_m {} - hold.max_gap_error_m {margin} = {hi} m",
                    plan.min_safe_m, plan.max_safe_m
                ),
            ));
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
            let feeder = Arc::clone(&worker);
            let telemetry = std::thread::Builder::new()
                .name("maglevd-telemetry".into())
                .spawn(move || feeder.hub.feed(tap_reader, loop_rate_hz));
            let result = run::execute_tapped(&opts, prepared, None, Some(control), Some(tap));
            if let Ok(t) = telemetry {
                let _ = t.join();
            }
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
            Ok(json!({"started": procedure, "stages": stages}))
        }
        Err(e) => {
            shared.lock().run = None;
            Err(format!("start failed: cannot spawn the run's thread: {e}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_group_rule_admits_root_members_and_no_one_else() {
        let g = Group {
            name: "bench".into(),
            gid: 4242,
            members: vec!["ada".into()],
        };
        assert!(group_allows(&g, 0, 0, &[], None), "root");
        assert!(group_allows(&g, 1000, 4242, &[], None), "primary group");
        assert!(
            group_allows(&g, 1000, 100, &[27, 4242], None),
            "supplementary"
        );
        assert!(
            group_allows(&g, 1000, 100, &[], Some("ada")),
            "listed member"
        );
        assert!(!group_allows(&g, 1000, 100, &[27], Some("bob")), "outsider");
        assert!(!group_allows(&g, 1000, 100, &[], None), "outsider, no name");
    }

    #[test]
    fn group_lookup_finds_our_primary_group_and_names_an_unknown_one() {
        // SAFETY: getgid has no preconditions; getgrgid's static entry is copied at once.
        let (gid, name) = unsafe {
            let gid = libc::getgid();
            let g = libc::getgrgid(gid);
            assert!(!g.is_null(), "our primary group has an entry");
            (
                gid,
                std::ffi::CStr::from_ptr((*g).gr_name)
                    .to_string_lossy()
                    .into_owned(),
            )
        };
        assert_eq!(lookup_group(&name).unwrap().gid, gid);
        let e = lookup_group("no-such-group-maglevd").unwrap_err();
        assert_eq!(
            e.to_string(),
            "there is no group named `no-such-group-maglevd` on this machine (--group)"
        );
    }
}
