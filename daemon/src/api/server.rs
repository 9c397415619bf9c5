//! `maglevd serve`: the operator API's network side on tokio (DESIGN.md).
//! A multi-threaded runtime of [`RUNTIME_WORKERS`] threads (and at most
//! [`BLOCKING_THREADS`] for file reading) runs one accept task for the
//! Unix socket and the opt-in TCP listener, a task per connection
//! ([`super::connection`]), the session task ([`super::session`]) and
//! the telemetry hub ([`super::telemetry::Hub`]). A run goes on its own
//! threads (the loop's behind its rings, the logger's), as `maglevd run`
//! runs it. Threads and file descriptors do not grow with the clients:
//! every connection is a task, and the connections are bounded
//! ([`super::admission`]).
//!
//! Roles: every client observes; one client at a time holds control (the
//! operator) and only it may start, abort, acknowledge and set the gap.
//! The e-stop is open to every client, before admission too.

use std::io;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{mpsc, oneshot};

use super::admission::{AuthLimiter, Bucket, Limits, PendingPool};
use super::connection::{self, Ctx, Ticket};
use super::estop::EStop;
use super::session::{Session, ToSession};
use super::socket::{bind, lookup_group};
use super::telemetry::Hub;

/// The runtime's worker threads: the network side's whole share of CPUs.
pub const RUNTIME_WORKERS: usize = 2;
/// The most threads reading files at once (`start`'s preparation,
/// `procedures`, user-name lookups).
pub const BLOCKING_THREADS: usize = 2;
/// How often the stop flag (SIGINT/SIGTERM) is looked at.
const STOP_POLL: Duration = Duration::from_millis(50);
/// How long a run has to land after the stop's abort.
const LANDING_WAIT: Duration = Duration::from_secs(60);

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
    /// `--group NAME`: the socket's group (its members may connect), and
    /// only root and this group's members may take control.
    pub group: Option<String>,
    /// The server's bounds.
    pub limits: Limits,
}

impl ServeOptions {
    /// The defaults for a socket at `socket`.
    pub fn new(socket: PathBuf) -> Self {
        Self {
            socket,
            config: None,
            log_dir: None,
            lockstep: false,
            seed: 1,
            tcp_port: None,
            token_file: None,
            group: None,
            limits: Limits::default(),
        }
    }
}

/// The token in `path`, trimmed; refused when empty.
fn read_token(path: &Path) -> io::Result<Vec<u8>> {
    use std::os::unix::fs::PermissionsExt;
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

/// With `[realtime] cpu` in the config, the loop's CPU: the runtime's
/// threads and everything they spawn (runs, logger) stay off it
/// (`crate::affinity`). A config that does not load is left to the runs,
/// whose preflight names the error. The config's weakened safety
/// reactions are warned about here, at the server's start, and again at
/// every run's.
fn loops_cpu(config: Option<&Path>) -> Option<usize> {
    let path = config.map_or_else(crate::config::default_config_path, Path::to_path_buf);
    let (config, _) = crate::config::Config::load(&path).ok()?;
    for w in config.weakened_safety() {
        tracing::warn!(config = %path.display(), "weakened safety reaction: {w}");
    }
    config.realtime.cpu
}

fn keep_off(cpu: Option<usize>) {
    if let Some(cpu) = cpu {
        if let Err(e) = crate::affinity::keep_current_thread_off(cpu) {
            tracing::warn!("cannot keep the API's threads off the loop's CPU {cpu}: {e}");
        }
    }
}

/// Serves until `stop` is set (SIGINT/SIGTERM): then a run in progress is
/// aborted and waited for (its landing), and the socket file removed.
pub fn serve(opts: ServeOptions, stop: Arc<AtomicBool>) -> io::Result<()> {
    let cpu = loops_cpu(opts.config.as_deref());
    keep_off(cpu);
    let group = opts.group.as_deref().map(lookup_group).transpose()?;
    let token = match (&opts.tcp_port, &opts.token_file) {
        (None, _) => None,
        (Some(_), Some(file)) => Some(read_token(file)?),
        (Some(_), None) => {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "--tcp needs --token-file",
            ))
        }
    };
    let tcp = match opts.tcp_port {
        None => None,
        Some(port) => {
            let l = std::net::TcpListener::bind(("127.0.0.1", port))?;
            l.set_nonblocking(true)?;
            Some(l)
        }
    };
    let listener = bind(&opts.socket, group.as_ref().map(|g| g.gid))?;
    listener.set_nonblocking(true)?;
    deepen_backlog(&listener);
    if let Some(l) = &tcp {
        deepen_backlog(l);
    }
    let ours = std::fs::metadata(&opts.socket).map(|m| (m.dev(), m.ino()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(RUNTIME_WORKERS)
        .max_blocking_threads(BLOCKING_THREADS)
        .thread_name("maglevd-api")
        .on_thread_start(move || keep_off(cpu))
        .enable_io()
        .enable_time()
        .build()?;
    let socket = opts.socket.clone();
    let result = runtime.block_on(serve_on(opts, group, token, listener, tcp, stop));
    // The socket goes only if it is still ours (not a newer server's).
    if std::fs::metadata(&socket).is_ok_and(|m| (m.dev(), m.ino()) == ours) {
        let _ = std::fs::remove_file(&socket);
    }
    runtime.shutdown_timeout(Duration::from_secs(1));
    result
}

async fn serve_on(
    opts: ServeOptions,
    group: Option<super::socket::Group>,
    token: Option<Vec<u8>>,
    listener: std::os::unix::net::UnixListener,
    tcp: Option<std::net::TcpListener>,
    stop: Arc<AtomicBool>,
) -> io::Result<()> {
    let unix = tokio::net::UnixListener::from_std(listener)?;
    let tcp = tcp.map(tokio::net::TcpListener::from_std).transpose()?;
    let tcp_port = tcp
        .as_ref()
        .and_then(|l| l.local_addr().ok())
        .map(|a| a.port());
    tracing::info!(socket = %opts.socket.display(), tcp_port, lockstep = opts.lockstep, "maglevd serving");
    let limits = opts.limits;
    let estop = Arc::new(EStop::new());
    let hub = Hub::spawn(estop.watch());
    let (session_tx, session_rx) = mpsc::channel(256);
    let session = Session::new(
        opts,
        group.clone(),
        Arc::clone(&estop),
        hub.clone(),
        session_tx.clone(),
        tcp_port,
    );
    tokio::spawn(session.serve(session_rx));
    let ctx = Arc::new(Ctx {
        limits,
        estop,
        hub,
        session: session_tx.clone(),
        token,
        auth: AuthLimiter::new(&limits),
        group,
    });
    let (stopped_tx, stopped_rx) = oneshot::channel::<()>();
    tokio::spawn(async move {
        while !stop.load(Ordering::Relaxed) {
            tokio::time::sleep(STOP_POLL).await;
        }
        let _ = stopped_tx.send(());
    });
    accept(&ctx, &unix, tcp.as_ref(), stopped_rx).await;
    drop(unix);
    drop(tcp);
    tracing::info!("stopping: aborting any run and waiting for its landing");
    let (done_tx, done_rx) = oneshot::channel();
    if session_tx.send(ToSession::Shutdown(done_tx)).await.is_ok()
        && tokio::time::timeout(LANDING_WAIT, done_rx).await.is_err()
    {
        tracing::error!("the run did not end within 60 s of the abort");
    }
    Ok(())
}

/// Accepts until stopped, never pausing but on an accept error (out of
/// file descriptors: a short back-off, the pending pool's evictions free
/// some): every connection goes into the pending pool at once.
async fn accept(
    ctx: &Arc<Ctx>,
    unix: &tokio::net::UnixListener,
    tcp: Option<&tokio::net::TcpListener>,
    mut stopped: oneshot::Receiver<()>,
) {
    let mut pool: PendingPool<oneshot::Sender<()>> = PendingPool::new(ctx.limits.max_pending);
    let (left_tx, mut left_rx) = mpsc::unbounded_channel::<u64>();
    let enter = |pool: &mut PendingPool<_>, bucket: Bucket| {
        let (evict_tx, evict_rx) = oneshot::channel();
        // Dropping an evicted connection's sender closes it.
        let (id, _evicted) = pool.insert(bucket, evict_tx);
        (
            Ticket {
                id,
                left: left_tx.clone(),
            },
            evict_rx,
        )
    };
    // Connections not yet admitted and not yet closed: the pool's, and
    // the ones evicted from it whose task has not yet run to close them.
    // The evicted ones close at the next turn of their task, but a loaded
    // machine may keep the runtime's threads from it for a while: beyond
    // this, accepting waits for one to go (new ones wait in the backlog),
    // so descriptors stay bounded whatever the load.
    let most_alive = 2 * ctx.limits.max_pending;
    let mut alive = 0usize;
    loop {
        let room = alive < most_alive;
        tokio::select! {
            _ = &mut stopped => return,
            Some(id) = left_rx.recv() => {
                pool.remove(id);
                alive = alive.saturating_sub(1);
            }
            r = unix.accept(), if room => match r {
                Ok((stream, _)) => {
                    let bucket = stream
                        .peer_cred()
                        .map_or(Bucket::Uid(u32::MAX), |c| Bucket::Uid(c.uid()));
                    let (ticket, evicted) = enter(&mut pool, bucket);
                    alive += 1;
                    tokio::spawn(connection::unix(Arc::clone(ctx), stream, evicted, ticket));
                }
                Err(e) => back_off("accept", e).await,
            },
            r = async { tcp.expect("guarded").accept().await }, if room && tcp.is_some() => match r {
                Ok((stream, addr)) => {
                    let (ticket, evicted) = enter(&mut pool, Bucket::Tcp);
                    alive += 1;
                    tokio::spawn(connection::tcp(Arc::clone(ctx), stream, addr, evicted, ticket));
                }
                Err(e) => back_off("tcp accept", e).await,
            },
        }
    }
}

/// The kernel's queue of connections not yet accepted: std listens with
/// 128, which a burst of connects fills while the accept task works
/// (then a connect blocks, an e-stop's too); the kernel caps it at
/// `net.core.somaxconn` (4096 by default). Listening again only resizes it.
pub const LISTEN_BACKLOG: i32 = 4096;

fn deepen_backlog(l: &impl std::os::unix::io::AsRawFd) {
    // SAFETY: listen(2) on a socket we own that already listens.
    if unsafe { libc::listen(l.as_raw_fd(), LISTEN_BACKLOG) } != 0 {
        tracing::warn!(
            "cannot deepen the listen backlog: {}",
            io::Error::last_os_error()
        );
    }
}

async fn back_off(what: &str, e: io::Error) {
    tracing::warn!("{what}: {e}");
    tokio::time::sleep(Duration::from_millis(20)).await;
}
