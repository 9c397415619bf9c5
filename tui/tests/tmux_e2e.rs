//! The real `maglev-tui` binary in a detached tmux session (160x48)
//! against `maglevd serve` on the paced simulated bogie (the server runs in
//! this test's process, as `maglevd serve` runs it): take control, start
//! six-decentralized through the chooser and its y/n, see the stage reach
//! the hold, press the e-stop key, see the interlock panel latch the
//! software e-stop. Skipped (with a message) only when tmux is missing
//! and `CI` is not set. As in the daemon's `tests/api.rs`, the config
//! tolerates overruns and late wake-ups: a shared test machine is no
//! real-time host.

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
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let s = self.screen();
            if s.contains(needle) {
                return s;
            }
            assert!(
                Instant::now() < deadline,
                "`{needle}` not shown within 60 s; the screen:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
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

#[test]
fn the_operator_lifts_to_the_hold_and_the_estop_latches_in_the_interlock_panel() {
    if !tmux_installed() {
        assert!(
            std::env::var_os("CI").is_none(),
            "tmux is required under CI for the tui's end-to-end test"
        );
        println!("skipped: tmux is not installed (and CI is not set)");
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let socket: PathBuf = dir.path().join("s.sock");
    let stop = Arc::new(AtomicBool::new(false));
    let opts = ServeOptions {
        socket: socket.clone(),
        config: Some(tolerant_config(dir.path())),
        log_dir: Some(dir.path().to_path_buf()),
        lockstep: false,
        seed: 1,
        tcp_port: None,
        token_file: None,
        group: None,
        limits: maglevd::api::Limits::default(),
    };
    let s = Arc::clone(&stop);
    let server = std::thread::spawn(move || serve(opts, s));
    let guard = Guard {
        tmux_socket: format!("maglev-tui-e2e-{}", std::process::id()),
        stop,
        server: Some(server),
    };
    wait_for_socket(&socket);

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
    guard.wait_for("observer | control: nobody");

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
