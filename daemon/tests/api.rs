//! `maglevd serve` and its protocol, driven over a Unix socket in a tempdir:
//! status, roles (observers refused, one operator at a time), garbage and
//! oversized lines, the e-stop latch, and a start then abort that lands.
//! Runs are paced (the default) on a config that tolerates overruns, since a
//! shared test machine is no real-time host; timeouts are generous.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

mod common;

use common::Server;

/// A server on the shipped config with overruns tolerated (a shared test
/// machine is no real-time host).
fn start(extra: &[&str]) -> Server {
    Server::start_with(
        &[(
            "max_consecutive_overruns = 10",
            "max_consecutive_overruns = 1000000000",
        )],
        extra,
    )
}

fn client(server: &Server) -> Client {
    let s = UnixStream::connect(&server.socket).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    Client {
        out: s.try_clone().unwrap(),
        reader: BufReader::new(s),
    }
}

struct Client {
    out: UnixStream,
    reader: BufReader<UnixStream>,
}

impl Client {
    fn send_raw(&mut self, bytes: &[u8]) -> Value {
        self.out.write_all(bytes).expect("write");
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).expect("a reply");
        assert!(n > 0, "the server closed the connection");
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("reply {line:?}: {e}"))
    }

    fn req(&mut self, v: Value) -> Value {
        let mut line = v.to_string();
        line.push('\n');
        self.send_raw(line.as_bytes())
    }

    fn simple(&mut self, name: &str) -> Value {
        self.req(json!({"v": 1, "req": name}))
    }

    /// Takes control and acknowledges the latch the server starts with.
    fn operate(&mut self) {
        assert_ok(&self.simple("take_control"));
        assert_ok(&self.simple("acknowledge"));
    }

    /// The next line the server sends (a stream line or a reply); None at EOF.
    fn next(&mut self) -> Option<Value> {
        let mut line = String::new();
        match self.reader.read_line(&mut line) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line:?}: {e}"))),
        }
    }

    /// Telemetry windows until the run's `finished` event.
    fn windows_until_finished(&mut self) -> Vec<Value> {
        let mut windows = Vec::new();
        loop {
            let v = self
                .next()
                .expect("the stream ended before the run finished");
            match v["stream"].as_str() {
                Some("telemetry") => windows.push(v),
                Some("event") if v["event"] == json!("finished") => return windows,
                _ => {}
            }
        }
    }
}

fn wait_for_run_end(c: &mut Client) -> Value {
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        let s = c.simple("status");
        if s["run"].is_null() && s["runs"].as_u64() > Some(0) {
            return s["last_run"].clone();
        }
        assert!(Instant::now() < deadline, "the run never ended: {s}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Every window's min <= max for every channel it reports.
fn check_window(w: &Value) {
    for key in ["gap_m", "current_a", "flux_density_t", "lateral_m"] {
        let (min, max) = (w[key]["min"].as_array(), w[key]["max"].as_array());
        let (min, max) = (min.expect(key), max.expect(key));
        assert_eq!(min.len(), max.len());
        for (a, b) in min.iter().zip(max) {
            if let (Some(a), Some(b)) = (a.as_f64(), b.as_f64()) {
                assert!(a <= b, "{key}: min {a} > max {b} in {w}");
            }
        }
    }
}

fn assert_ok(r: &Value) {
    assert_eq!(r["ok"], json!(true), "{r}");
    assert_eq!(r["v"], json!(1), "{r}");
}

fn assert_err(r: &Value, contains: &str) {
    assert_eq!(r["ok"], json!(false), "{r}");
    let e = r["error"].as_str().expect("an error string");
    assert!(e.contains(contains), "{e:?} lacks {contains:?}");
}

#[test]
fn status_round_trip_names_the_peer_and_the_socket_is_0660() {
    let server = start(&["--lockstep"]);
    let mode = std::os::unix::fs::PermissionsExt::mode(
        &std::fs::metadata(&server.socket).unwrap().permissions(),
    );
    assert_eq!(mode & 0o777, 0o660);
    let mut c = client(&server);
    let r = c.req(json!({"v": 1, "req": "status", "id": "abc"}));
    assert_ok(&r);
    assert_eq!(r["id"], json!("abc"));
    assert_eq!(r["you"]["pid"], json!(std::process::id()));
    // SAFETY: getuid(2) has no preconditions.
    assert_eq!(r["you"]["uid"], json!(unsafe { libc::getuid() }));
    assert_eq!(r["you_control"], json!(false));
    assert_eq!(r["run"], Value::Null);
    let p = c.simple("procedures");
    assert_ok(&p);
    assert!(p["procedures"]
        .as_array()
        .unwrap()
        .iter()
        .any(|x| x["name"] == json!("six-decentralized")));
}

#[test]
fn observers_are_refused_and_control_is_exclusive() {
    let server = start(&["--lockstep"]);
    let mut a = client(&server);
    let mut b = client(&server);
    let start = json!({"v": 1, "req": "start", "procedure": "six-decentralized"});
    assert_err(&a.req(start.clone()), "observe");
    assert_err(&a.simple("abort"), "observe");
    assert_ok(&a.simple("take_control"));
    let r = b.simple("take_control");
    assert_err(&r, "held by");
    assert_err(&b.req(start.clone()), "observe");
    assert_err(&b.simple("release_control"), "do not hold");
    let s = b.simple("status");
    assert_eq!(s["you_control"], json!(false));
    let a_id = a.simple("status")["you"]["id"].clone();
    assert_eq!(s["controller"]["id"], a_id);
    // Others see who holds control, not its process.
    // SAFETY: getuid(2) has no preconditions.
    assert_eq!(s["controller"]["uid"], json!(unsafe { libc::getuid() }));
    assert_eq!(s["controller"]["pid"], Value::Null, "{s}");
    assert_eq!(s["clients"], json!(2), "{s}");
    assert_ok(&a.simple("release_control"));
    assert_ok(&b.simple("take_control"));
    // The holder's disconnection releases control.
    drop(b);
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let r = a.simple("take_control");
        if r["ok"] == json!(true) {
            break;
        }
        assert!(Instant::now() < deadline, "{r}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn garbage_and_oversized_lines_get_errors_and_the_server_still_answers() {
    let server = start(&["--lockstep"]);
    let mut c = client(&server);
    assert_err(&c.send_raw(b"garbage\n"), "malformed");
    assert_err(&c.send_raw(b"[1,2]\n"), "object");
    assert_err(&c.send_raw(b"{\"req\":\"status\"}\n"), "\"v\"");
    assert_err(&c.send_raw(b"{\"v\":2,\"req\":\"status\"}\n"), "version");
    assert_err(&c.send_raw(b"{\"v\":1,\"req\":\"fly\"}\n"), "unknown");
    assert_err(&c.send_raw(b"{\"v\":1,\"req\":\"start\"}\n"), "procedure");
    assert_err(&c.send_raw(b"\xff\xfe\n"), "malformed");
    let mut big = vec![b'{'; 200 * 1024];
    big.push(b'\n');
    assert_err(&c.send_raw(&big), "longer than");
    assert_ok(&c.simple("status"));
    // A client that sends half a line and goes away does not stall the others.
    {
        let mut half = client(&server);
        half.out.write_all(b"{\"v\":1,").unwrap();
    }
    let mut d = client(&server);
    assert_ok(&d.simple("status"));
    assert_ok(&c.simple("status"));
}

#[test]
fn estop_is_open_to_observers_and_latches_until_the_operator_acknowledges() {
    let server = start(&["--lockstep"]);
    let mut op = client(&server);
    let mut obs = client(&server);
    assert_ok(&op.simple("take_control"));
    // The server starts latched: after a crash the bench may have tripped.
    let s = obs.simple("status");
    assert_eq!(s["estop_latched"], json!(true), "{s}");
    assert_eq!(s["latched_by"], json!("boot"), "{s}");
    let start = json!({"v": 1, "req": "start", "procedure": "six-decentralized"});
    assert_err(&op.req(start.clone()), "starts faulted");
    assert_ok(&op.simple("acknowledge"));
    assert_eq!(obs.simple("status")["latched_by"], Value::Null);
    let r = obs.simple("estop");
    assert_ok(&r);
    assert_eq!(obs.simple("status")["estop_latched"], json!(true));
    assert_eq!(obs.simple("status")["latched_by"], json!("estop"));
    assert_err(&obs.simple("acknowledge"), "observe");
    assert_err(&op.req(start), "e-stop is latched");
    assert_ok(&op.simple("acknowledge"));
    assert_eq!(obs.simple("status")["estop_latched"], json!(false));
    assert_err(
        &op.req(json!({"v": 1, "req": "start", "procedure": "no-such-procedure"})),
        "no such procedure",
    );
    assert_eq!(op.simple("status")["run"], Value::Null);
}

#[test]
fn start_then_abort_lands_and_is_reported() {
    let server = start(&[]);
    let mut op = client(&server);
    let mut obs = client(&server);
    op.operate();
    let r = op.req(json!({"v": 1, "req": "start", "procedure": "six-decentralized"}));
    assert_ok(&r);
    assert_err(
        &op.req(json!({"v": 1, "req": "start", "procedure": "six-decentralized"})),
        "running",
    );
    let s = obs.simple("status");
    assert_eq!(s["run"]["procedure"], json!("six-decentralized"), "{s}");
    // Paced, the procedure takes about 9 s: 1 s in, it is arming or lifting.
    std::thread::sleep(Duration::from_millis(1000));
    assert_err(&obs.simple("abort"), "observe");
    assert_ok(&op.simple("abort"));
    let deadline = Instant::now() + Duration::from_secs(120);
    let last = loop {
        let s = obs.simple("status");
        if s["run"].is_null() {
            break s["last_run"].clone();
        }
        assert!(Instant::now() < deadline, "the run never ended: {s}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(last["aborted"], json!(true), "{last}");
    assert_eq!(last["landed"], json!(true), "{last}");
    assert_eq!(last["succeeded"], json!(false), "{last}");
    let log = PathBuf::from(last["log"].as_str().expect("a log path"));
    assert!(log.starts_with(server.dir.path()), "{}", log.display());
    assert!(log.is_file());
}

#[test]
fn losing_the_operator_during_a_run_lands_the_bogie() {
    let server = start(&[]);
    let mut op = client(&server);
    let mut obs = client(&server);
    op.operate();
    assert_ok(&op.req(json!({"v": 1, "req": "start", "procedure": "six-decentralized"})));
    std::thread::sleep(Duration::from_millis(1000));
    drop(op);
    let deadline = Instant::now() + Duration::from_secs(120);
    let last = loop {
        let s = obs.simple("status");
        if s["run"].is_null() {
            break s["last_run"].clone();
        }
        assert!(Instant::now() < deadline, "the run never ended: {s}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(last["aborted"], json!(true), "{last}");
    assert_eq!(last["landed"], json!(true), "{last}");
    assert_eq!(last["succeeded"], json!(false), "{last}");
    assert!(obs.simple("status")["controller"].is_null());
}

#[test]
fn ctl_prints_one_reply_per_request_on_one_connection() {
    let server = start(&["--lockstep"]);
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .arg("ctl")
        .arg("--socket")
        .arg(&server.socket)
        .args([
            "take_control",
            r#"{"v":1,"req":"status"}"#,
            "release_control",
        ])
        .output()
        .expect("ctl runs");
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    let replies: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(replies.len(), 3, "{text}");
    assert_eq!(replies[1]["you_control"], json!(true));
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .arg("ctl")
        .arg("--socket")
        .arg(&server.socket)
        .args(["abort", "status"])
        .output()
        .expect("ctl runs");
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(["ctl", "--socket"])
        .arg(server.dir.path().join("nobody.sock"))
        .arg("status")
        .output()
        .expect("ctl runs");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
}

#[test]
fn telemetry_during_a_lockstep_run_is_decimated_with_min_and_max() {
    let server = start(&["--lockstep"]);
    let mut sub = client(&server);
    let mut op = client(&server);
    assert_err(
        &sub.req(json!({"v": 1, "req": "subscribe_telemetry", "rate_hz": 5000})),
        "rate_hz",
    );
    let r = sub.req(json!({"v": 1, "req": "subscribe_telemetry", "rate_hz": 100, "id": 9}));
    assert_ok(&r);
    assert_eq!(r["id"], json!(9));
    assert_eq!(r["subscribed"]["rate_hz"], json!(100.0));
    op.operate();
    assert_ok(&op.req(json!({"v": 1, "req": "start", "procedure": "six-decentralized"})));
    let windows = sub.windows_until_finished();
    assert!(windows.len() > 100, "{} windows", windows.len());
    let mut last_tick = None;
    let mut stages = std::collections::BTreeSet::new();
    for (k, w) in windows.iter().enumerate() {
        assert_eq!(w["v"], json!(1));
        let ticks = w["ticks"].as_u64().unwrap();
        if k + 1 < windows.len() {
            assert_eq!(ticks, 100, "10 kHz / 100 Hz: {w}");
        } else {
            // The run's last window, sent before `finished`, may be short.
            assert!((1..=100).contains(&ticks), "the last window: {w}");
        }
        check_window(w);
        let tick = w["tick"].as_u64().unwrap();
        if let Some(t) = last_tick {
            assert!(tick > t, "windows out of order");
            if w["tap_dropped"] == json!(0) {
                assert_eq!(tick, t + 100, "a window missing");
            }
        }
        last_tick = Some(tick);
        stages.insert(w["stage"].as_str().unwrap().to_string());
        // Plausible gaps: between the rail and the skids' travel.
        for g in w["gap_m"]["min"]
            .as_array()
            .unwrap()
            .iter()
            .chain(w["gap_m"]["max"].as_array().unwrap())
        {
            let g = g.as_f64().expect("a gap");
            assert!((0.0..0.03).contains(&g), "gap {g} in {w}");
        }
    }
    assert!(stages.contains("hold"), "{stages:?}");
    // In the hold the gaps are near the nominal 10 mm.
    let hold = windows
        .iter()
        .rev()
        .find(|w| w["stage"] == json!("hold") && w["stage_first"] == json!("hold"))
        .unwrap();
    for g in hold["gap_m"]["max"].as_array().unwrap() {
        let g = g.as_f64().unwrap();
        assert!((0.007..0.013).contains(&g), "hold gap {g} in {hold}");
    }
    let last = wait_for_run_end(&mut op);
    assert_eq!(last["succeeded"], json!(true), "{last}");
    assert_ok(&sub.simple("unsubscribe_telemetry"));
}

#[test]
fn a_client_that_stops_reading_is_dropped_and_does_not_delay_another() {
    let server = start(&["--lockstep"]);
    let mut stalled = client(&server);
    let mut reader = client(&server);
    let mut op = client(&server);
    // The stalled client asks for twenty times the reader's lines. The
    // reader must drain its own as fast as a lockstep run makes them, on a
    // machine that runs the other tests beside it: at 50 Hz its queue holds
    // over half the run, at 1000 Hz a thirtieth (seen to overflow in CI).
    let sub = |rate_hz: u32| json!({"v": 1, "req": "subscribe_telemetry", "rate_hz": rate_hz});
    assert_ok(&stalled.req(sub(1000)));
    assert_ok(&reader.req(sub(50)));
    op.operate();
    assert_ok(&op.req(json!({"v": 1, "req": "start", "procedure": "six-decentralized"})));
    // The reader gets the whole run, every window in order, while the
    // stalled client reads nothing: it is never held up behind it (a
    // writer blocked on the stalled socket would end in the read timeout)
    // and loses no line to it (a full queue would have dropped it too).
    let windows = reader.windows_until_finished();
    assert!(windows.len() > 300, "{} windows", windows.len());
    for w in &windows {
        check_window(w);
    }
    for pair in windows.windows(2) {
        let tick = |w: &Value| w["tick"].as_u64().unwrap();
        if pair[1]["tap_dropped"] == json!(0) {
            assert_eq!(tick(&pair[1]), tick(&pair[0]) + 200, "10 kHz / 50 Hz");
        }
    }
    let last = wait_for_run_end(&mut op);
    assert_eq!(last["succeeded"], json!(true), "{last}");
    // The stalled client was dropped: what was queued, then the end of the stream.
    // (The last line may be cut short by the shutdown.)
    let mut got = 0usize;
    let mut line = String::new();
    while stalled.reader.read_line(&mut line).unwrap_or(0) > 0 {
        if line.ends_with('\n') {
            let v: Value = serde_json::from_str(&line).unwrap();
            if v["stream"] == json!("telemetry") {
                got += 1;
            }
        }
        line.clear();
    }
    // Undropped, it would have had twenty windows for each of the reader's.
    assert!(
        got < 10 * windows.len(),
        "the stalled client got {got} of {}",
        20 * windows.len()
    );
    let s = op.simple("status");
    assert_eq!(s["clients"], json!(2), "{s}");
}

#[test]
fn tcp_needs_the_token_on_its_first_line() {
    use std::net::TcpStream;
    let token_dir = tempfile::tempdir().unwrap();
    let token_file = token_dir.path().join("token");
    std::fs::write(&token_file, "s3cret-token\n").unwrap();
    let server = start(&[
        "--lockstep",
        "--tcp",
        "0",
        "--token-file",
        token_file.to_str().unwrap(),
    ]);
    let port = client(&server).simple("status")["tcp_port"]
        .as_u64()
        .expect("a tcp port") as u16;
    let talk = |first: &str| -> (Vec<Value>, TcpStream) {
        let s = TcpStream::connect(("127.0.0.1", port)).expect("tcp connect");
        s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
        let mut out = s.try_clone().unwrap();
        out.write_all(first.as_bytes()).unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        let mut lines: Vec<Value> = vec![serde_json::from_str(&line).unwrap()];
        if lines[0]["ok"] == json!(false) {
            // Refused: the server closes the connection.
            line.clear();
            assert_eq!(r.read_line(&mut line).unwrap_or(0), 0, "{line}");
        } else {
            out.write_all(b"{\"v\":1,\"req\":\"status\"}\n").unwrap();
            line.clear();
            r.read_line(&mut line).unwrap();
            lines.push(serde_json::from_str(&line).unwrap());
        }
        (lines, s)
    };
    let (r, _) = talk("{\"v\":1,\"req\":\"status\"}\n");
    assert_err(&r[0], "authentication required");
    let (r, _) = talk("{\"v\":1,\"req\":\"auth\",\"token\":\"wrong\"}\n");
    assert_err(&r[0], "wrong token");
    let (r, _) = talk("{\"v\":1,\"req\":\"auth\",\"token\":\"s3cret-toke\"}\n");
    assert_err(&r[0], "wrong token");
    let (r, _) = talk("garbage\n");
    assert_err(&r[0], "authentication required");
    let (r, _) = talk("{\"v\":1,\"req\":\"auth\",\"token\":\"s3cret-token\"}\n");
    assert_ok(&r[0]);
    assert_eq!(r[0]["authenticated"], json!(true));
    assert_ok(&r[1]);
    assert!(
        r[1]["you"]["tcp"]
            .as_str()
            .unwrap()
            .starts_with("127.0.0.1:"),
        "{}",
        r[1]
    );
    // The Unix socket needs no auth.
    assert_err(
        &client(&server).req(json!({"v": 1, "req": "auth", "token": "x"})),
        "Unix socket",
    );
    // --tcp without --token-file is refused at the command line.
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .args(["serve", "--tcp", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
}

/// 10,000 request lines, near misses of the protocol and arbitrary bytes
/// (every request name, with and without its arguments, wrong types,
/// repeated keys, long lines), against the live server on one connection:
/// each gets exactly one reply, in order (a `status` sentinel after each
/// proves no second reply and no silence), and the server keeps answering.
#[test]
fn every_request_line_gets_exactly_one_reply_from_the_live_server() {
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};
    let server = start(&["--lockstep"]);
    let c = std::cell::RefCell::new(client(&server));
    let mut runner = TestRunner::new(Config {
        cases: 10_000,
        failure_persistence: None,
        ..Config::default()
    });
    let mut known = maglevd::api::protocol::REQUESTS.to_vec();
    known.extend(["fly", ""]);
    let names = prop::sample::select(known);
    let values = prop::sample::select(vec![
        "1",
        "0",
        "-1",
        "1e999",
        "null",
        "true",
        "\"x\"",
        "[]",
        "{}",
        "0.0105",
        "1000",
        "\"six-nonexistent\"",
        "7",
        "\"\\u0000\"",
    ]);
    let keys = prop::sample::select(vec![
        "v",
        "req",
        "id",
        "procedure",
        "rate_hz",
        "events",
        "gap_m",
        "magnet",
        "token",
    ]);
    let shaped = (names, prop::collection::vec((keys, values), 0..4)).prop_map(|(name, kv)| {
        let mut line = format!("{{\"v\":1,\"req\":\"{name}\"");
        for (k, v) in kv {
            line += &format!(",\"{k}\":{v}");
        }
        line + "}"
    });
    let bytes = prop::collection::vec(
        any::<u8>().prop_filter("no newline", |b| *b != b'\n'),
        1..300,
    )
    .prop_map(|v| String::from_utf8_lossy(&v).into_owned());
    let long = Just("x".repeat(70 * 1024));
    let line = prop_oneof![8 => shaped, 4 => bytes, 1 => long]
        .prop_filter("not blank", |l| !l.trim().is_empty());
    let count = std::cell::Cell::new(0u64);
    runner
        .run(&line, |l| {
            count.set(count.get() + 1);
            let n = count.get();
            let mut c = c.borrow_mut();
            let sentinel = format!("{{\"v\":1,\"req\":\"status\",\"id\":\"sentinel-{n}\"}}\n");
            c.out
                .write_all(format!("{l}\n{sentinel}").as_bytes())
                .unwrap();
            let mut replies = 0;
            loop {
                let v = c.next().expect("the server answers");
                if v.get("stream").is_some() {
                    continue;
                }
                if v["id"] == json!(format!("sentinel-{n}")) {
                    break;
                }
                prop_assert_eq!(&v["v"], &json!(1));
                prop_assert!(v["ok"].is_boolean(), "{}", v);
                replies += 1;
            }
            prop_assert_eq!(replies, 1, "line {:?}", l);
            Ok(())
        })
        .unwrap();
    assert_ok(&c.borrow_mut().simple("status"));
}

#[test]
fn set_gap_in_the_hold_moves_the_gap_and_out_of_range_or_observers_are_refused() {
    // Paced: the hold lasts 4 s of wall time, long enough to ask in it.
    let server = start(&[]);
    let mut sub = client(&server);
    let mut op = client(&server);
    let mut obs = client(&server);
    let set = |g: f64| json!({"v": 1, "req": "set_gap", "gap_m": g});
    assert_err(&op.req(set(0.0105)), "observe");
    op.operate();
    assert_err(&op.req(set(0.0105)), "no run");
    assert_ok(
        &sub.req(json!({"v": 1, "req": "subscribe_telemetry", "rate_hz": 50, "events": false})),
    );
    assert_ok(&op.req(json!({"v": 1, "req": "start", "procedure": "six-centralized"})));
    // Wait for the hold.
    loop {
        let w = sub.next().expect("telemetry");
        if w["stream"] == json!("telemetry") && w["stage_first"] == json!("hold") {
            break;
        }
    }
    assert_err(&obs.req(set(0.0105)), "observe");
    assert_err(&op.req(set(0.03)), "skids");
    assert_err(&op.req(set(0.0045)), "min_safe_m");
    // One corner off the others bends the stiff frame: refused.
    assert_err(
        &op.req(json!({"v": 1, "req": "set_gap", "gap_m": 0.0105, "magnet": 1})),
        "stiffness",
    );
    // The ends are inclusive, typed as documented (the last command wins).
    for edge in [0.0055, 0.0175] {
        assert_ok(&op.req(set(edge)));
    }
    let r = op.req(set(0.0112));
    assert_ok(&r);
    // The gaps follow: by the end of the hold they sit near 11.2 mm.
    let mut last_hold = None;
    let mut max_step = 0.0f64;
    let mut prev: Option<f64> = None;
    loop {
        let w = sub.next().expect("telemetry");
        if w["stream"] != json!("telemetry") {
            continue;
        }
        if w["stage"] != json!("hold") {
            if last_hold.is_some() {
                break;
            }
            continue;
        }
        let mean: f64 = w["gap_m"]["max"]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| g.as_f64().unwrap())
            .sum::<f64>()
            / 6.0;
        if let Some(p) = prev {
            max_step = max_step.max((mean - p).abs());
        }
        prev = Some(mean);
        last_hold = Some(w);
    }
    let last = last_hold.expect("hold windows after the set_gap");
    for g in last["gap_m"]["min"].as_array().unwrap() {
        let g = g.as_f64().unwrap();
        assert!(
            (0.0109..0.0115).contains(&g),
            "gap {g} at the hold's end: {last}"
        );
    }
    // Ramped: no 20 ms window moves the gap by more than 0.2 mm.
    assert!(max_step < 0.0002, "a step of {max_step} m between windows");
    let end = wait_for_run_end(&mut op);
    assert_eq!(end["succeeded"], json!(true), "{end}");
}

/// The name of this process's primary group.
fn primary_group_name() -> String {
    // SAFETY: getgrgid's static entry is copied at once.
    unsafe {
        let g = libc::getgrgid(libc::getgid());
        assert!(!g.is_null());
        std::ffi::CStr::from_ptr((*g).gr_name)
            .to_string_lossy()
            .into_owned()
    }
}

#[test]
fn a_configured_group_admits_its_members_to_control() {
    let group = primary_group_name();
    let server = start(&["--lockstep", "--group", &group]);
    let mut c = client(&server);
    assert_eq!(c.simple("status")["you_may_control"], json!(true));
    assert_ok(&c.simple("take_control"));
    // A group without our uid refuses us, unless we are root (always admitted);
    // the rule itself is unit-tested in api::server.
    // SAFETY: getuid has no preconditions.
    if unsafe { libc::getuid() } != 0 {
        let mut other = None;
        for name in ["root", "daemon", "bin", "sys", "adm", "nogroup"] {
            if name != group {
                if let Ok(g) = maglevd::api::lookup_group(name) {
                    // SAFETY: getgid has no preconditions.
                    if g.gid != unsafe { libc::getgid() } && g.members.is_empty() {
                        other = Some(name);
                        break;
                    }
                }
            }
        }
        if let Some(name) = other {
            let server = start(&["--lockstep", "--group", name]);
            let mut c = client(&server);
            let r = c.simple("take_control");
            if r["ok"] == json!(false) {
                assert_err(&r, name);
            }
        }
    }
}

#[test]
fn an_unknown_group_makes_serve_exit_with_one_sentence() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_maglevd"))
        .arg("serve")
        .arg("--socket")
        .arg(dir.path().join("s.sock"))
        .args(["--group", "no-such-group-maglevd"])
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("there is no group named `no-such-group-maglevd`"),
        "{err}"
    );
    assert!(!dir.path().join("s.sock").exists());
}

#[test]
fn the_last_telemetry_window_shows_the_latched_estop_to_every_subscriber() {
    let server = start(&["--lockstep"]);
    let mut op = client(&server);
    let (lift_tx, lift_rx) = std::sync::mpsc::channel();
    // Each subscriber read on its own thread, as fast as the run makes lines.
    let readers: Vec<_> = [1000u32, 7]
        .into_iter()
        .map(|rate| {
            let mut c = client(&server);
            let r = c.req(json!({"v": 1, "req": "subscribe_telemetry", "rate_hz": rate}));
            assert_ok(&r);
            // The latch comes first, as it stands.
            let l = c.next().unwrap();
            assert_eq!(l["stream"], json!("latch"), "{l}");
            assert_eq!(l["latched_by"], json!("boot"), "{l}");
            let lift = lift_tx.clone();
            std::thread::spawn(move || {
                let (mut last, mut latch) = (None, None);
                loop {
                    let v = c.next().expect("the stream");
                    match v["stream"].as_str() {
                        Some("telemetry") => {
                            if v["stage"] == json!("lift") {
                                let _ = lift.send(());
                            }
                            last = Some(v);
                        }
                        Some("latch") => latch = Some(v),
                        Some("event") if v["event"] == json!("finished") => break,
                        _ => {}
                    }
                }
                (rate, last.expect("windows"), latch.expect("the latch line"))
            })
        })
        .collect();
    op.operate();
    assert_ok(&op.req(json!({"v": 1, "req": "start", "procedure": "six-decentralized"})));
    lift_rx.recv().expect("a subscriber saw the lift");
    assert_ok(&op.simple("estop"));
    let last_run = wait_for_run_end(&mut op);
    let ticks = last_run["ticks"].as_u64().expect("ticks");
    for r in readers {
        let (rate, last, latch) = r.join().expect("a subscriber");
        let end = last["tick"].as_u64().unwrap() + last["ticks"].as_u64().unwrap() - 1;
        println!(
            "{rate} Hz: last window ticks {}..={end} of {ticks}, first fault {}",
            last["tick"], last["first_fault"]
        );
        assert_eq!(
            end + 1,
            ticks,
            "{rate} Hz: the run's last ticks are in its last window: {last}"
        );
        assert_eq!(
            last["first_fault"],
            json!("software_estop"),
            "{rate} Hz: {last}"
        );
        assert_eq!(last["amplifier_enable"], json!(false), "{rate} Hz: {last}");
        assert_eq!(latch["latched_by"], json!("estop"), "{rate} Hz: {latch}");
    }
}
