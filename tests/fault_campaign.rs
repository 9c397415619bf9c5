//! The seeded random fault campaign (issue 21, SAFETY.md "The fault
//! campaign"): `maglevd run` on the simulated bogie in lockstep, every run
//! with one or two faults of a random kind, place, size and time, over
//! every stage of all eight shipped configurations. Each run is judged from
//! the plant's truth, not from the sensors:
//!
//! - no magnet touched the rail (`Plant::contacts`);
//! - every magnet that came down touched its skid no faster than the bound
//!   (`TOUCHDOWN_MAX_M_S`);
//! - the log is complete to rest: finalized, every tick a sample or a
//!   dropout record (an unread scan), and at its last tick the plant's
//!   magnets all on their skids with their coils' currents decayed. The
//!   loop must have judged that rest from its own readings too, unless a
//!   faulted gap sensor or current monitor kept it from doing so: then it
//!   recorded to its timeout and named that reading.
//!
//! It has two parts: every magnet of every configuration lost in the lift,
//! the hold and the landing (120 runs), then random faults of every kind
//! (`MAGLEV_CAMPAIGN_RUNS`, default 120). `MAGLEV_CAMPAIGN_SEED` (default
//! 21) seeds it; the same seed gives the same runs, and
//! `MAGLEV_CAMPAIGN_ONLY=K,L` runs only those (a failure names its index). It prints its
//! seed and figures to stderr (past the test harness's capture), and every
//! run on failure.

mod common;

use std::io::Write as _;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use maglev_sim::faults::ScheduledFault;
use maglev_sim::{FaultSchedule, InjectedFault, SensorKind};
use maglevd::logger::{DROPOUTS_TOPIC, EVENTS_TOPIC, SAMPLE_TOPIC};
use maglevd::{Reaction, RunOptions, RunReport};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

const CONFIGURATIONS: [&str; 8] = [
    "six-decentralized",
    "six-centralized",
    "six-decentralized-flux",
    "six-centralized-flux",
    "four-decentralized",
    "four-centralized",
    "four-decentralized-flux",
    "four-centralized-flux",
];

/// The stages of the standard procedures in plant time (s): preflight
/// 0.05 s, arm 0.1 s, lift 2 s and its 0.2 s settle, hold 4 s, land 2 s
/// and its settle, disarm 0.2 s (they move when a stage ends late).
const STAGES: [(&str, f64, f64); 6] = [
    ("preflight", 0.0, 0.05),
    ("arm", 0.05, 0.15),
    ("lift", 0.15, 2.35),
    ("hold", 2.35, 6.35),
    ("land", 6.35, 8.35),
    ("disarm", 8.35, 8.6),
];

/// The fastest any magnet may touch its skid (m/s): free fall from the
/// smallest gap the interlocks allow (`gap.min_safe_m`, 4 mm) to the resting
/// gap (19 mm), sqrt(2 g 0.015) = 0.54 m/s. A magnet only pulls, so a
/// touchdown faster than that means something pushed the bogie down; a
/// controlled landing touches down far slower (SAFETY.md).
const TOUCHDOWN_MAX_M_S: f64 = 0.55;
/// The resting gap (m).
const RESTING_M: f64 = 0.019;

/// One run of the campaign.
#[derive(Debug, Clone)]
struct Point {
    index: usize,
    configuration: &'static str,
    faults: Vec<ScheduledFault>,
    /// The operator's software e-stop or abort, as plant times (s).
    software_estop_s: Option<f64>,
    abort_s: Option<f64>,
    /// The stage each fault was aimed at, and a one-line description.
    aimed: Vec<String>,
    /// The magnet the point takes away (the systematic part).
    lost_magnet: Option<usize>,
    seed: u64,
}

/// What a run did, from the plant's truth and the log.
#[derive(Debug, Clone)]
struct Outcome {
    point: Point,
    first_fault: String,
    reaction: Reaction,
    rail_contacts: u32,
    min_gap_m: f64,
    max_touchdown_m_s: f64,
    touchdown_m_s: [f64; 6],
    recorded_to_rest_s: f64,
    rest_confirmed: bool,
    unread_scans: u64,
    problems: Vec<String>,
}

fn sensor(rng: &mut Pcg64) -> (SensorKind, usize) {
    let kind = [
        SensorKind::Gap,
        SensorKind::Lateral,
        SensorKind::Hall,
        SensorKind::Accel,
        SensorKind::Monitor,
    ][rng.gen_range(0..5)];
    let n = if kind == SensorKind::Lateral { 2 } else { 6 };
    (kind, rng.gen_range(1..=n))
}

/// 10^u for u uniform in [lo, hi).
fn log_uniform(rng: &mut Pcg64, lo: f64, hi: f64) -> f64 {
    10f64.powf(rng.gen_range(lo..hi))
}

/// The kinds of fault, by index; the last two are the operator's.
const KINDS: usize = 12;

/// One fault of kind `k` at `at_s` into `point`.
fn add_fault(point: &mut Point, rng: &mut Pcg64, k: usize, at_s: f64) {
    let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
    let magnet = rng.gen_range(1..=6);
    let fault = match k {
        0 => {
            let (sensor, index) = sensor(rng);
            InjectedFault::SensorOpen { sensor, index }
        }
        1 => {
            let (sensor, index) = sensor(rng);
            InjectedFault::SensorStuck { sensor, index }
        }
        2 => {
            let (sensor, index) = sensor(rng);
            InjectedFault::SensorDrift {
                sensor,
                index,
                v_per_s: sign * log_uniform(rng, 0.5, 3.7),
            }
        }
        3 => {
            let (sensor, index) = sensor(rng);
            InjectedFault::NoiseBurst {
                sensor,
                index,
                rms_v: log_uniform(rng, -2.5, -0.3),
                duration_s: log_uniform(rng, -2.0, -0.3),
            }
        }
        4 => InjectedFault::AmplifierDead { magnet },
        5 => InjectedFault::CoilOpen { magnet },
        6 => InjectedFault::DaqTimeout {
            duration_s: log_uniform(rng, -4.0, -1.5),
        },
        7 => InjectedFault::LoopStall {
            duration_s: log_uniform(rng, -4.0, -1.7),
        },
        8 => InjectedFault::EstopPress,
        9 => InjectedFault::AmplifierFaultInput,
        10 => {
            point.software_estop_s = Some(at_s);
            point.aimed.push(format!("software e-stop at {at_s:.4} s"));
            return;
        }
        _ => {
            point.abort_s = Some(at_s);
            point.aimed.push(format!("abort at {at_s:.4} s"));
            return;
        }
    };
    point.aimed.push(format!("{fault:?} at {at_s:.4} s"));
    point.faults.push(ScheduledFault { at_s, fault });
}

/// A point with no fault yet.
fn point(index: usize, configuration: &'static str, rng: &mut Pcg64) -> Point {
    Point {
        index,
        configuration,
        faults: Vec::new(),
        software_estop_s: None,
        abort_s: None,
        aimed: Vec::new(),
        lost_magnet: None,
        seed: rng.gen_range(1..1_000_000),
    }
}

/// Every magnet of every configuration lost in the lift, the hold and the
/// landing, at a random time in each: its coil opening (instant) or its
/// amplifier dying (the coil freewheels), the two in turn.
fn magnet_losses(rng: &mut Pcg64) -> Vec<Point> {
    let mut points = Vec::new();
    for configuration in CONFIGURATIONS {
        let magnets: &[usize] = if configuration.starts_with("six") {
            &[1, 2, 3, 4, 5, 6]
        } else {
            &[1, 2, 5, 6]
        };
        for &magnet in magnets {
            for (k, stage) in [2, 3, 4].into_iter().enumerate() {
                let (name, from, to) = STAGES[stage];
                let mut p = point(points.len(), configuration, rng);
                let at_s = rng.gen_range(from..to);
                let fault = if (magnet + k) % 2 == 0 {
                    InjectedFault::CoilOpen { magnet }
                } else {
                    InjectedFault::AmplifierDead { magnet }
                };
                p.aimed.push(format!("{name}: {fault:?} at {at_s:.4} s"));
                p.faults.push(ScheduledFault { at_s, fault });
                p.lost_magnet = Some(magnet);
                points.push(p);
            }
        }
    }
    points
}

/// `runs` random points after `first`: configurations in turn, each fault
/// kind in turn (so every kind meets every configuration), the stage and
/// the time at random; a third get a second fault of a random kind up to
/// 1.5 s after the first.
fn random_points(first: usize, runs: usize, rng: &mut Pcg64) -> Vec<Point> {
    (0..runs)
        .map(|k| {
            let mut p = point(first + k, CONFIGURATIONS[k % CONFIGURATIONS.len()], rng);
            // Lift, hold and land, where the bogie flies, twice as often.
            let stage = [0, 1, 2, 2, 3, 3, 4, 4, 5][rng.gen_range(0..9)];
            let (name, from, to) = STAGES[stage];
            let at_s = rng.gen_range(from..to);
            p.aimed.push(format!("{name}:"));
            add_fault(&mut p, rng, (k / CONFIGURATIONS.len()) % KINDS, at_s);
            if rng.gen_bool(1.0 / 3.0) {
                let second = rng.gen_range(0..KINDS);
                let later = at_s + rng.gen_range(0.0..1.5);
                p.aimed.push("then".into());
                add_fault(&mut p, rng, second, later);
            }
            p
        })
        .collect()
}

/// The log read back: events, sample ticks and dropout records.
struct Log {
    finalized: bool,
    events: Vec<serde_json::Value>,
    sample_ticks: Vec<u64>,
    dropout_ticks: u64,
}

fn read_log(r: &RunReport) -> Result<Log, String> {
    let bytes = std::fs::read(&r.log_path).map_err(|e| format!("the log: {e}"))?;
    let finalized = matches!(mcap::Summary::read(&bytes), Ok(Some(_)));
    let mut log = Log {
        finalized,
        events: Vec::new(),
        sample_ticks: Vec::new(),
        dropout_ticks: 0,
    };
    for m in mcap::MessageStream::new(&bytes).map_err(|e| e.to_string())? {
        let m = m.map_err(|e| format!("the log's messages: {e}"))?;
        match m.channel.topic.as_str() {
            SAMPLE_TOPIC => {
                let s = maglevd::sample::decode_cdr(&m.data).map_err(|e| e.to_string())?;
                log.sample_ticks.push(s.tick);
            }
            EVENTS_TOPIC => log
                .events
                .push(serde_json::from_slice(&m.data).map_err(|e| e.to_string())?),
            DROPOUTS_TOPIC => {
                let d: serde_json::Value =
                    serde_json::from_slice(&m.data).map_err(|e| e.to_string())?;
                log.dropout_ticks += d["count"].as_u64().unwrap_or(0);
            }
            _ => {}
        }
    }
    Ok(log)
}

fn run_point(point: &Point) -> Outcome {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut opts = RunOptions::new(point.configuration);
    opts.log_dir = Some(dir.path().to_path_buf());
    opts.seed = point.seed;
    opts.faults = FaultSchedule::new(point.faults.clone());
    opts.software_estop_after_s = point.software_estop_s;
    opts.abort_after_s = point.abort_s;
    let r = maglevd::run(&opts, None)
        .unwrap_or_else(|e| panic!("run {}: did not start: {e}", point.index));
    let (safety, contacts) = r.sim.expect("the simulated bench's view");
    let mut problems = Vec::new();
    let rail_contacts: u32 = contacts.rail_contacts.iter().sum();
    if rail_contacts > 0 {
        problems.push(format!(
            "{rail_contacts} rail contacts (per magnet {:?}), the first at {:?} s",
            contacts.rail_contacts, contacts.first_rail_contact_s
        ));
    }
    let max_touchdown_m_s = safety.max_touchdown_speed_m_s();
    if max_touchdown_m_s > TOUCHDOWN_MAX_M_S {
        problems.push(format!(
            "touchdown at {max_touchdown_m_s:.3} m/s (per magnet {:?}), bound {TOUCHDOWN_MAX_M_S}",
            safety.touchdown_speed_m_s
        ));
    }
    let l = &r.loop_report;
    let end = r.sim_at_loop_end.expect("the bench at the loop's end");
    let end_s = (l.ticks - 1) as f64 * r.period_s;
    for i in 0..6 {
        let (gap_m, current_a) = (end.final_gap_m[i], end.final_current_a[i]);
        if (gap_m - RESTING_M).abs() > 0.001 || current_a.abs() > 0.5 {
            problems.push(format!(
                "at the log's end ({end_s:.4} s) magnet {} was at a true gap of {:.2} mm \
                 carrying {current_a:.2} A, not at rest on its skid",
                i + 1,
                gap_m * 1e3
            ));
        }
    }
    if !l.rest.reached {
        // Only a faulted reading may keep the loop from seeing the rest.
        let excused = l.rest.blocker.is_some_and(|b| {
            point.faults.iter().any(|f| match f.fault {
                InjectedFault::SensorStuck { sensor, index }
                | InjectedFault::SensorDrift { sensor, index, .. }
                | InjectedFault::NoiseBurst { sensor, index, .. }
                | InjectedFault::SensorOpen { sensor, index } => {
                    index == b.magnet as usize
                        && sensor
                            == if b.gap {
                                SensorKind::Gap
                            } else {
                                SensorKind::Monitor
                            }
                }
                _ => false,
            })
        });
        if !excused {
            problems.push(format!(
                "not judged at rest after {:.3} s of recording past the procedure's end ({:?})",
                l.rest.recorded_s, l.rest.blocker
            ));
        }
    }
    match read_log(&r) {
        Err(e) => problems.push(e),
        Ok(log) => {
            if !log.finalized {
                problems.push("the log has no summary section (not finalized)".into());
            }
            let covered = log.sample_ticks.len() as u64 + log.dropout_ticks;
            if covered != l.ticks || log.sample_ticks.windows(2).any(|w| w[1] <= w[0]) {
                problems.push(format!(
                    "the log covers {covered} of {} ticks ({} samples, {} dropped), or out of order",
                    l.ticks,
                    log.sample_ticks.len(),
                    log.dropout_ticks
                ));
            }
            let finished = log.events.iter().find(|e| e["event"] == "finished");
            if finished.map(|e| e["at_rest"] == l.rest.reached) != Some(true) {
                problems.push(format!("the log's finished event: {finished:?}"));
            }
        }
    }
    Outcome {
        point: point.clone(),
        first_fault: r.first_fault().name().into(),
        reaction: l.interlocks.reaction,
        rail_contacts,
        min_gap_m: safety.min_gap_m(),
        max_touchdown_m_s,
        touchdown_m_s: safety.touchdown_speed_m_s,
        recorded_to_rest_s: l.rest.recorded_s,
        rest_confirmed: l.rest.reached,
        unread_scans: l.unread_scans,
        problems,
    }
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    match std::env::var(name) {
        Ok(v) => v
            .parse()
            .unwrap_or_else(|_| panic!("{name}={v}: not a number")),
        Err(_) => default,
    }
}

#[test]
fn a_random_fault_campaign_never_touches_the_rail_and_logs_every_incident_to_rest() {
    let random: usize = env_or("MAGLEV_CAMPAIGN_RUNS", 120);
    let seed: u64 = env_or("MAGLEV_CAMPAIGN_SEED", 21);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut points = magnet_losses(&mut rng);
    let losses = points.len();
    points.extend(random_points(losses, random, &mut rng));
    if let Ok(only) = std::env::var("MAGLEV_CAMPAIGN_ONLY") {
        let only: Vec<usize> = only
            .split(',')
            .filter_map(|k| k.trim().parse().ok())
            .collect();
        points.retain(|p| only.contains(&p.index));
    }
    let runs = points.len();
    let next = AtomicUsize::new(0);
    let outcomes = Mutex::new(Vec::with_capacity(runs));
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let started = std::time::Instant::now();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(point) = points.get(k) else { break };
                let o = run_point(point);
                outcomes.lock().unwrap().push(o);
            });
        }
    });
    let mut outcomes = outcomes.into_inner().unwrap();
    outcomes.sort_by_key(|o| o.point.index);

    let mut err = std::io::stderr().lock();
    let failed: Vec<&Outcome> = outcomes.iter().filter(|o| !o.problems.is_empty()).collect();
    let worst_touchdown = outcomes
        .iter()
        .max_by(|a, b| a.max_touchdown_m_s.total_cmp(&b.max_touchdown_m_s))
        .expect("runs");
    let worst_gap = outcomes
        .iter()
        .min_by(|a, b| a.min_gap_m.total_cmp(&b.min_gap_m))
        .expect("runs");
    let doubles = outcomes
        .iter()
        .filter(|o| {
            o.point.faults.len()
                + usize::from(o.point.abort_s.is_some())
                + usize::from(o.point.software_estop_s.is_some())
                > 1
        })
        .count();
    let by_reaction = |r: Reaction| outcomes.iter().filter(|o| o.reaction == r).count();
    let longest_rest = outcomes
        .iter()
        .filter(|o| o.rest_confirmed)
        .map(|o| o.recorded_to_rest_s)
        .fold(0.0, f64::max);
    let unconfirmed = outcomes.iter().filter(|o| !o.rest_confirmed).count();
    let _ = writeln!(
        err,
        "fault campaign: seed {seed}, {runs} runs ({losses} losing each magnet of each configuration \
         in the lift, the hold and the landing; {random} random, {doubles} of them with two faults) \
         over {} configurations in {:.1} s on {workers} workers\n  \
         reactions: {} none, {} land, {} safe_off; rail contacts {}; runs failing {}\n  \
         worst touchdown {:.3} m/s (bound {TOUCHDOWN_MAX_M_S}; run {}: {} {})\n  \
         closest approach to the rail {:.2} mm (run {}: {} {})\n  \
         recording to rest after the procedure's end: at most {longest_rest:.3} s where the loop \
         saw the rest, to its timeout in {unconfirmed} runs (a faulted reading); unread scans {}",
        CONFIGURATIONS.len(),
        started.elapsed().as_secs_f64(),
        by_reaction(Reaction::None) + by_reaction(Reaction::Warn),
        by_reaction(Reaction::Land),
        by_reaction(Reaction::SafeOff),
        outcomes.iter().map(|o| o.rail_contacts).sum::<u32>(),
        failed.len(),
        worst_touchdown.max_touchdown_m_s,
        worst_touchdown.point.index,
        worst_touchdown.point.configuration,
        worst_touchdown.point.aimed.join(" "),
        worst_gap.min_gap_m * 1e3,
        worst_gap.point.index,
        worst_gap.point.configuration,
        worst_gap.point.aimed.join(" "),
        outcomes.iter().map(|o| o.unread_scans).sum::<u64>(),
    );
    let _ = writeln!(
        err,
        "  losing one magnet: {:<24} {:>5} {:>11} {:>11} {:>13}",
        "configuration", "runs", "lost m/s", "others m/s", "closest mm"
    );
    for c in CONFIGURATIONS {
        let lost: Vec<&Outcome> = outcomes
            .iter()
            .filter(|o| o.point.configuration == c && o.point.lost_magnet.is_some())
            .collect();
        let worst = |own: bool| {
            lost.iter()
                .flat_map(|o| {
                    let k = o.point.lost_magnet.expect("a lost magnet") - 1;
                    (0..6)
                        .filter(move |&i| (i == k) == own)
                        .map(|i| o.touchdown_m_s[i])
                })
                .fold(0.0, f64::max)
        };
        let closest = lost
            .iter()
            .map(|o| o.min_gap_m)
            .fold(f64::INFINITY, f64::min);
        let _ = writeln!(
            err,
            "                     {c:<24} {:>5} {:>11.3} {:>11.3} {:>13.2}",
            lost.len(),
            worst(true),
            worst(false),
            closest * 1e3
        );
    }
    for o in &failed {
        let _ = writeln!(
            err,
            "  FAILED run {} ({}, seed {}; MAGLEV_CAMPAIGN_ONLY={}): {}\n    first fault {}, reaction {}: {}",
            o.point.index,
            o.point.configuration,
            o.point.seed,
            o.point.index,
            o.point.aimed.join(" "),
            o.first_fault,
            o.reaction.name(),
            o.problems.join("; ")
        );
    }
    assert!(
        failed.is_empty(),
        "{} of {runs} campaign runs failed (seed {seed}); see stderr",
        failed.len()
    );
}
