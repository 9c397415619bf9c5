//! The operator API's cost to the loop: six-centralized, paced, under an
//! in-process `maglevd serve`, three runs: no telemetry subscribers (the
//! operator only); none, with a thread spinning beside the loop the whole
//! run (the control case: load on the other CPU that is not the API); and
//! 16 clients (the most the server takes) subscribed at 100 Hz each.
//! Prints the loop's p99.9 compute time per tick (the run report's
//! `compute_ns`) and wake-up latency side by side.
//!
//! Two hosts: the shipped config (normal scheduling, the loop free to
//! migrate), and a real-time host's (`[realtime]` mlockall, SCHED_FIFO 80,
//! the loop pinned to the last CPU and every other thread, the clients'
//! and the spinner included, kept off it: `maglevd::affinity`). The goal is
//! the real-time host's: p99.9 with 16 clients no more than a few percent
//! worse than with the spinning neighbour. (On a small VM the loop's tail
//! follows whatever runs on the other CPU, shared caches and the
//! hypervisor, so "vs none" measures the machine, "vs the neighbour" the
//! API.) A host that refuses SCHED_FIFO or the pinning prints why.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

const PROCEDURE: &str = "six-centralized";
const CLIENTS: usize = 16;
const RATE_HZ: f64 = 100.0;

struct Conn {
    out: UnixStream,
    reader: BufReader<UnixStream>,
}

impl Conn {
    fn open(socket: &Path) -> Conn {
        let s = UnixStream::connect(socket).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
        Conn {
            out: s.try_clone().unwrap(),
            reader: BufReader::new(s),
        }
    }
    fn line(&mut self) -> Value {
        let mut l = String::new();
        let n = self.reader.read_line(&mut l).expect("a line");
        assert!(n > 0, "the server closed the connection");
        serde_json::from_str(&l).expect("JSON")
    }
    fn send(&mut self, v: Value) {
        let mut l = v.to_string();
        l.push('\n');
        self.out.write_all(l.as_bytes()).expect("write");
    }
    /// Sends a request and returns its reply, skipping (and counting) stream lines.
    fn req(&mut self, v: Value, telemetry: &mut u64) -> Value {
        self.send(v);
        loop {
            let l = self.line();
            match l["stream"].as_str() {
                Some("telemetry") => *telemetry += 1,
                Some(_) => {}
                None => return l,
            }
        }
    }
    fn subscribe(&mut self) {
        let mut n = 0;
        let r = self.req(
            json!({"v": 1, "req": "subscribe_telemetry", "rate_hz": RATE_HZ, "events": true}),
            &mut n,
        );
        assert_eq!(r["ok"], json!(true), "{r}");
    }
    /// Telemetry lines until the run's `finished` event.
    fn count_until_finished(&mut self, mut n: u64) -> u64 {
        loop {
            let l = self.line();
            match l["stream"].as_str() {
                Some("telemetry") => n += 1,
                Some("event") if l["event"] == json!("finished") => return n,
                _ => {}
            }
        }
    }
}

struct Case {
    compute_p999_ns: u64,
    compute_p99_ns: u64,
    overruns: u64,
    wake_latency_p99_ns: u64,
    wake_latency_max_ns: u64,
    lines: Vec<u64>,
    /// The real-time options the OS refused (the run's `realtime_warnings`).
    realtime_warnings: Vec<String>,
}

fn run_case(socket: &Path, subscribers: usize, runs_before: u64) -> Case {
    let mut op = Conn::open(socket);
    let mut dummy = 0;
    if subscribers > 0 {
        op.subscribe();
    }
    for req in ["take_control", "acknowledge"] {
        // The server starts latched; acknowledging a clear latch is harmless.
        let r = op.req(json!({"v": 1, "req": req}), &mut dummy);
        assert_eq!(r["ok"], json!(true), "{r}");
    }
    let others: Vec<_> = (1..subscribers)
        .map(|_| {
            let mut c = Conn::open(socket);
            c.subscribe();
            std::thread::spawn(move || c.count_until_finished(0))
        })
        .collect();
    let mut own = 0;
    let r = op.req(
        json!({"v": 1, "req": "start", "procedure": PROCEDURE}),
        &mut own,
    );
    assert_eq!(r["ok"], json!(true), "{r}");
    let mut lines = Vec::new();
    if subscribers > 0 {
        lines.push(op.count_until_finished(own));
    }
    lines.extend(others.into_iter().map(|t| t.join().expect("client")));
    let deadline = Instant::now() + Duration::from_secs(120);
    let last = loop {
        let s = op.req(json!({"v": 1, "req": "status"}), &mut dummy);
        if s["run"].is_null() && s["runs"].as_u64() > Some(runs_before) {
            break s["last_run"].clone();
        }
        assert!(Instant::now() < deadline, "the run never ended");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(last["succeeded"], json!(true), "{last}");
    Case {
        compute_p999_ns: last["compute_ns"]["p999"].as_u64().unwrap(),
        compute_p99_ns: last["compute_ns"]["p99"].as_u64().unwrap(),
        overruns: last["overruns"].as_u64().unwrap_or(0),
        wake_latency_p99_ns: last["latency_ns"]["p99"].as_u64().unwrap_or(0),
        wake_latency_max_ns: last["latency_ns"]["max"].as_u64().unwrap_or(0),
        lines,
        realtime_warnings: last["realtime_warnings"]
            .as_array()
            .map(|w| {
                w.iter()
                    .filter_map(|s| s.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default(),
    }
}

/// The shipped config, with absolute paths and overruns counted rather
/// than fatal (a shared bench machine is no real-time host), plus `extra`
/// edits (`from`, `to`).
fn config_text(extra: &[(&str, &str)]) -> String {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = std::fs::read_to_string(manifest.join("maglevd.toml"))
        .expect("shipped config")
        .replace(
            "\"../calibration",
            &format!("\"{}", manifest.join("../calibration").display()),
        )
        .replace(
            "max_consecutive_overruns = 10",
            "max_consecutive_overruns = 1000000000",
        );
    for (from, to) in extra {
        assert!(config.contains(from), "the shipped config has no `{from}`");
        config = config.replace(from, to);
    }
    config
}

/// One host's three runs.
struct Cases {
    /// No subscribers.
    quiet: Case,
    /// No subscribers, and a thread spinning on the other CPUs the whole
    /// run: the control case, load beside the loop that is not the API.
    neighbour: Case,
    /// 16 subscribers at 100 Hz.
    busy: Case,
}

/// Runs `f` while a thread (with this thread's CPUs) spins.
fn with_a_spinning_neighbour<T>(f: impl FnOnce() -> T) -> T {
    let stop = Arc::new(AtomicBool::new(false));
    let spinner = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        })
    };
    let out = f();
    stop.store(true, Ordering::Relaxed);
    let _ = spinner.join();
    out
}

/// One in-process server on `config`: a run without subscribers, one with
/// a spinning neighbour, one with 16 subscribers.
fn serve_cases(config: &str) -> Cases {
    let dir = tempfile::tempdir().expect("tempdir");
    let config_path = dir.path().join("maglevd.toml");
    std::fs::write(&config_path, config).expect("config");
    let socket: PathBuf = dir.path().join("maglevd.sock");
    let stop = Arc::new(AtomicBool::new(false));
    let opts = maglevd::api::ServeOptions {
        socket: socket.clone(),
        config: Some(config_path),
        log_dir: Some(dir.path().to_path_buf()),
        lockstep: false,
        seed: 1,
        tcp_port: None,
        token_file: None,
        group: None,
        limits: maglevd::api::Limits::default(),
    };
    let server = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || maglevd::api::serve(opts, stop))
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while UnixStream::connect(&socket).is_err() {
        assert!(Instant::now() < deadline, "the server never listened");
        std::thread::sleep(Duration::from_millis(20));
    }
    let quiet = run_case(&socket, 0, 0);
    let neighbour = with_a_spinning_neighbour(|| run_case(&socket, 0, 1));
    let busy = run_case(&socket, CLIENTS, 2);
    stop.store(true, Ordering::Relaxed);
    let _ = server.join();
    Cases {
        quiet,
        neighbour,
        busy,
    }
}

fn print_host(name: &str, c: &Cases, goal: bool) {
    let us = |ns: u64| ns as f64 / 1000.0;
    println!("{name}:");
    for w in &c.quiet.realtime_warnings {
        println!("  refused: {w}");
    }
    for (label, case) in [
        ("no clients", &c.quiet),
        ("no clients, a spinning neighbour", &c.neighbour),
        ("16 clients at 100 Hz", &c.busy),
    ] {
        println!(
            "  {label:<33} compute p99 {:6.2} us  p99.9 {:6.2} us | wake-up p99 {:7.2} us  max {:8.2} us | overruns {:5}",
            us(case.compute_p99_ns),
            us(case.compute_p999_ns),
            us(case.wake_latency_p99_ns),
            us(case.wake_latency_max_ns),
            case.overruns
        );
    }
    let (lo, hi) = (
        c.busy.lines.iter().min().copied().unwrap_or(0),
        c.busy.lines.iter().max().copied().unwrap_or(0),
    );
    println!("  telemetry lines per client: {lo}..{hi}");
    let p999 = |case: &Case| case.compute_p999_ns.max(1) as f64;
    let vs_quiet = (p999(&c.busy) / p999(&c.quiet) - 1.0) * 100.0;
    let vs_neighbour = (p999(&c.busy) / p999(&c.neighbour) - 1.0) * 100.0;
    let verdict = match (goal, vs_neighbour <= 5.0) {
        (false, _) => "(no goal on this host)",
        (true, true) => "met",
        (true, false) => "NOT MET",
    };
    println!(
        "  p99.9 with {CLIENTS} clients: {vs_quiet:+.1} % vs none, {vs_neighbour:+.1} % vs a spinning neighbour   (goal on the real-time host: <= +5 % vs the neighbour) {verdict}"
    );
}

fn main() {
    println!("api clients ({PROCEDURE}, paced, in-process serve):");
    let shipped = serve_cases(&config_text(&[]));
    print_host(
        "shipped config (normal scheduling, no pinning)",
        &shipped,
        false,
    );

    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus < 2 {
        println!("real-time host: skipped, one CPU (the loop needs one of its own)");
        return;
    }
    let loop_cpu = cpus - 1;
    // The bench's own threads (its 16 clients, the spinner) are others too.
    maglevd::affinity::keep_current_thread_off(loop_cpu)
        .expect("keep the clients off the loop's CPU");
    let cpu_line = format!("cpu = {loop_cpu}");
    let rt_host = serve_cases(&config_text(&[
        ("mlockall = false", "mlockall = true"),
        ("# sched_fifo_priority = 80", "sched_fifo_priority = 80"),
        ("# cpu = 1", &cpu_line),
    ]));
    print_host(
        &format!("real-time host (mlockall, SCHED_FIFO 80, loop alone on CPU {loop_cpu})"),
        &rt_host,
        rt_host.quiet.realtime_warnings.is_empty(),
    );
}
