//! The real `maglev-tui` binary in a detached tmux session (160x48)
//! against `maglevd serve` on the paced simulated bogie (the server runs in
//! this test's process, as `maglevd serve` runs it): take control, start
//! six-decentralized through the chooser and its y/n, see the stage reach
//! the hold, press the e-stop key, see the interlock panel latch the
//! software e-stop. Then, under hostile load (every admitted slot of our
//! uid taken, hundreds of idle and slow connections): the console shows
//! the latch as unknown, Space latches the server within 50 ms, a server
//! that went away makes Space tell the operator to press the hardware
//! e-stop, and the console reconnects by itself to the next one and
//! sends the e-stop it still owes. Skipped (with a message) only when tmux
//! is missing and `CI` is not set. As in the daemon's `tests/api.rs`, the
//! config tolerates overruns and late wake-ups: a shared test machine is
//! no real-time host.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use maglevd::api::{serve, ServeOptions};

/// Kills the tmux server and stops `serve` (which lands any run) even when
/// the test fails.
struct Guard {
    tmux_socket: String,
    stop: Arc<AtomicBool>,
    server: Option<JoinHandle<std::io::Result<()>>>,
}

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.tmux_socket, "kill-server"])
            .output();
        self.stop.store(true, Ordering::Relaxed);
        if let Some(s) = self.server.take() {
            let _ = s.join();
        }
    }
}

impl Guard {
    fn tmux(&self, args: &[&str]) -> String {
        let out = Command::new("tmux")
            .arg("-L")
            .arg(&self.tmux_socket)
            .args(args)
            .output()
            .expect("tmux runs");
        assert!(
            out.status.success(),
            "tmux {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        let mut a = vec!["send-keys", "-t", "tui"];
        a.extend_from_slice(keys);
        self.tmux(&a);
    }

    fn screen(&self) -> String {
        self.tmux(&["capture-pane", "-p", "-t", "tui"])
    }

    /// Polls the pane until it shows `needle` (60 s at most).
    fn wait_for(&self, needle: &str) -> String {
        self.wait_until(needle, |s| s.contains(needle))
    }

    /// Polls the pane until `ok` holds for it (`what` names it; 60 s at most).
    fn wait_until(&self, what: &str, ok: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let s = self.screen();
            if ok(&s) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "`{what}` not shown within 60 s; the screen:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Until the console is connected and knows the latch.
    fn wait_connected(&self, latch: &str) -> String {
        self.wait_until(latch, |s| !s.contains("DISCONNECTED") && s.contains(latch))
    }
}

fn tmux_installed() -> bool {
    Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The shipped config with absolute paths, overruns and late wake-ups
/// tolerated (the simulated plant advances by ticks, not by the clock).
fn tolerant_config(dir: &Path) -> PathBuf {
    let daemon = Path::new(env!("CARGO_MANIFEST_DIR")).join("../daemon");
    let calibration = Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration");
    let config = std::fs::read_to_string(daemon.join("maglevd.toml"))
        .expect("shipped config")
        .replace("\"../calibration", &format!("\"{}", calibration.display()))
        .replace(
            "max_consecutive_overruns = 10",
            "max_consecutive_overruns = 1000000000",
        )
        .replace(
            "wakeup_latency = { limit = 0.002,",
            "wakeup_latency = { limit = 1.0,",
        );
    let path = dir.join("maglevd.toml");
    std::fs::write(&path, config).expect("config");
    path
}

fn wait_for_socket(p: &Path) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !p.exists() {
        assert!(Instant::now() < deadline, "{} never appeared", p.display());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A server in a tempdir and a tmux server of its own named after the
/// scenario, or `None` (said why) when tmux is missing outside CI.
fn scene(name: &str) -> Option<(tempfile::TempDir, PathBuf, Guard)> {
    if !tmux_installed() {
        assert!(
            std::env::var_os("CI").is_none(),
            "tmux is required under CI for the tui's end-to-end test"
        );
        println!("skipped: tmux is not installed (and CI is not set)");
        return None;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let socket: PathBuf = dir.path().join("s.sock");
    let stop = Arc::new(AtomicBool::new(false));
    let server = serve_at(&socket, dir.path(), &stop);
    let guard = Guard {
        tmux_socket: format!("maglev-tui-e2e-{}-{name}", std::process::id()),
        stop,
        server: Some(server),
    };
    wait_for_socket(&socket);
    Some((dir, socket, guard))
}

/// The two scenarios run one after the other: the lift's paced run on one
/// core would otherwise stand in for the operator's machine under load
/// beside the other's timing (the whole suite runs one test binary at a time).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn the_operator_lifts_to_the_hold_and_the_estop_latches_in_the_interlock_panel() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let Some((_dir, socket, guard)) = scene("lift") else {
        return;
    };

    let tui = format!(
        "{} --socket {}",
        env!("CARGO_BIN_EXE_maglev-tui"),
        socket.display()
    );
    guard.tmux(&[
        "new-session",
        "-d",
        "-s",
        "tui",
        "-x",
        "160",
        "-y",
        "48",
        &tui,
    ]);
    guard.wait_for("you: client 1 observer | control: nobody");

    guard.keys(&["t"]);
    guard.wait_for("OPERATOR | control: you");
    // The server starts latched: acknowledge before the first start.
    guard.wait_for("LATCHED at start");
    guard.keys(&["k"]);
    guard.wait_for("Acknowledge the e-stop latch?");
    guard.keys(&["y"]);
    guard.wait_for("acknowledged");

    guard.keys(&["p"]);
    guard.wait_for("Start which procedure?");
    guard.keys(&["-l", "six-decentralized"]);
    guard.keys(&["Enter"]);
    guard.wait_for("Start six-decentralized?");
    guard.keys(&["y"]);
    let hold = guard.wait_for("NOW  hold");
    assert!(hold.contains("done lift"), "{hold}");
    assert!(hold.contains("first fault none"), "{hold}");

    guard.keys(&["Space"]);
    let latched = guard.wait_for("first fault software_estop");
    assert!(latched.contains("LATCHED"), "{latched}");
    // The run stops at once: safe-off, no stage runs on.
    guard.wait_for("finished: FAILED");
    drop(guard);
}

/// A client of the server (the test's own observer and operator).
struct Client {
    out: std::os::unix::net::UnixStream,
    reader: std::io::BufReader<std::os::unix::net::UnixStream>,
}

impl Client {
    fn open(socket: &Path) -> Client {
        let s = std::os::unix::net::UnixStream::connect(socket).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        Client {
            out: s.try_clone().unwrap(),
            reader: std::io::BufReader::new(s),
        }
    }

    fn req(&mut self, name: &str) -> serde_json::Value {
        use std::io::{BufRead, Write};
        self.out
            .write_all(format!("{{\"v\":1,\"req\":\"{name}\"}}\n").as_bytes())
            .unwrap();
        let mut l = String::new();
        self.reader.read_line(&mut l).expect("a reply");
        serde_json::from_str(&l).expect("JSON")
    }
}

/// Idle and byte-a-second connections kept open (reopened when the server
/// closes them) until dropped.
struct Load {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Load {
    fn start(socket: &Path, idle: usize, slow: usize) -> Load {
        use std::io::{Read, Write};
        use std::os::unix::net::UnixStream;
        let stop = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&stop);
        let socket = socket.to_path_buf();
        let thread = std::thread::spawn(move || {
            let open = || UnixStream::connect(&socket).ok();
            let mut conns: Vec<Option<UnixStream>> = (0..idle + slow).map(|_| open()).collect();
            while !s.load(Ordering::Relaxed) {
                for (k, c) in conns.iter_mut().enumerate() {
                    let alive = match c {
                        None => false,
                        Some(u) if k < idle => {
                            u.set_nonblocking(true).ok();
                            u.read(&mut [0u8; 256]).is_err()
                        }
                        Some(u) => u.write_all(b"{").is_ok(),
                    };
                    if !alive {
                        *c = open();
                    }
                }
                std::thread::sleep(Duration::from_millis(500));
            }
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
            let _ = t.join();
        }
    }
}

fn serve_at(socket: &Path, dir: &Path, stop: &Arc<AtomicBool>) -> JoinHandle<std::io::Result<()>> {
    let mut opts = ServeOptions::new(socket.to_path_buf());
    opts.config = Some(tolerant_config(dir));
    opts.log_dir = Some(dir.to_path_buf());
    let s = Arc::clone(stop);
    std::thread::spawn(move || serve(opts, s))
}

#[test]
fn under_hostile_load_space_latches_within_50_ms_and_the_console_reconnects_by_itself() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let Some((dir, socket, mut guard)) = scene("hostile") else {
        return;
    };
    let stop = Arc::clone(&guard.stop);
    // Our operator, then every other admitted slot of our uid, taken and silent.
    let mut op = Client::open(&socket);
    assert_eq!(op.req("take_control")["ok"], serde_json::json!(true));
    assert_eq!(op.req("acknowledge")["ok"], serde_json::json!(true));
    let per_uid = op.req("status")["limits"]["max_clients_per_uid"]
        .as_u64()
        .unwrap() as usize;
    let parked: Vec<Client> = (1..per_uid)
        .map(|_| {
            let mut c = Client::open(&socket);
            assert_eq!(c.req("status")["ok"], serde_json::json!(true));
            c
        })
        .collect();
    let load = Load::start(&socket, 200, 40);
    std::thread::sleep(Duration::from_secs(1));

    let tui = format!(
        "{} --socket {}",
        env!("CARGO_BIN_EXE_maglev-tui"),
        socket.display()
    );
    guard.tmux(&[
        "new-session",
        "-d",
        "-s",
        "tui",
        "-x",
        "160",
        "-y",
        "48",
        &tui,
    ]);
    // Refused a slot: it says so, keeps trying, and does not know the latch.
    let screen = guard.wait_for("too many clients for uid");
    assert!(screen.contains("UNKNOWN"), "{screen}");
    assert!(screen.contains("DISCONNECTED (reconnecting)"), "{screen}");

    let mut latencies = Vec::new();
    for _ in 0..3 {
        assert_eq!(op.req("acknowledge")["ok"], serde_json::json!(true));
        let t0 = Instant::now();
        guard.keys(&["Space"]);
        loop {
            if op.req("status")["latched_by"] == serde_json::json!("estop") {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "never latched; the screen:\n{}",
                guard.screen()
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        latencies.push(t0.elapsed());
    }
    println!("Space to the server's latch under load (tmux send-keys included): {latencies:?}");
    guard.wait_for("E-STOP sent");
    for dt in &latencies {
        assert!(*dt < Duration::from_millis(50), "{latencies:?}");
    }
    drop(load);
    drop(parked);
    drop(op);

    // The console gets its slot back by itself, and learns the latch.
    guard.wait_connected("LATCHED (k: acknowledge)");
    // The server goes away: Space says to press the hardware e-stop, and keeps trying.
    stop.store(true, Ordering::Relaxed);
    if let Some(s) = guard.server.take() {
        s.join().expect("server").expect("served");
    }
    guard.wait_for("DISCONNECTED (reconnecting)");
    guard.keys(&["Space"]);
    let screen = guard.wait_for("PRESS THE HARDWARE E-STOP");
    assert!(screen.contains("UNKNOWN"), "{screen}");
    // A new server on the same socket starts latched by boot; the console
    // reconnects and its owed e-stop latches it as an e-stop.
    let stop2 = Arc::new(AtomicBool::new(false));
    guard.stop = Arc::clone(&stop2);
    guard.server = Some(serve_at(&socket, dir.path(), &stop2));
    wait_for_socket(&socket);
    guard.wait_connected("LATCHED (k: acknowledge)");
    let mut obs = Client::open(&socket);
    let deadline = Instant::now() + Duration::from_secs(20);
    while obs.req("status")["latched_by"] != serde_json::json!("estop") {
        assert!(Instant::now() < deadline, "the owed e-stop never came");
        std::thread::sleep(Duration::from_millis(50));
    }
    let screen = guard.wait_for("E-STOP sent");
    assert!(!screen.contains("PRESS THE HARDWARE E-STOP"), "{screen}");
    drop(guard);
}
