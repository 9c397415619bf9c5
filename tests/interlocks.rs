//! One test per interlock of the config's table (SAFETY.md): a fault is
//! injected into the simulated bench mid-hold (six magnets, decentralized,
//! the hold runs from 2.35 s), and the test proves that the expected
//! interlock trips first, within its stated deadline, with its reaction;
//! that the bogie ends on its skids with a touchdown speed below the limit
//! of that reaction; that no magnet reached the rail; and that the MCAP log
//! holds the trip with its cause and value. Every test's name begins with
//! the interlock it proves; `every_interlock_has_a_test_and_a_row` checks that
//! the config, SAFETY.md and this file agree.

mod common;

use maglev_sim::{FaultSchedule, InjectedFault, SensorKind};
use maglevd::config::{default_config_path, Config};
use maglevd::logger::EVENTS_TOPIC;
use maglevd::{Fault, Reaction, RunOptions, RunReport};

/// SAFETY.md at the repository's root.
fn safety_md() -> String {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("SAFETY.md");
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Faults are injected at this plant time: 1.65 s into the hold.
const AT_S: f64 = 4.0;
/// Touchdown speed limits (m/s): a controlled landing, and a drop from
/// 10 mm with the coils decaying (free fall over 9 mm is 0.42 m/s).
const LAND_TOUCHDOWN_MAX_M_S: f64 = 0.1;
const SAFE_OFF_TOUCHDOWN_MAX_M_S: f64 = 0.5;
/// With a magnet lost abruptly (open coil) the bogie rolls and pitches
/// towards that corner before the trip: the healthy magnets land under
/// control but faster than after a clean landing.
const LOST_MAGNET_TOUCHDOWN_MAX_M_S: f64 = 0.2;

fn config() -> Config {
    Config::load(&default_config_path()).expect("config").0
}

struct Case {
    fault: Fault,
    inject: Option<InjectedFault>,
    /// Time from the injection until the condition itself holds (a drift
    /// reaching its limit); zero for steps.
    reach_s: f64,
    /// A magnet the fault takes away: its corner may drop (safe-off limit),
    /// the others must land under control.
    lost: Option<usize>,
    /// The procedure (a shipped name or a path).
    procedure: String,
    tweak: fn(&mut RunOptions),
}

/// Uncertainty of `reach_s` for drifts (the reading at the onset has noise).
const REACH_TOLERANCE_S: f64 = 1e-4;

fn six() -> String {
    "six-decentralized".into()
}

/// Runs the case and checks everything the acceptance asks of a trip.
fn trips(case: Case) -> RunReport {
    let cfg = config();
    let (_, spec) = cfg
        .interlocks
        .entries()
        .into_iter()
        .find(|(f, _)| *f == case.fault)
        .expect("the interlock is in the config's table");
    let spec = *spec;
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), &case.procedure, |o| {
        if let Some(f) = case.inject {
            o.faults = FaultSchedule::one(AT_S, f);
        }
        (case.tweak)(o)
    });
    let name = case.fault.name();
    assert!(!r.succeeded, "{name}: the run must fail");
    assert_eq!(r.first_fault(), case.fault, "{name}: the first fault");
    let il = r.loop_report.interlocks;
    assert_eq!(il.reaction, spec.reaction, "{name}: the reaction");
    // Deadline: from the condition's onset to the latched trip.
    let (safety, contacts) = r.sim.expect("the simulated bench's log");
    let onset_s = safety.first_fault_s.unwrap_or(AT_S) + case.reach_s;
    let trip_s = il.first_fault_tick as f64 * r.period_s;
    let delay_s = trip_s - onset_s;
    println!(
        "{name}: tripped {:.2} ms after onset (deadline {:.2} ms), value {}, magnet {}",
        delay_s * 1e3,
        spec.deadline_s * 1e3,
        il.first_fault_value,
        il.first_fault_magnet
    );
    assert!(
        delay_s >= -1e-9 - REACH_TOLERANCE_S.min(case.reach_s)
            && delay_s <= spec.deadline_s + 1e-9 + REACH_TOLERANCE_S.min(case.reach_s),
        "{name}: tripped {delay_s} s after onset, deadline {} s",
        spec.deadline_s
    );
    // On the skids, softly, never on the rail.
    let limit = if spec.reaction == Reaction::SafeOff {
        SAFE_OFF_TOUCHDOWN_MAX_M_S
    } else {
        LAND_TOUCHDOWN_MAX_M_S
    };
    let resting_m = 0.019;
    for i in 0..6 {
        let t = safety.touchdown_s[i]
            .unwrap_or_else(|| panic!("{name}: magnet {} never landed", i + 1));
        assert!(
            t > AT_S.min(onset_s),
            "{name}: magnet {} touched down before the fault",
            i + 1
        );
        let v = safety.touchdown_speed_m_s[i];
        let lim = match case.lost {
            Some(k) if k == i + 1 => SAFE_OFF_TOUCHDOWN_MAX_M_S,
            Some(_) => limit.max(LOST_MAGNET_TOUCHDOWN_MAX_M_S),
            None => limit,
        };
        println!(
            "{name}: magnet {} touched down at {v:.4} m/s (limit {lim} m/s)",
            i + 1
        );
        assert!(
            v < lim,
            "{name}: magnet {} touched down at {v} m/s, limit {lim}",
            i + 1
        );
        assert!(
            safety.final_gap_m[i] >= resting_m - 0.001,
            "{name}: magnet {} not on its skid: gap {} m",
            i + 1,
            safety.final_gap_m[i]
        );
    }
    assert_eq!(
        contacts.rail_contacts, [0; 6],
        "{name}: a magnet reached the rail"
    );
    // The log holds the trip with cause and value.
    let bytes = std::fs::read(&r.log_path).expect("log");
    let mut found = false;
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        if m.channel.topic == EVENTS_TOPIC {
            let e: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            // The first event of this fault is the trip (it may clear and rise again).
            if !found && e["event"] == "fault" && e["fault"] == name {
                assert_eq!(e["reaction"], spec.reaction.name(), "{name}");
                assert!(e["value"].is_number(), "{name}: {e}");
                assert_eq!(e["tick"], il.first_fault_tick, "{name}");
                found = true;
            }
        }
    }
    assert!(found, "{name}: no fault event in the log");
    r
}

fn none(_: &mut RunOptions) {}

#[test]
fn estop_pressed_mid_hold_drops_the_bogie_onto_its_skids() {
    trips(Case {
        fault: Fault::EStop,
        inject: Some(InjectedFault::EstopPress),
        reach_s: 0.0,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

#[test]
fn software_estop_mid_hold_drops_the_bogie_onto_its_skids() {
    trips(Case {
        fault: Fault::SoftwareEStop,
        inject: None,
        reach_s: 0.0,
        lost: None,
        procedure: six(),
        tweak: |o| o.software_estop_after_s = Some(AT_S),
    });
}

#[test]
fn amplifier_fault_input_mid_hold_is_a_safe_off() {
    trips(Case {
        fault: Fault::AmplifierFault,
        inject: Some(InjectedFault::AmplifierFaultInput),
        reach_s: 0.0,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

#[test]
fn daq_error_on_a_read_timeout_is_a_safe_off() {
    trips(Case {
        fault: Fault::DaqError,
        inject: Some(InjectedFault::DaqTimeout { duration_s: 0.01 }),
        reach_s: 0.0,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

#[test]
fn current_disagree_on_a_dead_amplifier_lands_on_the_other_five() {
    let r = trips(Case {
        fault: Fault::CurrentDisagree,
        inject: Some(InjectedFault::AmplifierDead { magnet: 3 }),
        reach_s: 0.0,
        lost: Some(3),
        procedure: six(),
        tweak: none,
    });
    assert_eq!(r.loop_report.interlocks.first_fault_magnet, 3);
}

#[test]
fn current_disagree_on_an_open_coil_lands_on_the_other_five() {
    let r = trips(Case {
        fault: Fault::CurrentDisagree,
        inject: Some(InjectedFault::CoilOpen { magnet: 5 }),
        reach_s: 0.0,
        lost: Some(5),
        procedure: six(),
        tweak: none,
    });
    assert_eq!(r.loop_report.interlocks.first_fault_magnet, 5);
}

#[test]
fn coil_over_current_on_a_drifting_monitor_is_a_safe_off() {
    // The monitor reads 12.33 A (3.08 V at 4 A/V) and drifts up at 2000 V/s:
    // 35 A (8.75 V) is reached 2.83 ms after the onset, long before the
    // disagreement's debounce ends.
    trips(Case {
        fault: Fault::CoilOverCurrent,
        inject: Some(InjectedFault::SensorDrift {
            sensor: SensorKind::Monitor,
            index: 2,
            v_per_s: 2000.0,
        }),
        reach_s: 0.00283,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

#[test]
fn sensor_invalid_on_an_open_gap_sensor_lands() {
    trips(Case {
        fault: Fault::SensorInvalid,
        inject: Some(InjectedFault::SensorOpen {
            sensor: SensorKind::Gap,
            index: 3,
        }),
        reach_s: 0.0,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

#[test]
fn sensor_stuck_gap_sensor_lands() {
    let cfg = config();
    trips(Case {
        fault: Fault::SensorStuck,
        inject: Some(InjectedFault::SensorStuck {
            sensor: SensorKind::Gap,
            index: 4,
        }),
        // The condition is "no change for `limit` s": it holds `limit` after the freeze.
        reach_s: 0.0,
        lost: None,
        procedure: six(),
        tweak: none,
    });
    assert!(cfg.interlocks.sensor_stuck.limit.is_some());
}

#[test]
fn lateral_limit_on_a_drifting_laser_lands() {
    // 2000 V/s at 1 V/mm: the 5 mm limit is reached 2.5 ms after the onset.
    trips(Case {
        fault: Fault::LateralLimit,
        inject: Some(InjectedFault::SensorDrift {
            sensor: SensorKind::Lateral,
            index: 1,
            v_per_s: 2000.0,
        }),
        reach_s: 0.0025,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

#[test]
fn gap_below_min_safe_on_a_gap_sensor_jump_lands() {
    // The reading jumps by -3 V (-7.5 mm, from 10 mm to 2.5 mm) one tick
    // after the onset. (A slow drift is caught first by the hold's own
    // gap-error check, which the procedure files must keep tighter than
    // nominal - min_safe; the interlock is the backstop for jumps and for
    // the stages without that check.)
    trips(Case {
        fault: Fault::GapBelowMinSafe,
        inject: Some(InjectedFault::SensorDrift {
            sensor: SensorKind::Gap,
            index: 1,
            v_per_s: -30_000.0,
        }),
        reach_s: 0.0001,
        lost: None,
        procedure: six(),
        tweak: none,
    });
}

/// The config's interlock table, SAFETY.md's table and this file agree:
/// every interlock in the config has a row in SAFETY.md naming a test of
/// this file that exists and begins with the interlock's name, and every
/// test here (but this one) begins with the name of an interlock in the config.
#[test]
fn every_interlock_has_a_test_and_a_row() {
    let cfg = config();
    let names: Vec<&str> = cfg
        .interlocks
        .entries()
        .iter()
        .map(|(f, _)| f.name())
        .collect();
    let src = include_str!("interlocks.rs");
    let tests: Vec<&str> = src
        .split("#[test]\nfn ")
        .skip(1)
        .map(|rest| rest.split('(').next().unwrap_or(""))
        .filter(|t| *t != "every_interlock_has_a_test_and_a_row")
        .collect();
    let md = safety_md();
    let rows: Vec<Vec<String>> = md
        .lines()
        .filter(|l| l.starts_with("| ") && l.contains('`'))
        .map(|l| {
            l.split('|')
                .map(|c| c.trim().trim_matches('`').to_string())
                .collect()
        })
        .collect();
    for n in &names {
        assert!(
            tests.iter().any(|t| t.starts_with(n)),
            "interlock {n} is in the config but no test here begins with its name"
        );
        let row = rows
            .iter()
            .find(|r| r.get(2).map(String::as_str) == Some(*n))
            .unwrap_or_else(|| panic!("interlock {n} has no row in SAFETY.md"));
        let test = row
            .last()
            .filter(|s| !s.is_empty())
            .or(row.get(row.len() - 2))
            .unwrap();
        assert!(
            tests.contains(&test.as_str()),
            "SAFETY.md names test {test} for {n}, which is not in tests/interlocks.rs"
        );
        assert!(
            test.starts_with(n),
            "SAFETY.md: {n}'s test {test} names another interlock"
        );
    }
    for t in &tests {
        assert!(
            names.iter().any(|n| t.starts_with(n)),
            "test {t} names no interlock of the config"
        );
    }
}
