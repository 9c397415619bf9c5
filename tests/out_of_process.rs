//! The simulated bogie out of process (issue 5): `maglev-sim serve` runs the
//! plant and its amplifiers' heartbeat watchdog in real time, `maglevd run
//! --backend sim-remote --paced` levitates it through the virtual DAQ, and
//! the daemon is killed (`kill -9`), stopped (`SIGSTOP`) or starved of CPU
//! (a busy SCHED_FIFO thread above its loop on the loop's CPU) mid-hold
//! while the bench runs on. The bench's view (true gaps, currents, watchdog
//! trips, touchdowns, rail contacts) comes from the server's JSON status lines.
//!
//! Both binaries belong to other packages, so cargo does not build them for
//! this test: it runs `cargo build --bins -p maglevd -p maglev-sim` with
//! this test's own profile and target folder first (a no-op when they are
//! fresh), then finds them next to the test's `deps/` folder.
//!
//! Real time on a shared 2-core machine: every scenario runs in this one
//! `#[test]`, in sequence, with margins of hundreds of milliseconds on
//! anything that waits for wall-clock time. The physics is asserted in
//! plant time, which the server keeps. The server and the daemon's loop ask
//! for SCHED_FIFO (a refusal is a warning), and the daemon's config allows
//! 20 ms of consecutive overruns instead of 1 ms: on a loaded machine
//! without real-time scheduling a paced loop wakes milliseconds late, and
//! this test is about the bench's watchdog, not the overrun interlock.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use maglev_calibration::params::default_params_path;
use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, CurrentCommand, Daq, InputScan, OutputFrame};
use maglev_sim::remote::{Hello, RemoteDaq, RemoteOptions};
use maglevd::config::RealtimeConfig;
use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
/// The amplifiers' heartbeat watchdog here: four times the lab's 5 ms
/// (daemon/maglevd.toml's `heartbeat_watchdog_s`). On this shared VM a
/// healthy paced loop wakes up to 6-8 ms late now and then (measured on
/// 2026-12-14: p99 2.9 ms, max 8.2 ms), which trips a 5 ms watchdog with
/// nothing wrong in the daemon; the watchdog's behaviour is under test, not
/// its value. The 20 ms also match the overrun allowance below.
const WATCHDOG_S: f64 = 0.02;
const PERIOD_S: f64 = 1e-4;
/// How long the hold must have lasted before the daemon is killed.
const HOLD_BEFORE_FAULT_S: f64 = 1.5;
/// Plant time the bench runs on after the fault before it is judged.
const AFTER_FAULT_S: f64 = 0.5;

/// `maglevd` and `maglev-sim`, built with this test's profile.
fn binaries() -> (PathBuf, PathBuf) {
    let exe = std::env::current_exe().expect("the test's own path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test runs from TARGET/PROFILE/deps");
    let target = profile_dir.parent().expect("the target folder");
    let profile = match profile_dir.file_name().and_then(|n| n.to_str()) {
        // `cargo test` builds with the test profile into `debug/`.
        Some("debug") => "test",
        Some(other) => other,
        None => panic!("cannot name the profile of {}", profile_dir.display()),
    };
    let status = Command::new(env!("CARGO"))
        .args(["build", "--bins", "-p", "maglevd", "-p", "maglev-sim"])
        .args(["--profile", profile, "--target-dir"])
        .arg(target)
        .current_dir(ROOT)
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building maglevd and maglev-sim failed");
    (profile_dir.join("maglevd"), profile_dir.join("maglev-sim"))
}

/// A child process that is killed if the test ends without waiting for it.
struct Process {
    child: Child,
    name: &'static str,
}

impl Process {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([sig, &self.pid().to_string()])
            .status()
            .map(|s| s.success());
        assert_eq!(
            ok.ok(),
            Some(true),
            "kill {sig} {} ({})",
            self.pid(),
            self.name
        );
    }

    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("waitpid") {
                return status;
            }
            assert!(
                Instant::now() < end,
                "{} (pid {}) still runs after {timeout:?}",
                self.name,
                self.pid()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A running `maglev-sim serve` and its status lines.
struct Bench {
    process: Process,
    socket: PathBuf,
    report: PathBuf,
}

impl Bench {
    fn start(maglev_sim: &Path, dir: &Path, name: &str) -> Self {
        let socket = dir.join(format!("{name}.sock"));
        let report = dir.join(format!("{name}.jsonl"));
        let child = Command::new(maglev_sim)
            .arg("serve")
            .arg("--socket")
            .arg(&socket)
            .arg("--report")
            .arg(&report)
            .args([
                "--report-interval-s",
                "0.01",
                "--sched-fifo",
                "70",
                "--watchdog-s",
            ])
            .arg(WATCHDOG_S.to_string())
            .stdout(Stdio::null())
            .spawn()
            .expect("maglev-sim starts");
        let bench = Self {
            process: Process {
                child,
                name: "maglev-sim serve",
            },
            socket,
            report,
        };
        bench.wait_for("the server listening", Duration::from_secs(10), |l| {
            !l.is_empty()
        });
        assert!(bench.socket.exists(), "the server's socket file");
        bench
    }

    /// Every complete status line so far.
    fn lines(&self) -> Vec<Value> {
        let text = std::fs::read_to_string(&self.report).unwrap_or_default();
        let complete = text.rfind('\n').map_or("", |end| &text[..end]);
        complete
            .lines()
            .map(|l| serde_json::from_str(l).expect("a status line is JSON"))
            .collect()
    }

    fn last(&self) -> Value {
        self.lines().pop().expect("a status line")
    }

    /// Polls the status lines until `done` holds for them.
    fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        done: impl Fn(&[Value]) -> bool,
    ) -> Vec<Value> {
        let end = Instant::now() + timeout;
        loop {
            let lines = self.lines();
            if done(&lines) {
                return lines;
            }
            assert!(
                Instant::now() < end,
                "no {what} within {timeout:?}; last status {:?}\n{}",
                lines.last(),
                outputs(self.report.parent().expect("the test's folder"))
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until the plant's time is `t_s` or later; the last line.
    fn wait_until_plant_time(&self, t_s: f64) -> Value {
        let lines = self.wait_for(
            &format!("plant time {t_s:.3} s"),
            Duration::from_secs_f64(10.0 + t_s),
            |l| l.last().is_some_and(|v| plant_time(v) >= t_s),
        );
        lines.last().cloned().expect("a status line")
    }

    /// Waits until every true gap has been within 0.2 mm of nominal for
    /// `HOLD_BEFORE_FAULT_S` of plant time after `after_s`; returns the
    /// plant time then.
    fn wait_for_hold(&self, nominal_m: f64, after_s: f64) -> f64 {
        let held = |l: &[Value]| -> Option<f64> {
            let mut since: Option<f64> = None;
            for v in l.iter().filter(|v| plant_time(v) > after_s) {
                let t = plant_time(v);
                if floats(v, "gap_m")
                    .iter()
                    .all(|g| (g - nominal_m).abs() < 2e-4)
                {
                    let s = *since.get_or_insert(t);
                    if t - s >= HOLD_BEFORE_FAULT_S {
                        return Some(t);
                    }
                } else {
                    since = None;
                }
            }
            None
        };
        let lines = self.wait_for(
            "levitation at the nominal gap for 1.5 s",
            Duration::from_secs(30),
            |l| held(l).is_some(),
        );
        held(&lines).expect("held")
    }
}

/// The tails of the daemons' outputs in `dir`, for a failure's message.
fn outputs(dir: &Path) -> String {
    let mut s = String::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("out" | "err")
        ) {
            let text = std::fs::read_to_string(&path).unwrap_or_default();
            let from = text.len().saturating_sub(3000);
            let from = (from..=text.len())
                .find(|&i| text.is_char_boundary(i))
                .unwrap_or(0);
            let tail = &text[from..];
            s += &format!("--- {}:\n{tail}\n", path.display());
        }
    }
    s
}

fn plant_time(v: &Value) -> f64 {
    v["plant_time_s"].as_f64().expect("plant_time_s")
}

fn floats(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} in {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

fn bools(v: &Value, key: &str) -> Vec<bool> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} in {v}"))
        .iter()
        .map(|x| x.as_bool().expect("a bool"))
        .collect()
}

fn trips(v: &Value) -> Vec<(f64, f64)> {
    v["watchdog_trips"]
        .as_array()
        .expect("watchdog_trips")
        .iter()
        .map(|t| {
            (
                t["tripped_s"].as_f64().expect("tripped_s"),
                t["heartbeat_last_toggle_s"].as_f64().expect("last toggle"),
            )
        })
        .collect()
}

/// daemon/maglevd.toml with absolute paths, SCHED_FIFO for the loop and
/// 200 consecutive overruns (20 ms) before the overrun interlock lands.
/// The shipped config for these runs, the loop pinned to `loop_cpu` if given.
fn write_config(dir: &Path, loop_cpu: Option<usize>) -> PathBuf {
    let daemon_dir = Path::new(ROOT).join("daemon");
    let text =
        std::fs::read_to_string(daemon_dir.join("maglevd.toml")).expect("the shipped config");
    let mut config: toml::Table = text.parse().expect("the shipped config is TOML");
    for key in ["params", "channel_map", "procedures_dir"] {
        let relative = config[key].as_str().expect("a path").to_string();
        let absolute = daemon_dir.join(relative).display().to_string();
        config.insert(key.into(), toml::Value::String(absolute));
    }
    let table = |config: &toml::Table, name: &str| -> toml::Table {
        config
            .get(name)
            .and_then(|t| t.as_table())
            .cloned()
            .unwrap_or_default()
    };
    let mut rt_loop = table(&config, "loop");
    rt_loop.insert("max_consecutive_overruns".into(), toml::Value::Integer(200));
    config.insert("loop".into(), toml::Value::Table(rt_loop));
    let mut realtime = table(&config, "realtime");
    realtime.insert("sched_fifo_priority".into(), toml::Value::Integer(60));
    if let Some(cpu) = loop_cpu {
        realtime.insert("cpu".into(), toml::Value::Integer(cpu as i64));
    }
    config.insert("realtime".into(), toml::Value::Table(realtime));
    let path = dir.join("maglevd.toml");
    std::fs::write(&path, toml::to_string(&config).expect("TOML")).expect("the test's config");
    path
}

/// `maglevd run six-decentralized` against the bench, its output in `dir`.
fn start_daemon(maglevd: &Path, bench: &Bench, dir: &Path, name: &'static str) -> Process {
    let out = File::create(dir.join(format!("{name}.out"))).expect("stdout file");
    let err = File::create(dir.join(format!("{name}.err"))).expect("stderr file");
    let child = Command::new(maglevd)
        .args([
            "run",
            "six-decentralized",
            "--backend",
            "sim-remote",
            "--paced",
        ])
        .arg("--sim-socket")
        .arg(&bench.socket)
        .arg("--config")
        .arg(dir.join("maglevd.toml"))
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .stdout(out)
        .stderr(err)
        .spawn()
        .expect("maglevd starts");
    Process { child, name }
}

/// The bench's state `AFTER_FAULT_S` after the daemon stopped toggling:
/// the watchdog tripped within its time of the last toggle, every magnet
/// on its skid with its coil dead, no rail contact. Returns the trip time.
fn assert_dropped_onto_the_skids(bench: &Bench, hold_s: f64, fault: &str) -> f64 {
    let v = bench.wait_until_plant_time(hold_s + AFTER_FAULT_S);
    let trips = trips(&v);
    assert_eq!(trips.len(), 1, "{fault}: one watchdog trip: {v}");
    let (tripped_s, last_toggle_s) = trips[0];
    let delay_s = tripped_s - last_toggle_s;
    println!(
        "{fault}: last heartbeat toggle at {last_toggle_s:.4} s, amplifiers disabled at {tripped_s:.4} s ({:.2} ms later)",
        delay_s * 1e3
    );
    assert!(
        last_toggle_s >= hold_s - 0.05,
        "{fault}: the heartbeat toggled until the fault ({last_toggle_s} s, hold seen at {hold_s} s)"
    );
    assert!(
        delay_s > WATCHDOG_S && delay_s <= WATCHDOG_S + PERIOD_S + 1e-9,
        "{fault}: the amplifiers disabled {delay_s} s after the last toggle (watchdog {WATCHDOG_S} s)"
    );
    assert!(v["watchdog_latched"].as_bool().expect("latched"), "{v}");
    assert!(bools(&v, "amplifiers_enabled").iter().all(|e| !e), "{v}");
    let params = BogieParams::load(&default_params_path())
        .expect("params")
        .value;
    let gaps = floats(&v, "gap_m");
    let currents = floats(&v, "current_a");
    let speeds = floats(&v, "touchdown_speed_m_s");
    let touchdowns = floats(&v, "touchdown_s");
    println!(
        "{fault}: gaps {:?} mm, currents {:?} A, touchdown speeds {:?} m/s",
        gaps.iter()
            .map(|g| (g * 1e4).round() / 10.0)
            .collect::<Vec<_>>(),
        currents
            .iter()
            .map(|c| (c * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        speeds
            .iter()
            .map(|s| (s * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    for i in 0..6 {
        assert!(
            bools(&v, "on_skid")[i] && gaps[i] >= params.gap.resting_m - 0.001,
            "{fault}: magnet {} on its skid (gap {} m)",
            i + 1,
            gaps[i]
        );
        assert!(
            currents[i].abs() < 0.5,
            "{fault}: coil {} dead: {} A",
            i + 1,
            currents[i]
        );
        assert!(
            touchdowns[i] > tripped_s && touchdowns[i] < tripped_s + AFTER_FAULT_S,
            "{fault}: magnet {} touched down after the trip ({} s)",
            i + 1,
            touchdowns[i]
        );
        // SAFETY.md: a safe-off from the hold drops the bogie at ~0.41 m/s.
        assert!(
            speeds[i] > 0.1 && speeds[i] < 0.6,
            "{fault}: touchdown speed {}",
            speeds[i]
        );
    }
    assert_eq!(
        v["rail_contacts"],
        serde_json::json!([0, 0, 0, 0, 0, 0]),
        "{fault}"
    );
    tripped_s
}

/// A daemon running again after `since_s` (plant time) finds its deadlines
/// long past: it fails the run (exit 1, its summary in `out`), and the
/// latched amplifiers never conduct again; the bench saw one trip, no rail contact.
fn assert_the_resumed_run_fails(
    daemon: &mut Process,
    bench: &Bench,
    out: &Path,
    since_s: f64,
    what: &str,
) {
    let status = daemon.wait_exit(Duration::from_secs(30));
    let summary = std::fs::read_to_string(out).unwrap_or_default();
    println!("{what} daemon: {status}\n{summary}");
    assert_eq!(status.code(), Some(1), "the {what} run fails");
    for v in bench.lines().iter().filter(|v| plant_time(v) >= since_s) {
        assert!(bools(v, "amplifiers_enabled").iter().all(|e| !e), "{v}");
        assert!(bools(v, "on_skid").iter().all(|&s| s), "{v}");
    }
    let v = bench.last();
    assert_eq!(trips(&v).len(), 1, "{v}");
    assert_eq!(v["rail_contacts"], serde_json::json!([0, 0, 0, 0, 0, 0]));
}

/// Every thread of process `pid` on `cpu` (util-linux `taskset`).
fn pin_process(pid: u32, cpu: usize) {
    let ok = Command::new("taskset")
        .args(["-a", "-p", "-c", &cpu.to_string(), &pid.to_string()])
        .stdout(Stdio::null())
        .status()
        .map(|s| s.success());
    assert_eq!(ok.ok(), Some(true), "taskset -a -p -c {cpu} {pid}");
}

/// A thread spinning at SCHED_FIFO `priority` on `cpu`: every thread of
/// lower priority there gets no CPU until it is dropped (it stops by itself
/// after `MAX_S`, should the test never drop it).
struct Hog {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Hog {
    const MAX_S: u64 = 5;

    fn start(cpu: usize, priority: i32) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (started, warnings) = mpsc::channel();
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let refused = maglevd::rt::apply_realtime(&RealtimeConfig {
                mlockall: false,
                sched_fifo_priority: Some(priority),
                cpu: Some(cpu),
            });
            let _ = started.send(refused);
            let end = Instant::now() + Duration::from_secs(Self::MAX_S);
            while !flag.load(Ordering::Relaxed) && Instant::now() < end {
                std::hint::spin_loop();
            }
        });
        let refused = warnings.recv().expect("the hog thread starts");
        assert!(
            refused.is_empty(),
            "the hog needs SCHED_FIFO {priority} on CPU {cpu} (run as root): {refused:?}"
        );
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Hog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn hello_for(params_nominal: &Path) -> (Hello, ChannelMap) {
    let map = ChannelMap::load(params_nominal).expect("the lab's channel map");
    // six-decentralized's gains: centred magnets.
    (Hello::new(100_000, false, &map.sha256_hex), map.value)
}

/// With the watchdog latched, a client that raises the enable line and
/// toggles the heartbeat gets no current: the amplifiers wait for the
/// enable line to drop (the reset edge), then the latch clears.
fn assert_the_latch_needs_the_enable_edge(bench: &Bench) {
    let map_path = Path::new(ROOT).join("calibration/channels/lab-ni-pcimio.toml");
    let (hello, map) = hello_for(&map_path);
    let params = BogieParams::load(&default_params_path())
        .expect("params")
        .value;
    let mut daq = RemoteDaq::connect(&bench.socket, hello, RemoteOptions::default())
        .expect("a client connects after the daemon's death");
    assert!(daq.welcome().watchdog_latched, "{:?}", daq.welcome());
    assert_eq!(daq.welcome().watchdog_trips, 1);
    let command = CurrentCommand::from_params(&params);
    let mut scan = InputScan::default();
    let mut out = OutputFrame::default();
    for i in 0..6 {
        out.ao_v[map.index.current_command[i]] = command.to_volts(5.0);
    }
    map.index.amplifier_enable.drive(&mut out.do_bits, true);
    let start = Instant::now();
    let mut heartbeat = false;
    while start.elapsed() < Duration::from_millis(200) {
        daq.read_scan(&mut scan).expect("a scan");
        heartbeat = !heartbeat;
        map.index.heartbeat.drive(&mut out.do_bits, heartbeat);
        daq.write(&out).expect("the frame is taken");
        std::thread::sleep(Duration::from_micros(100));
    }
    let t = plant_time(&bench.last());
    let v = bench.wait_until_plant_time(t + 0.02);
    println!(
        "latched bench after 0.2 s of enable high and a live heartbeat: currents {:?} A",
        floats(&v, "current_a")
    );
    assert!(v["watchdog_latched"].as_bool().expect("latched"), "{v}");
    assert!(bools(&v, "amplifiers_enabled").iter().all(|e| !e), "{v}");
    assert!(
        floats(&v, "current_a").iter().all(|c| c.abs() < 0.05),
        "{v}"
    );
    // The reset edge: enable low clears the latch (the amplifiers stay off, enable is low).
    daq.write(&OutputFrame::default()).expect("a safe frame");
    let t = plant_time(&bench.last());
    let v = bench.wait_until_plant_time(t + 0.02);
    assert!(!v["watchdog_latched"].as_bool().expect("latched"), "{v}");
    drop(daq);
    bench.wait_for("the test client's departure", Duration::from_secs(5), |l| {
        l.last().is_some_and(|v| v["client_pid"].is_null())
    });
}

#[test]
fn the_bench_drops_the_bogie_onto_its_skids_when_the_daemon_is_killed_stopped_or_starved() {
    let (maglevd, maglev_sim) = binaries();
    let dir = tempfile::tempdir().expect("a temporary folder");
    write_config(dir.path(), None);
    let nominal_m = BogieParams::load(&default_params_path())
        .expect("params")
        .value
        .gap
        .nominal_m;

    // 1. kill -9 mid-hold.
    let bench = Bench::start(&maglev_sim, dir.path(), "bench-kill");
    let mut daemon = start_daemon(&maglevd, &bench, dir.path(), "daemon-killed");
    let hold_s = bench.wait_for_hold(nominal_m, 0.0);
    daemon.signal("-KILL");
    daemon.wait_exit(Duration::from_secs(5));
    let tripped_s = assert_dropped_onto_the_skids(&bench, hold_s, "kill -9");

    // 3. Restart: the bench's latch refuses current until the enable edge;
    // a new daemon connects (the dead one's connection is gone), re-arms
    // through its own faulted-at-boot latch (`maglevd run` acknowledges at
    // its first tick, SAFETY.md), levitates, and lands on SIGTERM.
    assert_the_latch_needs_the_enable_edge(&bench);
    let restart_after_s = plant_time(&bench.last());
    let mut daemon = start_daemon(&maglevd, &bench, dir.path(), "daemon-restarted");
    let hold_s = bench.wait_for_hold(nominal_m, restart_after_s);
    assert!(hold_s > tripped_s);
    daemon.signal("-TERM");
    let status = daemon.wait_exit(Duration::from_secs(20));
    let summary =
        std::fs::read_to_string(dir.path().join("daemon-restarted.out")).unwrap_or_default();
    println!("restarted daemon: {status}\n{summary}");
    assert_eq!(status.code(), Some(1), "an aborted run exits 1");
    assert!(summary.contains("aborted, landed"), "{summary}");
    let v = bench.wait_until_plant_time(plant_time(&bench.last()) + 0.2);
    assert_eq!(
        trips(&v).len(),
        1,
        "the controlled landing tripped no watchdog: {v}"
    );
    assert!(bools(&v, "on_skid").iter().all(|&s| s), "{v}");
    assert_eq!(v["rail_contacts"], serde_json::json!([0, 0, 0, 0, 0, 0]));
    bench.process.signal("-TERM");
    drop(bench);

    // 2. SIGSTOP mid-hold, on a fresh bench.
    let bench = Bench::start(&maglev_sim, dir.path(), "bench-stop");
    let mut daemon = start_daemon(&maglevd, &bench, dir.path(), "daemon-stopped");
    let hold_s = bench.wait_for_hold(nominal_m, 0.0);
    daemon.signal("-STOP");
    assert_dropped_onto_the_skids(&bench, hold_s, "SIGSTOP");
    // The stopped daemon still holds the bench: a second client is refused.
    let map_path = Path::new(ROOT).join("calibration/channels/lab-ni-pcimio.toml");
    let refusal = RemoteDaq::connect(
        &bench.socket,
        hello_for(&map_path).0,
        RemoteOptions::default(),
    )
    .err()
    .expect("a second client is refused");
    println!("second client: {refusal}");
    assert!(
        refusal.contains("busy") && refusal.contains(&daemon.pid().to_string()),
        "{refusal}"
    );
    // Resumed, the daemon finds its bogie on the skids and its deadlines
    // long past: it fails the run; the latched amplifiers never conduct.
    let resumed_at_s = plant_time(&bench.last());
    daemon.signal("-CONT");
    let out = dir.path().join("daemon-stopped.out");
    assert_the_resumed_run_fails(&mut daemon, &bench, &out, resumed_at_s, "resumed");
    bench.process.signal("-TERM");
    drop(bench);

    // 4. Starved of CPU mid-hold: the daemon's loop pinned to CPU 1 at
    // SCHED_FIFO 60, a busy thread at SCHED_FIFO 80 on CPU 1, the bench
    // (SCHED_FIFO 70) pinned to CPU 0 runs on, and so does its watchdog.
    let starve_dir = dir.path().join("starve");
    std::fs::create_dir(&starve_dir).expect("a folder for the starved run");
    write_config(&starve_dir, Some(1));
    let bench = Bench::start(&maglev_sim, &starve_dir, "bench-starve");
    pin_process(bench.process.pid(), 0);
    let mut daemon = start_daemon(&maglevd, &bench, &starve_dir, "daemon-starved");
    let hold_s = bench.wait_for_hold(nominal_m, 0.0);
    let hog = Hog::start(1, 80);
    assert_dropped_onto_the_skids(&bench, hold_s, "CPU starvation");
    let fed_at_s = plant_time(&bench.last());
    drop(hog);
    let out = starve_dir.join("daemon-starved.out");
    assert_the_resumed_run_fails(&mut daemon, &bench, &out, fed_at_s, "starved");
    bench.process.signal("-TERM");
}
