//! `maglevd serve` under hostile and broken clients (issue 24): hundreds
//! of idle and slow connections (Unix and pre-auth TCP) open while a new
//! client's e-stop latches within 50 ms, the daemon's threads and file
//! descriptors bounded (printed), the whole-handshake deadline, idle and
//! line deadlines, the per-uid limit with the e-stop obeyed before
//! admission, a regular file refused as a socket, and the permission
//! model tried as a second uid (root only; skipped with a reason
//! otherwise). The servers run as the real binary, so /proc counts only
//! theirs.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

mod common;

use common::{serve_command, shipped_config, wait_for_socket, Server};

/// A lockstep server on the shipped config, quiet but for errors.
fn start(extra: &[&str]) -> Server {
    let mut args = vec!["--lockstep"];
    args.extend_from_slice(extra);
    let dir = tempfile::tempdir().expect("tempdir");
    let config = shipped_config(dir.path(), &[]);
    let socket = dir.path().join("maglevd.sock");
    let mut cmd = serve_command(&config, &socket, dir.path(), &args);
    cmd.env("RUST_LOG", "error");
    Server::spawn(cmd, socket, dir)
}

struct Client {
    out: UnixStream,
    reader: BufReader<UnixStream>,
}

impl Client {
    fn open(socket: &Path) -> Client {
        let s = UnixStream::connect(socket).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        Client {
            out: s.try_clone().unwrap(),
            reader: BufReader::new(s),
        }
    }

    fn line(&mut self) -> Option<Value> {
        let mut l = String::new();
        match self.reader.read_line(&mut l) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(serde_json::from_str(&l).expect("a JSON line")),
        }
    }

    fn req(&mut self, name: &str) -> Value {
        self.out
            .write_all(format!("{{\"v\":1,\"req\":\"{name}\"}}\n").as_bytes())
            .expect("write");
        // Replies only: skip stream lines.
        loop {
            let v = self.line().expect("a reply");
            if v.get("stream").is_none() {
                return v;
            }
        }
    }
}

/// The threads and open file descriptors of process `pid`.
fn threads_and_fds(pid: u32) -> (usize, usize) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("status");
    let threads = status
        .lines()
        .find_map(|l| l.strip_prefix("Threads:"))
        .and_then(|v| v.trim().parse().ok())
        .expect("Threads:");
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .expect("fd dir")
        .count();
    (threads, fds)
}

/// Keeps `idle` silent and `slow` byte-a-second connections open (each
/// reopened when the server closes it) on the Unix socket, and `slow_tcp`
/// dribbling pre-auth TCP ones, until dropped.
struct Load {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<u64>>,
}

impl Load {
    fn start(
        socket: &Path,
        tcp_port: Option<u16>,
        idle: usize,
        slow: usize,
        slow_tcp: usize,
    ) -> Load {
        let stop = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&stop);
        let socket = socket.to_path_buf();
        let thread = std::thread::spawn(move || {
            enum Conn {
                Unix(UnixStream),
                Tcp(TcpStream),
            }
            let open = |k: usize| -> Option<Conn> {
                if k < idle + slow {
                    UnixStream::connect(&socket).ok().map(Conn::Unix)
                } else {
                    TcpStream::connect(("127.0.0.1", tcp_port?))
                        .ok()
                        .map(Conn::Tcp)
                }
            };
            let n = idle + slow + slow_tcp;
            let mut conns: Vec<Option<Conn>> = (0..n).map(open).collect();
            let mut reopened = 0u64;
            while !s.load(Ordering::Relaxed) {
                for (k, c) in conns.iter_mut().enumerate() {
                    let alive = match c {
                        None => false,
                        // Idle: a closed connection reads EOF at once.
                        Some(Conn::Unix(u)) if k < idle => {
                            u.set_nonblocking(true).ok();
                            let mut b = [0u8; 256];
                            !matches!(u.read(&mut b), Ok(0) | Ok(1..))
                        }
                        Some(Conn::Unix(u)) => u.write_all(b"{").is_ok(),
                        Some(Conn::Tcp(t)) => t.write_all(b"{").is_ok(),
                    };
                    if !alive {
                        *c = open(k);
                        reopened += 1;
                    }
                }
                std::thread::sleep(Duration::from_millis(500));
            }
            reopened
        });
        Load {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let reopened = t.join().unwrap_or(0);
            println!("load: {reopened} connections reopened after the server closed them");
        }
    }
}

/// A new connection whose first line is an e-stop: the time from the
/// connect to its reply.
fn estop_now(socket: &Path) -> (Duration, Value) {
    let t0 = Instant::now();
    let mut c = Client::open(socket);
    c.out.write_all(b"{\"v\":1,\"req\":\"estop\"}\n").unwrap();
    let reply = c.line().expect("the e-stop's reply");
    (t0.elapsed(), reply)
}

fn token_file(dir: &Path) -> PathBuf {
    let p = dir.join("token");
    std::fs::write(&p, "hostile-test-token\n").unwrap();
    p
}

#[test]
fn a_new_clients_estop_latches_within_50_ms_with_hundreds_of_idle_and_slow_connections_open() {
    let tokens = tempfile::tempdir().unwrap();
    let token = token_file(tokens.path());
    let server = start(&["--tcp", "0", "--token-file", token.to_str().unwrap()]);
    let mut op = Client::open(&server.socket);
    assert_eq!(op.req("take_control")["ok"], json!(true));
    let status = op.req("status");
    let tcp_port = status["tcp_port"].as_u64().map(|p| p as u16);
    let per_uid = status["limits"]["max_clients_per_uid"].as_u64().unwrap() as usize;
    let (t0, f0) = threads_and_fds(server.pid());
    println!("idle server: {t0} threads, {f0} fds");
    // Admitted and silent: our uid's other slots, all taken.
    let mut parked: Vec<Client> = (1..per_uid)
        .map(|_| {
            let mut c = Client::open(&server.socket);
            assert_eq!(c.req("status")["ok"], json!(true));
            c
        })
        .collect();
    let load = Load::start(&server.socket, tcp_port, 300, 60, 60);
    std::thread::sleep(Duration::from_secs(2));
    let mut worst = (0, 0);
    for _ in 0..10 {
        let (t, f) = threads_and_fds(server.pid());
        worst = (worst.0.max(t), worst.1.max(f));
        std::thread::sleep(Duration::from_millis(200));
    }
    println!(
        "under load (300 idle + 60 slow Unix, 60 slow pre-auth TCP, {} admitted and silent): at most {} threads, {} fds",
        per_uid - 1,
        worst.0,
        worst.1
    );
    // The runtime's 2 workers and at most 2 blocking threads; one fd per
    // admitted client (32) and per connection not yet admitted (at most
    // twice the pending pool's 64: those evicted whose task has not yet
    // closed them), and a few.
    assert!(worst.0 <= t0 + 2, "threads grew from {t0} to {}", worst.0);
    assert!(
        worst.1 <= f0 + 32 + 128 + 4,
        "fds grew from {f0} to {}",
        worst.1
    );

    // A new client beyond the per-uid limit: refused, but its e-stop latches.
    let mut late = Client::open(&server.socket);
    let r = late.req("status");
    assert_eq!(r["ok"], json!(false), "{r}");
    assert!(
        r["error"]
            .as_str()
            .unwrap()
            .contains("too many clients for uid"),
        "{r}"
    );
    let mut latencies = Vec::new();
    for _ in 0..5 {
        assert_eq!(op.req("acknowledge")["ok"], json!(true));
        let (dt, reply) = estop_now(&server.socket);
        assert_eq!(reply["ok"], json!(true), "{reply}");
        assert_eq!(reply["estop"], json!(true), "{reply}");
        let s = op.req("status");
        assert_eq!(s["latched_by"], json!("estop"), "{s}");
        latencies.push(dt);
    }
    println!(
        "e-stop from a new connection under load, connect to reply: {:?}",
        latencies
    );
    for dt in &latencies {
        assert!(*dt < Duration::from_millis(50), "{latencies:?}");
    }
    // `maglevd ctl estop`, the lock-out, works too.
    assert_eq!(op.req("acknowledge")["ok"], json!(true));
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(["ctl", "--socket"])
        .arg(&server.socket)
        .arg("estop")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert_eq!(op.req("status")["latched_by"], json!("estop"));
    drop(load);
    parked.clear();
}

#[test]
fn a_slow_pre_auth_tcp_client_is_closed_at_the_handshake_deadline_not_per_read() {
    let tokens = tempfile::tempdir().unwrap();
    let token = token_file(tokens.path());
    let server = start(&["--tcp", "0", "--token-file", token.to_str().unwrap()]);
    let port = Client::open(&server.socket).req("status")["tcp_port"]
        .as_u64()
        .unwrap() as u16;
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let t0 = Instant::now();
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let auth = b"{\"v\":1,\"req\":\"auth\",\"token\":\"hostile-test-token\"}\n";
    let mut sent = 0;
    let mut got = Vec::new();
    // One byte every 0.5 s: each read is quick, the whole handshake is not.
    loop {
        if sent < auth.len() && s.write_all(&auth[sent..sent + 1]).is_ok() {
            sent += 1;
        }
        let mut b = [0u8; 512];
        match s.read(&mut b) {
            Ok(0) => break,
            Ok(n) => got.extend_from_slice(&b[..n]),
            Err(_) => {}
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "never closed");
        std::thread::sleep(Duration::from_millis(300));
    }
    let closed = t0.elapsed();
    println!(
        "closed after {closed:?}, {sent} bytes sent: {}",
        String::from_utf8_lossy(&got)
    );
    assert!(
        closed >= Duration::from_secs(4) && closed < Duration::from_secs(9),
        "{closed:?}"
    );
    assert!(String::from_utf8_lossy(&got).contains("no auth line within 5 s"));
}

#[test]
fn socket_on_a_regular_file_is_refused_and_the_file_kept() {
    let dir = tempfile::tempdir().unwrap();
    let notes = dir.path().join("notes.txt");
    std::fs::write(&notes, "the lab's notes").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .arg("serve")
        .arg("--socket")
        .arg(&notes)
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is a regular file, not a socket"), "{err}");
    assert_eq!(std::fs::read_to_string(&notes).unwrap(), "the lab's notes");
}

// SAFETY (for the helpers below): getuid has no preconditions.
fn root() -> bool {
    unsafe { libc::getuid() == 0 }
}

/// `maglevd ctl` as `uid` with primary group `gid` and exactly the
/// supplementary `groups`, set in the child before it runs.
fn ctl_as(
    socket: &Path,
    uid: u32,
    gid: u32,
    groups: &[u32],
    requests: &[&str],
) -> std::process::Output {
    use std::os::unix::process::CommandExt;
    let groups = groups.to_vec();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_maglevd"));
    cmd.args(["ctl", "--socket"]).arg(socket).args(requests);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            if libc::setgroups(groups.len(), groups.as_ptr()) != 0
                || libc::setgid(gid) != 0
                || libc::setuid(uid) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.output().expect("ctl runs")
}

fn replies(out: &std::process::Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_group_member_can_connect_and_control_and_a_non_member_cannot() {
    if !root() {
        println!("skipped: the second uid needs root to become (setuid); run as root, as CI does");
        return;
    }
    let (Ok(group), Ok(other)) = (
        maglevd::api::lookup_group("nogroup"),
        maglevd::api::lookup_group("users"),
    ) else {
        println!("skipped: this machine has no `nogroup` or `users` group");
        return;
    };
    let nobody = 65534;
    let server = start(&["--group", "nogroup"]);
    // The socket's folder must let nobody through; the socket is root:nogroup 0660.
    let dir = server.socket.parent().unwrap();
    std::fs::set_permissions(dir, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let meta = std::fs::metadata(&server.socket).unwrap();
    use std::os::unix::fs::MetadataExt;
    assert_eq!(meta.gid(), group.gid, "the socket's group");
    assert_eq!(meta.mode() & 0o777, 0o660);
    // A member by its primary group: connects, may control.
    let out = ctl_as(
        &server.socket,
        nobody,
        group.gid,
        &[],
        &["take_control", "status"],
    );
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let r = replies(&out);
    assert_eq!(r[1]["you_control"], json!(true), "{r:?}");
    assert_eq!(r[1]["you"]["uid"], json!(nobody));
    // A member by a supplementary group: the same.
    let out = ctl_as(
        &server.socket,
        nobody,
        other.gid,
        &[group.gid],
        &["take_control"],
    );
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    // Not a member: the socket refuses it at connect (so it cannot even observe).
    let out = ctl_as(&server.socket, nobody, other.gid, &[], &["take_control"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("Permission denied"), "{err}");
    drop(server);

    // A peer that can reach the socket without being a member: the
    // server's own user (nobody, running the server with `users` among its
    // groups, which the client lacks): observes, may not control.
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(
        dir.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o777),
    )
    .unwrap();
    let config = shipped_config(dir.path(), &[]);
    let socket = dir.path().join("s.sock");
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_maglevd"));
    cmd.arg("serve")
        .arg("--socket")
        .arg(&socket)
        .arg("--config")
        .arg(&config)
        .arg("--log-dir")
        .arg(dir.path())
        .args(["--lockstep", "--group", "users"])
        .env("RUST_LOG", "error");
    let ngid = group.gid;
    let users = [other.gid];
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            if libc::setgroups(1, users.as_ptr()) != 0
                || libc::setgid(ngid) != 0
                || libc::setuid(nobody) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let server = Server::spawn(cmd, socket.clone(), dir);
    let out = ctl_as(&socket, nobody, group.gid, &[], &["status", "take_control"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let r = replies(&out);
    assert_eq!(r[0]["you_may_control"], json!(false), "{r:?}");
    let e = r[1]["error"].as_str().unwrap();
    assert!(
        e.contains("control is for root and the members of the group `users`"),
        "{e}"
    );
    // It may still e-stop: safety first.
    let out = ctl_as(&socket, nobody, group.gid, &[], &["estop"]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    drop(server);
}

/// In process, with short deadlines: an idle client, a line that never
/// ends, and a silent connection are each closed with a sentence.
#[test]
fn idle_clients_unfinished_lines_and_silent_connections_are_closed() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("s.sock");
    let mut opts = maglevd::api::ServeOptions::new(socket.clone());
    opts.config = Some(shipped_config(dir.path(), &[]));
    opts.lockstep = true;
    opts.limits = maglevd::api::Limits {
        handshake: Duration::from_millis(800),
        idle: Duration::from_millis(800),
        line: Duration::from_millis(800),
        ..maglevd::api::Limits::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    let server = std::thread::spawn(move || maglevd::api::serve(opts, s));
    wait_for_socket(&socket);
    let closes_with = |c: &mut Client, needle: &str| {
        let t0 = Instant::now();
        let v = c.line().expect("a last line");
        assert!(v["error"].as_str().unwrap().contains(needle), "{v}");
        assert!(c.line().is_none(), "closed");
        t0.elapsed()
    };
    let mut silent = Client::open(&socket);
    let dt = closes_with(&mut silent, "no request within");
    let mut idle = Client::open(&socket);
    assert_eq!(idle.req("status")["ok"], json!(true));
    let dt_idle = closes_with(&mut idle, "no request for");
    let mut half = Client::open(&socket);
    assert_eq!(half.req("status")["ok"], json!(true));
    half.out.write_all(b"{\"v\":1,").unwrap();
    let dt_half = closes_with(&mut half, "took longer than");
    // A subscriber is never idle.
    let mut sub = Client::open(&socket);
    sub.out
        .write_all(b"{\"v\":1,\"req\":\"subscribe_telemetry\"}\n")
        .unwrap();
    assert_eq!(sub.line().unwrap()["ok"], json!(true));
    let latch = sub.line().unwrap();
    assert_eq!(latch["stream"], json!("latch"), "{latch}");
    assert_eq!(latch["latched_by"], json!("boot"), "{latch}");
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(sub.req("status")["ok"], json!(true));
    println!(
        "closed: silent after {dt:?}, idle after {dt_idle:?}, an unfinished line after {dt_half:?}"
    );
    stop.store(true, Ordering::Relaxed);
    server.join().unwrap().unwrap();
}
