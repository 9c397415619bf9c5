//! One connection, from its first byte to its close: the handshake (TCP's
//! `auth`, then the first request, all within [`Limits::handshake`]), the
//! e-stop before admission, the admission, and then the client: a reader
//! that answers requests in order and a writer that drains the client's
//! bounded queue of lines (replies and stream), each bounded in time.

use std::sync::Arc;
use std::time::Duration;

use serde_json::{json, Value};
use subtle::ConstantTimeEq;
use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncWrite, AsyncWriteExt, BufReader, BufWriter};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

use super::admission::{AuthLimiter, Limits};
use super::estop::EStop;
use super::protocol::{error_reply, ok_reply, parse_request, Line, LineSplitter, Request};
use super::session::{Credentials, Peer, ToSession};
use super::socket::{group_allows, peer_groups, user_name, Group};
use super::telemetry::{line, Hub, LineBytes, LineSubscriber, CLIENT_QUEUE_LINES};
use super::MAX_LINE_BYTES;

/// What every connection shares.
pub struct Ctx {
    pub limits: Limits,
    pub estop: Arc<EStop>,
    pub hub: Hub,
    pub session: mpsc::Sender<ToSession>,
    /// The TCP clients' token.
    pub token: Option<Vec<u8>>,
    pub auth: AuthLimiter,
    pub group: Option<Group>,
}

/// A connection's place in the pending pool, given back when dropped
/// (admitted, refused or closed).
pub struct Ticket {
    pub id: u64,
    pub left: mpsc::UnboundedSender<u64>,
}

impl Drop for Ticket {
    fn drop(&mut self) {
        let _ = self.left.send(self.id);
    }
}

/// What the reader got.
enum Read {
    Line,
    TooLong,
    Eof,
    /// A deadline passed (idle, the line's, the handshake's).
    Timeout,
}

/// Request lines off a byte stream, bounded in length and in time.
struct LineReader<R> {
    r: BufReader<R>,
    sp: LineSplitter,
    buf: Vec<u8>,
}

impl<R: AsyncRead + Unpin> LineReader<R> {
    fn new(r: R, max: usize) -> Self {
        Self {
            r: BufReader::with_capacity(8192, r),
            sp: LineSplitter::new(max),
            buf: Vec::with_capacity(1024),
        }
    }

    /// The next line into `self.buf`: its first byte by `first_byte` (none:
    /// no limit), its end within `line_limit` of its first byte.
    async fn next(&mut self, first_byte: Option<Instant>, line_limit: Duration) -> Read {
        self.buf.clear();
        let mut deadline = first_byte;
        let mut started = false;
        loop {
            if self.sp.in_line() && !started {
                started = true;
                let end = Instant::now() + line_limit;
                deadline = Some(deadline.map_or(end, |d| d.min(end)));
            }
            let fill = self.r.fill_buf();
            let avail = match deadline {
                Some(d) => match tokio::time::timeout_at(d, fill).await {
                    Ok(r) => r,
                    Err(_) => return Read::Timeout,
                },
                None => fill.await,
            };
            let Ok(avail) = avail else {
                return Read::Eof;
            };
            if avail.is_empty() {
                return match self.sp.finish() {
                    Some(Line::Line) => Read::Line,
                    Some(Line::TooLong) => Read::TooLong,
                    None => Read::Eof,
                };
            }
            let (used, line) = self.sp.feed(avail, &mut self.buf);
            self.r.consume(used);
            match line {
                Some(Line::Line) => return Read::Line,
                Some(Line::TooLong) => return Read::TooLong,
                None => {}
            }
        }
    }
}

/// A Unix-socket connection: its peer's credentials from the kernel.
pub async fn unix(
    ctx: Arc<Ctx>,
    stream: tokio::net::UnixStream,
    evicted: oneshot::Receiver<()>,
    ticket: Ticket,
) {
    let (uid, gid, pid) = match stream.peer_cred() {
        Ok(c) => (c.uid(), c.gid(), c.pid().unwrap_or(-1)),
        Err(_) => (u32::MAX, u32::MAX, -1),
    };
    let groups = peer_groups(&stream);
    let group = ctx.group.clone();
    // NSS may be slow (or remote): off the runtime's threads.
    let (user, may_control) = tokio::task::spawn_blocking(move || {
        let user = user_name(uid);
        let may = group.as_ref().is_none_or(|g| {
            group_allows(g, uid, gid, &groups, None)
                || group_allows(g, uid, gid, &[], user.as_deref())
        });
        (user.map(Arc::from), may)
    })
    .await
    .unwrap_or((None, false));
    let cred = Credentials::Unix { uid, gid, pid };
    let (r, w) = stream.into_split();
    handshake(ctx, r, w, cred, user, may_control, evicted, ticket).await;
}

/// A TCP connection on 127.0.0.1: admitted by its token, not the group.
pub async fn tcp(
    ctx: Arc<Ctx>,
    stream: tokio::net::TcpStream,
    addr: std::net::SocketAddr,
    evicted: oneshot::Receiver<()>,
    ticket: Ticket,
) {
    let _ = stream.set_nodelay(true);
    let (r, w) = stream.into_split();
    handshake(
        ctx,
        r,
        w,
        Credentials::Tcp { addr },
        None,
        true,
        evicted,
        ticket,
    )
    .await;
}

/// Writes one line now, within the write limit; false if it could not.
async fn write_now<W: AsyncWrite + Unpin>(w: &mut W, limits: &Limits, v: &Value) -> bool {
    let l = line(v);
    matches!(
        tokio::time::timeout(limits.write, async {
            w.write_all(&l).await?;
            w.flush().await
        })
        .await,
        Ok(Ok(()))
    )
}

/// Whether `token` is the server's: SHA-256 of each compared in constant
/// time (`subtle`), so neither the bytes nor the length leak.
fn token_matches(token: &str, expected: &[u8]) -> bool {
    let a = maglev_calibration::sha256_hex(token.as_bytes());
    let b = maglev_calibration::sha256_hex(expected);
    a.as_bytes().ct_eq(b.as_bytes()).into()
}

/// The TCP `auth` line: `None` when authenticated, else the refusal.
fn authenticate(ctx: &Ctx, got: Read, buf: &[u8]) -> Option<String> {
    const FIRST: &str =
        "authentication required: the first line must be {\"v\":1,\"req\":\"auth\",\"token\":\"...\"}";
    let token = match got {
        Read::Line => match parse_request(buf) {
            (_, Ok(Request::Auth { token })) => token,
            _ => return Some(FIRST.into()),
        },
        Read::TooLong => return Some("authentication required: the first line is too long".into()),
        Read::Timeout => {
            return Some(format!(
                "authentication required: no auth line within {} s of connecting",
                ctx.limits.handshake.as_secs_f64()
            ))
        }
        Read::Eof => return Some(FIRST.into()),
    };
    if let Err(wait) = ctx.auth.check() {
        return Some(format!(
            "authentication refused: too many wrong tokens; try again in {:.0} s",
            wait.as_secs_f64().ceil()
        ));
    }
    let expected = ctx.token.as_deref().unwrap_or_default();
    if token_matches(&token, expected) {
        None
    } else {
        ctx.auth.failed();
        Some("authentication failed: wrong token".into())
    }
}

/// From the first byte to the first request: TCP's `auth`, then the first
/// request, all before the handshake's deadline; an `estop` first is
/// obeyed before admission. Then the admitted client.
#[allow(clippy::too_many_arguments)]
async fn handshake<R, W>(
    ctx: Arc<Ctx>,
    r: R,
    mut w: W,
    cred: Credentials,
    user: Option<Arc<str>>,
    may_control: bool,
    mut evicted: oneshot::Receiver<()>,
    ticket: Ticket,
) where
    R: AsyncRead + Unpin + Send + 'static,
    W: AsyncWrite + Unpin + Send + 'static,
{
    let limits = ctx.limits;
    let deadline = Instant::now() + limits.handshake;
    let mut reader = LineReader::new(r, MAX_LINE_BYTES);
    let remaining = || deadline.saturating_duration_since(Instant::now());
    macro_rules! read_or_evicted {
        () => {
            tokio::select! {
                got = reader.next(Some(deadline), remaining()) => got,
                _ = &mut evicted => {
                    // A last look: an e-stop already sent is obeyed.
                    if let (Credentials::Unix { .. }, Read::Line) = (cred, reader.next(Some(Instant::now()), Duration::ZERO).await) {
                        if let (id, Ok(Request::EStop)) = parse_request(&reader.buf) {
                            let stopped = ctx.estop.trip();
                            tracing::warn!(?cred, "software e-stop (from a connection closed to make room)");
                            let _ = write_now(&mut w, &limits, &ok_reply(id, json!({"estop": true, "run_stopped": stopped}))).await;
                        }
                    }
                    tracing::info!(?cred, "pending connection closed to make room for a newer one");
                    let _ = write_now(&mut w, &limits, &error_reply(None,
                        "closed: too many connections are waiting for their first request")).await;
                    return;
                }
            }
        };
    }
    if let Credentials::Tcp { addr } = cred {
        let got = read_or_evicted!();
        if let Some(why) = authenticate(&ctx, got, &reader.buf) {
            tracing::warn!(%addr, why, "tcp client refused");
            let _ = write_now(&mut w, &limits, &error_reply(None, why)).await;
            return;
        }
        if !write_now(
            &mut w,
            &limits,
            &ok_reply(None, json!({"authenticated": true})),
        )
        .await
        {
            return;
        }
    }
    // The first request (blank lines are skipped).
    let (id, req) = loop {
        let got = read_or_evicted!();
        match got {
            Read::Line if reader.buf.iter().all(u8::is_ascii_whitespace) => continue,
            Read::Line => break parse_request(&reader.buf),
            Read::TooLong => break (None, Err(too_long())),
            Read::Eof => return,
            Read::Timeout => {
                let _ = write_now(
                    &mut w,
                    &limits,
                    &error_reply(
                        None,
                        format!(
                            "no request within {} s of connecting: closed",
                            limits.handshake.as_secs_f64()
                        ),
                    ),
                )
                .await;
                return;
            }
        }
    };
    let estop_first = matches!(req, Ok(Request::EStop));
    if estop_first {
        // Before admission: whatever the limits, whoever else is connected.
        let stopped = ctx.estop.trip();
        tracing::warn!(?cred, "software e-stop (before admission)");
        let reply = ok_reply(id.clone(), json!({"estop": true, "run_stopped": stopped}));
        if !write_now(&mut w, &limits, &reply).await {
            return;
        }
    }
    let (tx, rx) = oneshot::channel();
    let asked = ctx
        .session
        .send(ToSession::Admit {
            cred,
            user,
            may_control,
            reply: tx,
        })
        .await;
    let admitted = match (asked, rx.await) {
        (Ok(()), Ok(a)) => a,
        _ => Err("the server is stopping".into()),
    };
    drop(ticket);
    let peer = match admitted {
        Ok(p) => p,
        Err(why) => {
            let text = if estop_first {
                format!("{why}: your e-stop was obeyed; this connection is closed")
            } else {
                format!("{why}: this connection is closed (an estop request is obeyed even so)")
            };
            let id = if estop_first { None } else { id };
            let _ = write_now(&mut w, &limits, &error_reply(id, text)).await;
            return;
        }
    };
    let first = (!estop_first).then_some((id, req));
    client(&ctx, peer.clone(), reader, w, first).await;
    let _ = ctx.session.send(ToSession::Disconnected(peer.id)).await;
    ctx.hub.unsubscribe(peer.id).await;
}

fn too_long() -> String {
    format!("request line longer than {MAX_LINE_BYTES} bytes: discarded")
}

/// The client's writer: lines from its queue to its socket, each batch
/// within the write limit; on an error or a client that does not take its
/// lines, the connection is cut (`kill`).
async fn writer<W: AsyncWrite + Unpin>(
    w: W,
    mut lines: mpsc::Receiver<LineBytes>,
    kill: watch::Sender<bool>,
    limit: Duration,
) {
    let mut w = BufWriter::with_capacity(64 * 1024, w);
    let mut killed = kill.subscribe();
    loop {
        let first = tokio::select! {
            l = lines.recv() => l,
            _ = killed.changed() => None,
        };
        let Some(first) = first else {
            let _ = tokio::time::timeout(limit, w.shutdown()).await;
            return;
        };
        let batch = async {
            w.write_all(&first).await?;
            while let Ok(l) = lines.try_recv() {
                w.write_all(&l).await?;
            }
            w.flush().await
        };
        if !matches!(tokio::time::timeout(limit, batch).await, Ok(Ok(()))) {
            let _ = kill.send(true);
            return;
        }
    }
}

/// An admitted client: requests answered in order, one reply each.
async fn client<R, W>(
    ctx: &Ctx,
    peer: Peer,
    mut reader: LineReader<R>,
    w: W,
    mut first: Option<(Option<Value>, Result<Request, String>)>,
) where
    R: AsyncRead + Unpin + Send + 'static,
    W: AsyncWrite + Unpin + Send + 'static,
{
    let limits = ctx.limits;
    let (tx, rx) = mpsc::channel::<LineBytes>(CLIENT_QUEUE_LINES);
    let (kill, mut killed) = watch::channel(false);
    tokio::spawn(writer(w, rx, kill.clone(), limits.write));
    let mut subscribed = false;
    loop {
        let (id, req) = match first.take() {
            Some(f) => f,
            None => {
                let idle = (!subscribed).then(|| Instant::now() + limits.idle);
                let got = tokio::select! {
                    got = reader.next(idle, limits.line) => got,
                    _ = killed.changed() => return,
                };
                match got {
                    Read::Line if reader.buf.iter().all(u8::is_ascii_whitespace) => continue,
                    Read::Line => parse_request(&reader.buf),
                    Read::TooLong => (None, Err(too_long())),
                    Read::Eof => return,
                    Read::Timeout => {
                        let why = if reader.sp.in_line() {
                            format!(
                                "a request line took longer than {} s: closed",
                                limits.line.as_secs_f64()
                            )
                        } else {
                            format!(
                                "no request for {} s: closed (a subscriber to telemetry is never idle)",
                                limits.idle.as_secs_f64()
                            )
                        };
                        tracing::info!(client = peer.id, why, "client closed");
                        let _ = tx.try_send(line(&error_reply(None, why)));
                        return;
                    }
                }
            }
        };
        let reply = match req {
            Err(e) => error_reply(id, e),
            Ok(Request::EStop) => {
                let stopped = ctx.estop.trip();
                tracing::warn!(client = peer.id, ?peer.cred, "software e-stop");
                ok_reply(id, json!({"estop": true, "run_stopped": stopped}))
            }
            Ok(Request::SubscribeTelemetry { rate_hz, events }) => {
                // The reply goes first, then the stream's lines.
                let reply = ok_reply(
                    id,
                    json!({"subscribed": {"rate_hz": rate_hz, "events": events}}),
                );
                if !queue(&tx, &limits, reply).await {
                    return;
                }
                let k = kill.clone();
                let sub = LineSubscriber::new(
                    peer.id,
                    rate_hz,
                    events,
                    tx.clone(),
                    Box::new(move || {
                        let _ = k.send(true);
                    }),
                );
                ctx.hub.subscribe(peer.id, Box::new(sub)).await;
                subscribed = true;
                tracing::info!(client = peer.id, rate_hz, events, "telemetry subscribed");
                continue;
            }
            Ok(Request::UnsubscribeTelemetry) => {
                subscribed = false;
                ok_reply(
                    id,
                    json!({"unsubscribed": ctx.hub.unsubscribe(peer.id).await}),
                )
            }
            Ok(req) => {
                let (rtx, rrx) = oneshot::channel();
                let sent = ctx
                    .session
                    .send(ToSession::Request {
                        peer: peer.clone(),
                        id: id.clone(),
                        req,
                        reply: rtx,
                    })
                    .await;
                match (sent, rrx.await) {
                    (Ok(()), Ok(v)) => v,
                    _ => error_reply(id, "the server is stopping"),
                }
            }
        };
        if !queue(&tx, &limits, reply).await {
            return;
        }
    }
}

/// Queues a reply, waiting for room at most the write limit.
async fn queue(tx: &mpsc::Sender<LineBytes>, limits: &Limits, v: Value) -> bool {
    matches!(
        tokio::time::timeout(limits.write, tx.send(line(&v))).await,
        Ok(Ok(()))
    )
}
