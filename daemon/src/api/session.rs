//! The session: who is connected, who holds control, the run in progress
//! and the last one. One task owns it and takes one message at a time
//! from the connections, so there is no lock to hold or to wait for; it
//! never blocks (file reading and the run itself happen elsewhere and come
//! back as messages). The e-stop does not pass through here at all
//! ([`super::estop`]).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Instant;

use serde_json::{json, Value};
use tokio::sync::{mpsc, oneshot};

use super::admission::{refusal, Bucket, Limits};
use super::estop::{EStop, LatchedBy};
use super::gap_limits::{on_grid, Reach};
use super::protocol::{error_reply, ok_reply, Request};
use super::server::ServeOptions;
use super::socket::Group;
use super::telemetry::{stage_plan, Hub, TAP_EVENTS, TAP_SAMPLES};
use crate::procedure::StageKind;
use crate::run::{self, Prepared, RunControl, RunOptions};
use crate::sample::MAGNETS;

/// Who a connection is, as the kernel (or the TCP listener) says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Credentials {
    Unix { uid: u32, gid: u32, pid: i32 },
    Tcp { addr: std::net::SocketAddr },
}

impl Credentials {
    pub fn bucket(&self) -> Bucket {
        match self {
            Self::Unix { uid, .. } => Bucket::Uid(*uid),
            Self::Tcp { .. } => Bucket::Tcp,
        }
    }
}

/// An admitted client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Peer {
    pub id: u64,
    pub cred: Credentials,
    /// The Unix peer's user name, looked up when it connected.
    pub user: Option<Arc<str>>,
    /// Under `--group`: whether this peer may take control.
    pub may_control: bool,
}

impl Peer {
    /// What a client sees of itself: everything.
    pub fn own_json(&self) -> Value {
        match self.cred {
            Credentials::Unix { uid, gid, pid } => {
                json!({"id": self.id, "uid": uid, "gid": gid, "pid": pid})
            }
            Credentials::Tcp { addr } => {
                json!({"id": self.id, "uid": null, "gid": null, "pid": null, "tcp": addr.to_string()})
            }
        }
    }

    /// What others see of it: its id and who it is (uid and user name),
    /// not its process, group or address.
    pub fn public_json(&self) -> Value {
        match self.cred {
            Credentials::Unix { uid, .. } => {
                json!({"id": self.id, "uid": uid, "user": self.user.as_deref()})
            }
            Credentials::Tcp { .. } => {
                json!({"id": self.id, "uid": null, "user": null, "tcp": true})
            }
        }
    }

    /// How a refusal names the holder of control.
    fn describe(&self) -> String {
        match self.cred {
            Credentials::Unix { uid, .. } => match &self.user {
                Some(u) => format!("client {} (user {u}, uid {uid})", self.id),
                None => format!("client {} (uid {uid})", self.id),
            },
            Credentials::Tcp { .. } => format!("client {} (over TCP)", self.id),
        }
    }
}

/// What the connections ask of the session.
pub enum ToSession {
    /// A connection's first request came: admit it, or say why not.
    Admit {
        cred: Credentials,
        user: Option<Arc<str>>,
        may_control: bool,
        reply: oneshot::Sender<Result<Peer, String>>,
    },
    Request {
        peer: Peer,
        id: Option<Value>,
        req: Request,
        reply: oneshot::Sender<Value>,
    },
    Disconnected(u64),
    /// Abort any run; reply once none runs.
    Shutdown(oneshot::Sender<()>),
    /// From the blocking pool: a start's files, read and checked.
    Prepared(Box<PreparedStart>),
    /// From the run's thread: its summary, or its error.
    RunEnded(Value),
}

/// A start whose files were read, on its way back to the session.
pub struct PreparedStart {
    peer: Peer,
    id: Option<Value>,
    opts: RunOptions,
    result: Result<(Prepared, Result<Reach, String>), String>,
    reply: oneshot::Sender<Value>,
}

struct RunSlot {
    procedure: String,
    started_by: u64,
    started: Instant,
    control: Option<Arc<RunControl>>,
    /// What `set_gap` may ask for (or why nothing), once the files are read.
    reach: Option<Result<Reach, String>>,
    /// The gap setpoints the operator has asked for (the hold's nominal
    /// until a `set_gap`), which the next one is judged with.
    setpoints_m: [f64; MAGNETS],
    /// The loop's stage, from the telemetry tap (`StageKind as u8`).
    stage: Arc<AtomicU8>,
    stages: Option<Value>,
}

/// The session's state and what it needs to act.
pub struct Session {
    opts: ServeOptions,
    limits: Limits,
    group: Option<Group>,
    estop: Arc<EStop>,
    hub: Hub,
    /// For the messages of the blocking pool and the run's thread.
    me: mpsc::Sender<ToSession>,
    next_id: u64,
    clients: BTreeMap<u64, Peer>,
    controller: Option<u64>,
    run: Option<RunSlot>,
    last_run: Option<Value>,
    runs: u64,
    tcp_port: Option<u16>,
    shutdown: Option<oneshot::Sender<()>>,
}

impl Session {
    pub fn new(
        opts: ServeOptions,
        group: Option<Group>,
        estop: Arc<EStop>,
        hub: Hub,
        me: mpsc::Sender<ToSession>,
        tcp_port: Option<u16>,
    ) -> Self {
        Self {
            limits: opts.limits,
            opts,
            group,
            estop,
            hub,
            me,
            next_id: 0,
            clients: BTreeMap::new(),
            controller: None,
            run: None,
            last_run: None,
            runs: 0,
            tcp_port,
            shutdown: None,
        }
    }

    /// Takes messages until every sender is gone.
    pub async fn serve(mut self, mut rx: mpsc::Receiver<ToSession>) {
        while let Some(msg) = rx.recv().await {
            self.handle(msg);
        }
    }

    fn handle(&mut self, msg: ToSession) {
        match msg {
            ToSession::Admit {
                cred,
                user,
                may_control,
                reply,
            } => {
                let _ = reply.send(self.admit(cred, user, may_control));
            }
            ToSession::Request {
                peer,
                id,
                req,
                reply,
            } => {
                match req {
                    Request::Start { procedure } => {
                        self.start(peer, id, procedure, reply);
                        return;
                    }
                    Request::Procedures => {
                        // Read off the session's task; the reply comes when done.
                        let config = self.opts.config.clone();
                        tokio::spawn(async move {
                            let r =
                                tokio::task::spawn_blocking(move || procedures(config.as_deref()))
                                    .await
                                    .unwrap_or_else(|e| Err(format!("procedures: {e}")));
                            let _ = reply.send(match r {
                                Ok(v) => ok_reply(id, v),
                                Err(e) => error_reply(id, e),
                            });
                        });
                        return;
                    }
                    _ => {}
                }
                let v = match self.request(&peer, req) {
                    Ok(v) => ok_reply(id, v),
                    Err(e) => error_reply(id, e),
                };
                let _ = reply.send(v);
            }
            ToSession::Disconnected(id) => self.disconnected(id),
            ToSession::Shutdown(done) => {
                self.shutdown = Some(done);
                self.abort_for_shutdown();
            }
            ToSession::Prepared(p) => self.prepared(*p),
            ToSession::RunEnded(last) => {
                tracing::info!(result = %last, "run ended");
                self.estop.set_run(None);
                self.run = None;
                self.runs += 1;
                self.last_run = Some(last);
                if let Some(done) = self.shutdown.take() {
                    let _ = done.send(());
                }
            }
        }
    }

    fn abort_for_shutdown(&mut self) {
        match &self.run {
            None => {
                if let Some(done) = self.shutdown.take() {
                    let _ = done.send(());
                }
            }
            Some(slot) => {
                if let Some(c) = &slot.control {
                    c.abort();
                }
            }
        }
    }

    fn admit(
        &mut self,
        cred: Credentials,
        user: Option<Arc<str>>,
        may_control: bool,
    ) -> Result<Peer, String> {
        let buckets: Vec<Bucket> = self.clients.values().map(|p| p.cred.bucket()).collect();
        if let Some(why) = refusal(&self.limits, &buckets, cred.bucket()) {
            tracing::warn!(?cred, why, "client refused");
            return Err(why);
        }
        self.next_id += 1;
        let peer = Peer {
            id: self.next_id,
            cred,
            user,
            may_control,
        };
        self.clients.insert(peer.id, peer.clone());
        tracing::info!(client = peer.id, ?cred, "client connected");
        Ok(peer)
    }

    fn disconnected(&mut self, id: u64) {
        if self.clients.remove(&id).is_none() {
            return;
        }
        if self.controller == Some(id) {
            // Losing the operator during a run is an interlock: the run aborts
            // into a controlled landing. Control is released either way.
            self.controller = None;
            match &self.run {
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

    fn holder_text(&self, id: u64) -> String {
        self.clients
            .get(&id)
            .map_or(format!("client {id}"), Peer::describe)
    }

    /// Refuses an operator's request from a client without control.
    fn require_control(&self, peer: &Peer, what: &str) -> Result<(), String> {
        match self.controller {
            Some(c) if c == peer.id => Ok(()),
            Some(c) => Err(format!(
                "{what} refused: you observe; {} holds control",
                self.holder_text(c)
            )),
            None => Err(format!(
                "{what} refused: you observe; take_control first (nobody holds it)"
            )),
        }
    }

    fn status(&self, peer: &Peer) -> Value {
        let latch = self.estop.latch();
        json!({
            "you": peer.own_json(),
            "you_control": self.controller == Some(peer.id),
            "controller": self.controller.and_then(|c| self.clients.get(&c)).map(Peer::public_json),
            "clients": self.clients.len(),
            "run": self.run.as_ref().map(|r| json!({
                "procedure": r.procedure,
                "started_by": r.started_by,
                "elapsed_s": r.started.elapsed().as_secs_f64(),
                "preparing": r.control.is_none(),
                "stages": r.stages,
                "set_gap": r.reach.as_ref().map(|g| match g {
                    Ok(g) => json!({"min_m": g.uniform.lo_m, "max_m": g.uniform.hi_m,
                                    "setpoints_m": r.setpoints_m}),
                    Err(e) => json!({"refused": e}),
                }),
            })),
            "runs": self.runs,
            "last_run": self.last_run,
            "estop_latched": latch.latched(),
            "latched_by": latch.latched_by.map(LatchedBy::name),
            "tcp_port": self.tcp_port,
            "you_may_control": peer.may_control,
            "limits": {
                "max_clients": self.limits.max_clients,
                "max_clients_per_uid": self.limits.max_clients_per_uid,
            },
        })
    }

    fn request(&mut self, peer: &Peer, req: Request) -> Result<Value, String> {
        match req {
            Request::Status => Ok(self.status(peer)),
            Request::TakeControl => self.take_control(peer),
            Request::ReleaseControl => {
                if self.controller == Some(peer.id) {
                    self.controller = None;
                    tracing::info!(client = peer.id, "control released");
                    Ok(json!({"you_control": false}))
                } else {
                    Err("release_control refused: you do not hold control".into())
                }
            }
            Request::Abort => {
                self.require_control(peer, "abort")?;
                match &self.run {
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
                }
            }
            Request::Acknowledge => {
                self.require_control(peer, "acknowledge")?;
                self.estop.acknowledge();
                tracing::info!(client = peer.id, "e-stop latch acknowledged");
                Ok(json!({"estop_latched": false}))
            }
            Request::SetGap { gap_m, magnet } => self.set_gap(peer, gap_m, magnet),
            // The connection's own task handles these (the e-stop before
            // anything else), and `handle` the ones that read files.
            Request::EStop
            | Request::SubscribeTelemetry { .. }
            | Request::UnsubscribeTelemetry
            | Request::Start { .. }
            | Request::Procedures => Err("internal: handled elsewhere".into()),
            Request::Auth { .. } => Err(match peer.cred {
                Credentials::Tcp { .. } => "auth: this connection is already authenticated",
                Credentials::Unix { .. } => {
                    "auth is for TCP connections; the Unix socket needs none"
                }
            }
            .into()),
        }
    }

    fn take_control(&mut self, peer: &Peer) -> Result<Value, String> {
        if let (Some(g), false) = (&self.group, peer.may_control) {
            let who = match peer.cred {
                Credentials::Unix { uid, .. } => format!("uid {uid}"),
                Credentials::Tcp { .. } => "this TCP client".into(),
            };
            return Err(format!(
                "take_control refused: you may only observe; control is for root and \
                 the members of the group `{}` (gid {}), and {who} is not one",
                g.name, g.gid
            ));
        }
        match self.controller {
            Some(c) if c != peer.id => Err(format!(
                "control is held by {}; it must release_control first",
                self.holder_text(c)
            )),
            _ => {
                self.controller = Some(peer.id);
                tracing::info!(client = peer.id, ?peer.cred, "control taken");
                Ok(json!({"you_control": true}))
            }
        }
    }

    fn set_gap(&mut self, peer: &Peer, gap_m: f64, magnet: Option<u8>) -> Result<Value, String> {
        self.require_control(peer, "set_gap")?;
        let Some(slot) = &mut self.run else {
            return Err("set_gap: no run in progress".into());
        };
        let reach = match &slot.reach {
            Some(Ok(r)) => r,
            Some(Err(e)) => return Err(format!("set_gap refused: {e}")),
            None => return Err("the run is still being prepared; try again".into()),
        };
        let stage = slot.stage.load(Ordering::Relaxed);
        if stage != StageKind::Hold as u8 {
            return Err(format!(
                "set_gap refused: the run is in {}; a gap command applies in the hold only",
                crate::logger::stage_name(stage)
            ));
        }
        let u = &reach.uniform;
        if magnet.is_none() && !u.contains(gap_m) {
            let (side, end, why) = if gap_m < u.lo_m {
                ("below the lower", u.lo_m, &u.lo_why)
            } else {
                ("above the upper", u.hi_m, &u.hi_why)
            };
            return Err(format!(
                "set_gap refused: {gap_m} m is {side} limit {end} m, set by {why}"
            ));
        }
        let gap_m = on_grid(gap_m);
        let mut next = slot.setpoints_m;
        for (i, g) in next.iter_mut().enumerate() {
            if magnet.is_none_or(|m| usize::from(m) == i + 1) {
                *g = gap_m;
            }
        }
        if let Err(why) = reach.check(&next) {
            return Err(format!(
                "set_gap refused: the hold cannot reach {gap_m} m for {}: {why}",
                magnet.map_or("every magnet".into(), |m| format!("magnet {m}"))
            ));
        }
        slot.setpoints_m = next;
        if let Some(c) = &slot.control {
            c.set_gap(magnet.unwrap_or(0), gap_m);
        }
        tracing::info!(client = peer.id, gap_m, ?magnet, "set_gap");
        Ok(json!({
            "set_gap": {"gap_m": gap_m, "magnet": magnet},
            "setpoints_m": next,
            "applies": "in the hold only (ignored in other stages), ramped",
            "rate_m_s": crate::rt::SET_GAP_RATE_M_S,
            "range_m": [u.lo_m, u.hi_m],
        }))
    }

    fn start(
        &mut self,
        peer: Peer,
        id: Option<Value>,
        procedure: String,
        reply: oneshot::Sender<Value>,
    ) {
        let refused = self
            .require_control(&peer, "start")
            .err()
            .or_else(|| match self.estop.latch().latched_by {
                Some(LatchedBy::Boot) => Some(
                    "start refused: maglevd starts faulted (a crash may have tripped the bench); acknowledge first"
                        .into(),
                ),
                Some(LatchedBy::EStop) => {
                    Some("start refused: the e-stop is latched; acknowledge first".into())
                }
                None => None,
            })
            .or_else(|| {
                self.run
                    .as_ref()
                    .map(|r| format!("start refused: {} is running", r.procedure))
            });
        if let Some(e) = refused {
            let _ = reply.send(error_reply(id, e));
            return;
        }
        self.run = Some(RunSlot {
            procedure: procedure.clone(),
            started_by: peer.id,
            started: Instant::now(),
            control: None,
            reach: None,
            setpoints_m: [0.0; MAGNETS],
            stage: Arc::new(AtomicU8::new(StageKind::Preflight as u8)),
            stages: None,
        });
        let o = &self.opts;
        let mut opts = RunOptions::new(&procedure);
        opts.config = o.config.clone();
        opts.log_dir = o.log_dir.clone();
        opts.paced = !o.lockstep;
        opts.seed = o.seed;
        let me = self.me.clone();
        // The files are read off the session's task; a bad name is this reply's error.
        tokio::task::spawn_blocking(move || {
            let result = run::prepare(&opts)
                .map(|p| {
                    let reach = Reach::new(&p);
                    (p, reach)
                })
                .map_err(|e| format!("start refused: {e}"));
            let _ = me.blocking_send(ToSession::Prepared(Box::new(PreparedStart {
                peer,
                id,
                opts,
                result,
                reply,
            })));
        });
    }

    fn prepared(&mut self, p: PreparedStart) {
        let PreparedStart {
            peer,
            id,
            opts,
            result,
            reply,
        } = p;
        let (prepared, reach) = match result {
            Ok(x) => x,
            Err(e) => {
                self.run = None;
                let _ = reply.send(error_reply(id, e));
                self.abort_for_shutdown_if_asked();
                return;
            }
        };
        if self.shutdown.is_some() {
            self.run = None;
            let _ = reply.send(error_reply(id, "start refused: the server is stopping"));
            self.abort_for_shutdown_if_asked();
            return;
        }
        let control = Arc::new(RunControl::default());
        let loop_rate_hz = prepared.config.rt_loop.rate_hz;
        let stages = stage_plan(&prepared.procedure.file.value);
        let nominal_m = reach
            .as_ref()
            .map_or(prepared.params.gap.nominal_m, |r| r.nominal_m);
        let mut stage = Arc::new(AtomicU8::new(StageKind::Preflight as u8));
        if let Some(slot) = &mut self.run {
            slot.control = Some(Arc::clone(&control));
            slot.stages = Some(stages.clone());
            slot.reach = Some(reach);
            slot.setpoints_m = [nominal_m; MAGNETS];
            stage = Arc::clone(&slot.stage);
        }
        // An e-stop pressed while the files were read stops this run at once.
        self.estop.set_run(Some(Arc::clone(&control)));
        let (tap, tap_reader) = crate::logger::tap(TAP_SAMPLES, TAP_EVENTS);
        let hub = self.hub.clone();
        tokio::spawn(async move { hub.feed(tap_reader, loop_rate_hz, stage).await });
        let me = self.me.clone();
        let procedure = opts.procedure.clone();
        let spawned = std::thread::Builder::new()
            .name("maglevd-run".into())
            .spawn(move || {
                let result = run::execute_tapped(&opts, prepared, None, Some(control), Some(tap));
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
                let _ = me.blocking_send(ToSession::RunEnded(last));
            });
        let v = match spawned {
            Ok(_) => {
                tracing::info!(client = peer.id, %procedure, "run started");
                ok_reply(id, json!({"started": procedure, "stages": stages}))
            }
            Err(e) => {
                self.run = None;
                self.estop.set_run(None);
                error_reply(
                    id,
                    format!("start failed: cannot spawn the run's thread: {e}"),
                )
            }
        };
        let _ = reply.send(v);
    }

    fn abort_for_shutdown_if_asked(&mut self) {
        if self.shutdown.is_some() {
            self.abort_for_shutdown();
        }
    }
}

/// `procedures`: one entry per procedure file in the config's folder.
fn procedures(config: Option<&std::path::Path>) -> Result<Value, String> {
    let text = run::procedures(config).map_err(|e| e.to_string())?;
    let list: Vec<Value> = text
        .lines()
        .filter_map(|l| {
            let (name, desc) = l.split_once(char::is_whitespace).unwrap_or((l, ""));
            (!name.is_empty()).then(|| json!({"name": name, "description": desc.trim()}))
        })
        .collect();
    Ok(json!({ "procedures": list }))
}
