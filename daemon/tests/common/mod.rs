//! Shared by the tests that drive `maglevd serve` as the real binary: the
//! shipped config with absolute paths (and edits), the server as a child
//! process stopped by SIGTERM even when a test fails.

#![allow(dead_code)]

use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The shipped config with absolute paths and `edits` (from, to), in `dir`.
pub fn shipped_config(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = std::fs::read_to_string(manifest.join("maglevd.toml"))
        .expect("shipped config")
        .replace(
            "\"../calibration",
            &format!("\"{}", manifest.join("../calibration").display()),
        );
    for (from, to) in edits {
        assert!(config.contains(from), "the shipped config has no `{from}`");
        config = config.replace(from, to);
    }
    let path = dir.join("maglevd.toml");
    std::fs::write(&path, config).expect("config");
    path
}

/// `maglevd serve` on `socket` with `config`, its logs in `log_dir`.
pub fn serve_command(config: &Path, socket: &Path, log_dir: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_maglevd"));
    cmd.arg("serve")
        .arg("--socket")
        .arg(socket)
        .arg("--config")
        .arg(config)
        .arg("--log-dir")
        .arg(log_dir)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    cmd
}

/// A running server; SIGTERM (then SIGKILL) when dropped.
pub struct Server {
    pub child: Child,
    pub socket: PathBuf,
    pub dir: tempfile::TempDir,
}

/// Waits until a server answers on `socket` (30 s at most).
pub fn wait_for_socket(socket: &Path) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while UnixStream::connect(socket).is_err() {
        assert!(Instant::now() < deadline, "the server never listened");
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Server {
    /// Spawns `cmd` and waits until `socket` answers.
    pub fn spawn(mut cmd: Command, socket: PathBuf, dir: tempfile::TempDir) -> Server {
        let child = cmd.spawn().expect("maglevd serve starts");
        let server = Server { child, socket, dir };
        wait_for_socket(&server.socket);
        server
    }

    /// A server in a new tempdir on the shipped config with `edits`.
    pub fn start_with(edits: &[(&str, &str)], extra: &[&str]) -> Server {
        let dir = tempfile::tempdir().expect("tempdir");
        let config = shipped_config(dir.path(), edits);
        let socket = dir.path().join("run").join("maglevd.sock");
        let cmd = serve_command(&config, &socket, dir.path(), extra);
        Server::spawn(cmd, socket, dir)
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
