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
use maglevd::logger::{EVENTS_TOPIC, SAMPLE_TOPIC};
use maglevd::{Fault, Reaction, RunOptions, RunReport, StageKind};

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

/// When the interlock's condition begins.
#[derive(Clone, Copy)]
enum Onset {
    /// The injection (AT_S when nothing is injected) plus the time the
    /// condition takes to hold (a drift reaching its limit), known to within
    /// `tolerance_s` (the reading at the injection has noise).
    After { reach_s: f64, tolerance_s: f64 },
    /// Worked out from the finished run (its log, its report): plant time (s).
    From(fn(&RunReport) -> f64),
}

/// A step: the condition holds at the injection.
const AT_ONCE: Onset = Onset::After {
    reach_s: 0.0,
    tolerance_s: 0.0,
};

/// A drift reaching its limit `reach_s` after the injection.
const fn drift(reach_s: f64) -> Onset {
    Onset::After {
        reach_s,
        tolerance_s: REACH_TOLERANCE_S,
    }
}

struct Case {
    fault: Fault,
    inject: Option<InjectedFault>,
    onset: Onset,
    /// A magnet the fault takes away: its corner may drop (safe-off limit),
    /// the others must land under control.
    lost: Option<usize>,
    /// The procedure: a shipped name, or a variant written into the run's folder.
    procedure: fn(&std::path::Path) -> String,
    /// Changes to the shipped config for this case (None: the shipped file).
    config: Option<fn(&mut Config)>,
    tweak: fn(&mut RunOptions),
    /// Whether the log holds the trip (not when the log itself failed).
    log_holds_trip: bool,
}

impl Case {
    /// `fault` tripped by `inject` at AT_S, on six-decentralized as shipped.
    fn new(fault: Fault, inject: Option<InjectedFault>) -> Self {
        Self {
            fault,
            inject,
            onset: AT_ONCE,
            lost: None,
            procedure: |_| six(),
            config: None,
            tweak: none,
            log_holds_trip: true,
        }
    }
}

/// Uncertainty of a drift's `reach_s` (the reading at the onset has noise).
const REACH_TOLERANCE_S: f64 = 1e-4;

fn six() -> String {
    "six-decentralized".into()
}

/// A case's run, with its folder (the log is in it) and its config.
struct Ran {
    r: RunReport,
    cfg: Config,
    _dir: tempfile::TempDir,
}

fn run_case(case: &Case) -> Ran {
    let mut cfg = config();
    if let Some(edit) = case.config {
        edit(&mut cfg);
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let config_file = case
        .config
        .map(|edit| common::config_variant(dir.path(), edit));
    let procedure = (case.procedure)(dir.path());
    let r = common::run_in(dir.path(), &procedure, |o| {
        if let Some(f) = case.inject {
            o.faults = FaultSchedule::one(AT_S, f);
        }
        o.config = config_file;
        (case.tweak)(o)
    });
    Ran { r, cfg, _dir: dir }
}

/// Runs the case and checks everything the acceptance asks of a trip.
fn trips(case: Case) -> RunReport {
    let ran = run_case(&case);
    check_trip(&case, ran)
}

fn check_trip(case: &Case, ran: Ran) -> RunReport {
    let Ran { r, cfg, _dir } = ran;
    let (_, spec) = cfg
        .interlocks
        .entries()
        .into_iter()
        .find(|(f, _)| *f == case.fault)
        .expect("the interlock is in the config's table");
    let spec = *spec;
    let name = case.fault.name();
    assert!(!r.succeeded, "{name}: the run must fail");
    assert_eq!(r.first_fault(), case.fault, "{name}: the first fault");
    let il = r.loop_report.interlocks;
    assert_eq!(il.reaction, spec.reaction, "{name}: the reaction");
    // Deadline: from the condition's onset to the latched trip.
    let (safety, contacts) = r.sim.expect("the simulated bench's log");
    let (onset_s, tolerance_s) = match case.onset {
        Onset::After {
            reach_s,
            tolerance_s,
        } => (safety.first_fault_s.unwrap_or(AT_S) + reach_s, tolerance_s),
        Onset::From(f) => (f(&r), 0.0),
    };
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
        delay_s >= -1e-9 - tolerance_s && delay_s <= spec.deadline_s + 1e-9 + tolerance_s,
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
    if case.log_holds_trip {
        assert_log_holds_trip(&r, name, spec.reaction);
    }
    if let Some(cap) = cfg.log.max_file_bytes {
        let len = std::fs::metadata(&r.log_path).expect("log").len();
        assert!(len <= cap, "{name}: the log grew to {len} bytes, cap {cap}");
    }
    r
}

/// The log reads back complete and holds the trip with cause and value.
fn assert_log_holds_trip(r: &RunReport, name: &str, reaction: Reaction) {
    let il = r.loop_report.interlocks;
    assert_eq!(r.logger.error, None, "{name}: the log failed");
    // The first event of this fault is the trip (it may clear and rise again).
    let trip = logged_events(r)
        .into_iter()
        .find(|e| e["event"] == "fault" && e["fault"] == name)
        .unwrap_or_else(|| panic!("{name}: no fault event in the log"));
    assert_eq!(trip["reaction"], reaction.name(), "{name}");
    assert!(trip["value"].is_number(), "{name}: {trip}");
    assert_eq!(trip["tick"], il.first_fault_tick, "{name}");
}

/// The log's events, in order.
fn logged_events(r: &RunReport) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(&r.log_path).expect("log");
    mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == EVENTS_TOPIC)
        .map(|m| serde_json::from_slice(&m.data).expect("json"))
        .collect()
}

/// The log's `magnet_lost` events.
fn magnets_lost(r: &RunReport) -> Vec<serde_json::Value> {
    logged_events(r)
        .into_iter()
        .filter(|e| e["event"] == "magnet_lost")
        .collect()
}

/// The log's samples, decoded, in order.
fn logged_samples(r: &RunReport) -> Vec<maglevd::sample::Sample> {
    let bytes = std::fs::read(&r.log_path).expect("log");
    mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == SAMPLE_TOPIC)
        .map(|m| maglevd::sample::decode_cdr(&m.data).expect("a sample"))
        .collect()
}

fn none(_: &mut RunOptions) {}

#[test]
fn estop_pressed_mid_hold_drops_the_bogie_onto_its_skids() {
    trips(Case::new(Fault::EStop, Some(InjectedFault::EstopPress)));
}

#[test]
fn software_estop_mid_hold_drops_the_bogie_onto_its_skids() {
    trips(Case {
        tweak: |o| o.software_estop_after_s = Some(AT_S),
        ..Case::new(Fault::SoftwareEStop, None)
    });
}

#[test]
fn amplifier_fault_input_mid_hold_is_a_safe_off() {
    trips(Case::new(
        Fault::AmplifierFault,
        Some(InjectedFault::AmplifierFaultInput),
    ));
}

#[test]
fn daq_error_on_a_read_timeout_is_a_safe_off() {
    trips(Case::new(
        Fault::DaqError,
        Some(InjectedFault::DaqTimeout { duration_s: 0.01 }),
    ));
}

#[test]
fn current_disagree_on_a_dead_amplifier_lands_on_the_other_five() {
    // Amplifier 3 (middle left) dies mid-hold: its coil freewheels to zero,
    // the trip loses it (`magnet_lost`), and the landing goes on the other
    // five, each PID on its own gap (SAFETY.md, "Losing a magnet").
    let case = Case {
        lost: Some(3),
        ..Case::new(
            Fault::CurrentDisagree,
            Some(InjectedFault::AmplifierDead { magnet: 3 }),
        )
    };
    let ran = run_case(&case);
    let (lost, samples) = (magnets_lost(&ran.r), logged_samples(&ran.r));
    let il = check_trip(&case, ran).loop_report.interlocks;
    assert_eq!(il.first_fault_magnet, 3);
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert_eq!(lost[0]["magnet"], 3);
    assert_eq!(lost[0]["driven"], serde_json::json!([1, 2, 4, 5, 6]));
    assert_eq!(lost[0]["tick"], il.first_fault_tick);
    // The outcome: how far the others strayed from their setpoints while
    // they landed without magnet 3: the left corners, on its rail, carry
    // its share through their integrators (1.6 mm at seed 7), far from
    // the rail (the gap stays above 8 mm; `gap.min_safe_m` is 4 mm).
    let after: Vec<_> = samples
        .into_iter()
        .filter(|s| s.tick >= il.first_fault_tick)
        .collect();
    let others = [0, 1, 3, 4, 5];
    let peak_error_m = after
        .iter()
        .filter(|s| s.stage == StageKind::Land)
        .flat_map(|s| others.map(|i| (s.gap_m[i] - s.setpoint_gap_m[i]).abs()))
        .fold(0.0, f64::max);
    println!(
        "current_disagree: the other five after the loss: peak gap error {:.3} mm",
        peak_error_m * 1e3
    );
    assert!(peak_error_m < 0.002, "{peak_error_m} m");
    let last = after.last().expect("samples after the trip");
    assert_eq!(last.current_command_a[2], 0.0, "magnet 3 is not commanded");
}

#[test]
fn current_disagree_on_an_open_coil_lands_on_the_other_five() {
    let case = Case {
        lost: Some(5),
        ..Case::new(
            Fault::CurrentDisagree,
            Some(InjectedFault::CoilOpen { magnet: 5 }),
        )
    };
    let ran = run_case(&case);
    let lost = magnets_lost(&ran.r);
    let r = check_trip(&case, ran);
    assert_eq!(r.loop_report.interlocks.first_fault_magnet, 5);
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert_eq!(lost[0]["driven"], serde_json::json!([1, 2, 3, 4, 6]));
}

#[test]
fn unlandable_loss_of_a_four_magnet_corner_is_a_safe_off() {
    // Coil 6 of four-decentralized-flux opens mid-hold: current_disagree
    // loses it, and the three corners left cannot share the weight (the
    // far corner, 1, would carry nothing): a landing on them pivots the
    // bogie about the 2-5 diagonal and lifts corner 1 towards the rail
    // (to 3.2 mm, measured before this interlock). The tick after the
    // loss, unlandable_loss safes off instead.
    let ran = run_case(&Case {
        procedure: |_| "four-decentralized-flux".into(),
        ..Case::new(
            Fault::CurrentDisagree,
            Some(InjectedFault::CoilOpen { magnet: 6 }),
        )
    });
    let r = &ran.r;
    let (_, spec) = *ran
        .cfg
        .interlocks
        .entries()
        .iter()
        .find(|(f, _)| *f == Fault::UnlandableLoss)
        .expect("in the table");
    let events = logged_events(r);
    let tick_of = |name: &str| {
        events
            .iter()
            .find(|e| e["event"] == "fault" && e["fault"] == name)
            .and_then(|e| e["tick"].as_u64())
            .unwrap_or_else(|| panic!("no {name} in the log"))
    };
    let (loss, trip) = (tick_of("current_disagree"), tick_of("unlandable_loss"));
    let delay_s = (trip - loss) as f64 * r.period_s;
    println!(
        "unlandable_loss: tripped {:.2} ms after the loss (deadline {:.2} ms)",
        delay_s * 1e3,
        spec.deadline_s * 1e3
    );
    assert!(delay_s > 0.0 && delay_s <= spec.deadline_s + 1e-9);
    assert_eq!(r.loop_report.interlocks.reaction, Reaction::SafeOff);
    let trip_event = events
        .iter()
        .find(|e| e["fault"] == "unlandable_loss")
        .expect("the trip");
    assert_eq!(
        trip_event["magnet"], 1,
        "corner 1 is the one left without a share"
    );
    let (safety, contacts) = r.sim.expect("the bench");
    assert_eq!(contacts.rail_contacts, [0; 6]);
    let closest_m = safety.min_gap_m();
    println!(
        "unlandable_loss: closest approach to the rail {:.2} mm",
        closest_m * 1e3
    );
    assert!(closest_m > 0.009, "the corners never rose: {closest_m} m");
    for i in [0, 1, 4, 5] {
        let v = safety.touchdown_speed_m_s[i];
        println!(
            "unlandable_loss: magnet {} touched down at {v:.4} m/s",
            i + 1
        );
        assert!(v < SAFE_OFF_TOUCHDOWN_MAX_M_S, "magnet {}: {v} m/s", i + 1);
    }
}

#[test]
fn coil_over_current_on_a_drifting_monitor_is_a_safe_off() {
    // The monitor reads 12.33 A (3.08 V at 4 A/V) and drifts up at 2000 V/s:
    // 35 A (8.75 V) is reached 2.83 ms after the onset, long before the
    // disagreement's debounce ends.
    trips(Case {
        onset: drift(0.00283),
        ..Case::new(
            Fault::CoilOverCurrent,
            Some(InjectedFault::SensorDrift {
                sensor: SensorKind::Monitor,
                index: 2,
                v_per_s: 2000.0,
            }),
        )
    });
}

#[test]
fn sensor_invalid_on_an_open_gap_sensor_lands() {
    trips(Case::new(
        Fault::SensorInvalid,
        Some(InjectedFault::SensorOpen {
            sensor: SensorKind::Gap,
            index: 3,
        }),
    ));
}

#[test]
fn sensor_stuck_gap_sensor_lands() {
    // The condition is "no change for `limit` s": it holds `limit` after
    // the freeze, which the deadline (limit + one tick) covers.
    assert!(config().interlocks.sensor_stuck.limit.is_some());
    trips(Case::new(
        Fault::SensorStuck,
        Some(InjectedFault::SensorStuck {
            sensor: SensorKind::Gap,
            index: 4,
        }),
    ));
}

#[test]
fn lateral_limit_on_a_drifting_laser_lands() {
    // 2000 V/s at 1 V/mm: the 5 mm limit is reached 2.5 ms after the onset.
    trips(Case {
        onset: drift(0.0025),
        ..Case::new(
            Fault::LateralLimit,
            Some(InjectedFault::SensorDrift {
                sensor: SensorKind::Lateral,
                index: 1,
                v_per_s: 2000.0,
            }),
        )
    });
}

/// The condition's onset as the debounce sees it: the first logged tick of
/// the uninterrupted run of ticks with a laser beyond the lateral limit that
/// ends in the trip. A bogie drifting past the limit does so slowly next to
/// the lasers' noise, so the readings may cross it and fall back a few times
/// first; each time the debounce starts again, as it is meant to. The first
/// crossing is printed beside it, and must come no more than
/// `CHATTER_MAX_S` before the onset.
fn lateral_crossing_s(r: &RunReport) -> f64 {
    const CHATTER_MAX_S: f64 = 0.002;
    let limit = config().interlocks.lateral_limit.limit.expect("a limit");
    let trip_s = r.loop_report.interlocks.first_fault_tick as f64 * r.period_s;
    let (mut first_s, mut run_start_s) = (None, None);
    for s in logged_samples(r).iter().take_while(|s| s.time_s <= trip_s) {
        if s.lateral_m.iter().any(|y| y.abs() > limit) {
            first_s.get_or_insert(s.time_s);
            run_start_s.get_or_insert(s.time_s);
        } else {
            run_start_s = None;
        }
    }
    let (first_s, onset_s) = (
        first_s.expect("a laser passed the limit"),
        run_start_s.expect("a laser was beyond the limit up to the trip"),
    );
    println!(
        "lateral_limit: first crossing {:.2} ms before the uninterrupted run that tripped",
        (onset_s - first_s) * 1e3
    );
    assert!(
        onset_s - first_s <= CHATTER_MAX_S,
        "the readings chattered about the limit for {} s",
        onset_s - first_s
    );
    onset_s
}

#[test]
fn lateral_limit_on_a_wind_gust_three_times_the_dissertations_lands() {
    // 3 x 471.18 N (Sec. 3.5.3) = 1413.54 N, the same 1-cosine rise of
    // 0.25 s, 1 s into the hold: the magnets' passive lateral guidance
    // (Eq. 2.21) lets the bogie pass 5 mm about 0.26 s later, and the
    // interlock lands it.
    trips(Case {
        onset: Onset::From(lateral_crossing_s),
        procedure: |dir| {
            common::procedure_variant(
                dir,
                "wind-gust-six-decentralized",
                &[
                    ("duration_s = 15.0", "duration_s = 4.0"),
                    (
                        "amplitude_n = 471.18, start_s = 1.0, duration_s = 12.0",
                        "amplitude_n = 1413.54, start_s = 1.0, duration_s = 2.0",
                    ),
                ],
            )
        },
        ..Case::new(Fault::LateralLimit, None)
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
        onset: drift(0.0001),
        ..Case::new(
            Fault::GapBelowMinSafe,
            Some(InjectedFault::SensorDrift {
                sensor: SensorKind::Gap,
                index: 1,
                v_per_s: -30_000.0,
            }),
        )
    });
}

#[test]
fn gap_above_max_safe_on_a_gap_sensor_jump_lands_on_the_other_five() {
    // The reading jumps by +5 V (+12.5 mm, from 10 mm to 22.5 mm, past the
    // skids' travel) one tick after the onset, and goes out of band on the
    // next. The magnet's controller would pull it to the rail chasing that
    // reading: the landing de-energizes magnet 1 and lands on the others.
    let r = trips(Case {
        onset: drift(0.0001),
        lost: Some(1),
        ..Case::new(
            Fault::GapAboveMaxSafe,
            Some(InjectedFault::SensorDrift {
                sensor: SensorKind::Gap,
                index: 1,
                v_per_s: 50_000.0,
            }),
        )
    });
    assert_eq!(r.loop_report.interlocks.first_fault_magnet, 1);
}

/// The lowered thermal rating of `coil_thermal_of_a_30_percent_payload_lands`:
/// above what the middle magnets carry in the hold (13.8 A; the lift's
/// higher currents reach less through a 3 s model), below what they carry
/// with a payload of +30 % (13.8 A x sqrt(1.3) = 15.8 A).
const THERMAL_LIMIT_A: f64 = 14.5;
const THERMAL_TIME_CONSTANT_S: f64 = 3.0;

/// The first tick at which a coil's I^2 t state, replayed from the logged
/// monitor currents through the model SAFETY.md states, passes the rating.
fn thermal_crossing_s(r: &RunReport) -> f64 {
    let mut model = maglevd::interlock::CoilThermal::new(r.period_s, THERMAL_TIME_CONSTANT_S);
    for s in logged_samples(r) {
        model.update(&s.current_a);
        if model
            .theta_a2
            .iter()
            .any(|t| *t > THERMAL_LIMIT_A * THERMAL_LIMIT_A)
        {
            return s.time_s;
        }
    }
    panic!("no coil passed its rating in the log")
}

#[test]
fn coil_thermal_of_a_30_percent_payload_lands() {
    // A payload of +30 % (680 kg) 1 s into the hold raises the middle
    // coils' current to ~15.8 A; with a rating of 14.5 A RMS over a 3 s
    // model they pass it well within the hold, and the trip lands the bogie.
    let r = trips(Case {
        onset: Onset::From(thermal_crossing_s),
        procedure: |dir| {
            common::procedure_variant(
                dir,
                "payload-step-six-decentralized",
                &[("mass_kg = 340.0", "mass_kg = 680.1")],
            )
        },
        config: Some(|c| {
            c.interlocks.coil_thermal.limit = Some(THERMAL_LIMIT_A);
            c.interlocks.coil_thermal_time_constant_s = THERMAL_TIME_CONSTANT_S;
        }),
        ..Case::new(Fault::CoilThermal, None)
    });
    let il = r.loop_report.interlocks;
    let trip_s = il.first_fault_tick as f64 * r.period_s;
    // The payload lands at 2.35 + 1.0 s: the trip is its doing, not the lift's.
    assert!(trip_s > 3.35 + 0.5, "tripped at {trip_s} s");
    assert!(il.first_fault_value > THERMAL_LIMIT_A && il.first_fault_value < 15.8);
}

#[test]
fn flux_over_limit_on_a_drifting_hall_sensor_lands() {
    // Hall 2 reads the hold's ~0.49 T (4.9 V at 10 V/T; the middle magnets
    // carry more) and drifts up at 2000 V/s (0.2 T per ms): 0.9 T about
    // 2.05 ms after the onset, before the gap-from-flux disagreement's
    // 10 ms debounce ends.
    let r = trips(Case {
        onset: Onset::After {
            reach_s: 0.00205,
            tolerance_s: 0.0002,
        },
        ..Case::new(
            Fault::FluxOverLimit,
            Some(InjectedFault::SensorDrift {
                sensor: SensorKind::Hall,
                index: 2,
                v_per_s: 2000.0,
            }),
        )
    });
    assert_eq!(r.loop_report.interlocks.first_fault_magnet, 2);
}

#[test]
fn gap_flux_disagree_on_a_slowly_drifting_gap_sensor_lands_on_the_other_five() {
    // Gap sensor 2 drifts up at 4 V/s (10 mm/s). Its controller holds the
    // reading on the setpoint, so the hold's gap-error check sees nothing
    // and the true gap closes by the drift; B and I tell the true gap
    // (Eq. 2.55): the 2 mm limit is reached 0.2 s after the onset (within
    // 5 ms: Hall noise), the trip follows its 10 ms debounce, and magnet 2
    // is de-energized for the landing (its reading is not to be trusted).
    // The same drift passes gap_mode_residual's limit first (its own test):
    // here that check only warns, so this test proves the flux check on
    // its own, as it stands where the residual is off (four magnets).
    let r = trips(Case {
        onset: Onset::After {
            reach_s: 0.2,
            tolerance_s: 0.005,
        },
        lost: Some(2),
        config: Some(|c| c.interlocks.gap_mode_residual.reaction = Reaction::Warn),
        ..Case::new(
            Fault::GapFluxDisagree,
            Some(InjectedFault::SensorDrift {
                sensor: SensorKind::Gap,
                index: 2,
                v_per_s: 4.0,
            }),
        )
    });
    assert_eq!(r.loop_report.interlocks.first_fault_magnet, 2);
}

#[test]
fn wakeup_latency_after_a_loop_stall_lands() {
    // Paced (wall-clock time): the daemon stalls for 40 ms inside one read,
    // so the next tick wakes ~40 ms after its deadline, past the limit: the
    // trip is that tick. A real-time test on a shared CI host without
    // SCHED_FIFO, which wakes the loop several ms late under load: the
    // config raises the limit from the bench's 2 ms to 20 ms, the
    // amplifiers' watchdog from 5 ms to 0.1 s (so the controlled landing,
    // not the watchdog, is what is tested) and tolerates overruns, with
    // the reaction `land` (shipped: `warn`, as the overrun interlock lands
    // first with the shipped `max_consecutive_overruns`). An
    // attempt the host itself woke late before the stall proves nothing
    // about the stall and is run again, at most three times in all.
    let case = Case {
        tweak: |o| o.paced = true,
        config: Some(|c| {
            c.interlocks.wakeup_latency.limit = Some(0.02);
            c.interlocks.wakeup_latency.reaction = Reaction::Land;
            c.interlocks.heartbeat_watchdog_s = 0.1;
            c.rt_loop.max_consecutive_overruns = u32::MAX;
        }),
        ..Case::new(
            Fault::WakeupLatency,
            Some(InjectedFault::LoopStall { duration_s: 0.04 }),
        )
    };
    for attempt in 1..=3 {
        let ran = run_case(&case);
        let il = ran.r.loop_report.interlocks;
        let host_late = il.first_fault_tick as f64 * ran.r.period_s < AT_S - 1e-9
            && matches!(
                il.first_fault,
                Fault::WakeupLatency | Fault::OverrunsRepeated
            );
        if host_late && attempt < 3 {
            println!(
                "attempt {attempt}: the host woke the loop {:.2} ms late at {:.4} s, before the stall: again",
                il.first_fault_value * 1e3,
                il.first_fault_tick as f64 * ran.r.period_s
            );
            continue;
        }
        check_trip(&case, ran);
        return;
    }
}

/// The cap of the logger-failure tests: the header, the recorded files and
/// about 3.5 s of samples (~4.2 MB of zstd chunks at 256 KiB each before
/// compression).
const LOG_CAP_BYTES: u64 = 4_200_000;

fn capped_log(c: &mut Config) {
    c.log.max_file_bytes = Some(LOG_CAP_BYTES);
    c.log.chunk_size_bytes = 256 * 1024;
}

/// The tick of the sample the logger was writing when its write failed.
fn logger_failure_s(r: &RunReport) -> f64 {
    let tick = r.logger.failed_at_tick.expect("the logger failed");
    tick as f64 * r.period_s
}

#[test]
fn logger_failure_on_a_full_log_lands() {
    // The log may not pass 4.2 MB: a write past it fails as on a full disk,
    // the logger flags it, and the loop lands on its next tick (the logger
    // writes behind the loop by at most the sample ring, the deadline).
    let r = trips(Case {
        onset: Onset::From(logger_failure_s),
        config: Some(capped_log),
        log_holds_trip: false,
        ..Case::new(Fault::LoggerFailure, None)
    });
    let e = r.logger.error.as_deref().expect("the logger's error");
    assert!(e.contains("max_file_bytes"), "{e}");
    assert!(r.summary_text().contains("LOG FAILED"));
}

#[test]
fn logger_failure_with_reaction_warn_runs_on() {
    // `reaction = "warn"`: the same failure is reported and the run goes on.
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = common::config_variant(dir.path(), |c| {
        capped_log(c);
        c.interlocks.logger_failure.reaction = Reaction::Warn;
    });
    let r = common::run_in(dir.path(), &six(), |o| o.config = Some(cfg));
    assert!(r.succeeded, "the run goes on and succeeds");
    assert_eq!(r.first_fault(), Fault::None);
    assert!(r.logger.error.is_some());
    assert!(r.summary_text().contains("LOG FAILED"));
    let (safety, contacts) = r.sim.expect("the bench");
    assert!(safety.max_touchdown_speed_m_s() < LAND_TOUCHDOWN_MAX_M_S);
    assert_eq!(contacts.rail_contacts, [0; 6]);
}

/// The simulated bench and the loop's setup (its gap-mode residual, its
/// limits) for `procedure`, seed 7, as `maglevd run` builds them.
fn prepared_loop(procedure: &str) -> (maglev_sim::SimDaq, maglevd::rt::LoopSetup) {
    let mut opts = RunOptions::new(procedure);
    opts.seed = 7;
    let prepared = maglevd::prepare(&opts).expect("prepare");
    maglevd::run::build(&opts, &prepared).expect("build")
}

/// Whether the loop judges `gap_mode_residual` on this sample: every active
/// reading valid, every active magnet's flux gap judged (its current at
/// `gap_flux_min_current_a` or more).
fn residual_judged(
    s: &maglevd::sample::Sample,
    limits: &maglevd::rt::InterlockLimits,
    active: &[bool; 6],
) -> bool {
    (0..6).all(|i| {
        !active[i]
            || (s.magnet_valid[i]
                && limits
                    .flux_gap_error_m(s.gap_m[i], s.flux_density_t[i], s.current_a[i])
                    .is_some_and(f64::is_finite))
    })
}

/// The largest |gap_mode_residual| (m) of a healthy run of `procedure`
/// (lockstep, seed 7, no log) per stage (preflight .. disarm) over the
/// ticks the loop judges it, and the run's first fault.
fn healthy_gap_mode_residual(procedure: &str) -> ([f64; 6], Fault) {
    use std::sync::{Arc, Mutex};
    let (mut daq, setup) = prepared_loop(procedure);
    let (residual, limits, active) = (setup.estimator.residual, setup.limits, setup.active);
    let worst = Arc::new(Mutex::new([0.0f64; 6]));
    let seen = Arc::clone(&worst);
    let report = maglevd::rt::run_loop_observed(&mut daq, setup, move |s, _| {
        if residual_judged(s, &limits, &active) {
            let stage = &mut seen.lock().unwrap()[s.stage.index().min(5)];
            let r = residual.residuals(&s.gap_m, &s.setpoint_gap_m);
            for r in r.into_iter().flatten() {
                *stage = stage.max(r.abs());
            }
        }
    });
    let worst = *worst.lock().unwrap();
    (worst, report.interlocks.first_fault)
}

#[test]
fn gap_mode_residual_stays_well_below_its_limit_in_every_healthy_six_magnet_run() {
    // Every shipped six-magnet procedure (lift and landing transients, the
    // track's gap variation of case 4, the wind gust, the lateral release,
    // the chirp, the payload step): the residual never comes near the limit.
    // (The four-magnet ones have no residual; standard_procedures.rs runs them.)
    let limit = residual_limit_m();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/procedures");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("the procedures")
        .map(|e| e.expect("an entry").path())
        .filter_map(|p| Some(p.file_stem()?.to_str()?.to_string()))
        .filter(|n| !n.starts_with("four") && !n.contains("-four-"))
        // On the girder, the fastest runs (the most excitation, the shortest holds) stand for all.
        .filter(|n| !n.starts_with("girder-") || n.starts_with("girder-30-"))
        .collect();
    names.sort();
    assert!(names.len() >= 15, "{names:?}");
    let mut overall = 0.0f64;
    for n in &names {
        let (worst, first_fault) = healthy_gap_mode_residual(n);
        println!(
            "gap_mode_residual, healthy {n}: max |r| by stage (lift, hold, land, disarm) {:.3?} mm, first fault {}",
            worst[2..].iter().map(|r| r * 1e3).collect::<Vec<_>>(),
            first_fault.name()
        );
        assert_ne!(first_fault, Fault::GapModeResidual, "{n}");
        overall = overall.max(worst.iter().fold(0.0, |a, b| a.max(*b)));
    }
    println!(
        "gap_mode_residual: healthy max {:.3} mm, limit {:.3} mm",
        overall * 1e3,
        limit * 1e3
    );
    assert!(
        overall < 0.6 * limit,
        "healthy max {overall} m against the limit {limit} m"
    );
}

/// The first logged tick after the injection at which a gap-mode residual
/// passed the limit (the residual of the six magnets, whatever the controller).
fn residual_crossing_s(r: &RunReport) -> f64 {
    let limit = residual_limit_m();
    let (_, setup) = prepared_loop(&six());
    let (residual, limits, active) = (setup.estimator.residual, setup.limits, setup.active);
    logged_samples(r)
        .iter()
        .filter(|s| s.time_s >= AT_S && residual_judged(s, &limits, &active))
        .find(|s| {
            residual
                .residuals(&s.gap_m, &s.setpoint_gap_m)
                .iter()
                .flatten()
                .any(|r| r.abs() > limit)
        })
        .map(|s| s.time_s)
        .expect("a residual passed the limit")
}

/// Runs a `gap_mode_residual` case that indicts `magnet`, checks the trip,
/// and returns the named magnet's logged reading at the trip and the
/// residual of the fault's value (m): the prediction is their difference.
fn residual_trip(case: Case, magnet: usize) -> (f64, f64) {
    let ran = run_case(&case);
    let il = ran.r.loop_report.interlocks;
    let at = logged_samples(&ran.r)
        .into_iter()
        .find(|s| s.tick == il.first_fault_tick)
        .expect("the trip's sample");
    check_trip(&case, ran);
    assert_eq!(il.first_fault_magnet as usize, magnet, "the magnet named");
    let (measured, residual) = (at.gap_m[magnet - 1], il.first_fault_value);
    println!(
        "gap_mode_residual: magnet {magnet} read {:.3} mm, the other gaps' modes predict {:.3} mm, residual {:.3} mm",
        measured * 1e3,
        (measured - residual) * 1e3,
        residual * 1e3
    );
    (measured, residual)
}

/// Gap sensor `index` drifting up at 4 V/s (10 mm/s) from AT_S, the fault
/// of gap_flux_disagree's test.
fn slow_gap_drift(index: usize) -> Option<InjectedFault> {
    Some(InjectedFault::SensorDrift {
        sensor: SensorKind::Gap,
        index,
        v_per_s: 4.0,
    })
}

/// The shipped `gap_mode_residual` limit (m).
fn residual_limit_m() -> f64 {
    config()
        .interlocks
        .gap_mode_residual
        .limit
        .expect("a limit")
}

#[test]
fn gap_mode_residual_on_a_slowly_drifting_gap_sensor_lands_on_the_other_five() {
    // Gap sensor 2 (front right) drifts up at 10 mm/s. Its controller
    // holds the reading, so the bogie bends (it follows only in part) and
    // the right rail's gaps stop lying on a line: the residual passes 1 mm
    // about 0.1 s after the injection, half way to gap_flux_disagree's
    // 2 mm. The residuals of magnets 2 and 6 are equal (one bias, one
    // curvature per rail); the reading that moved against its flux density
    // names magnet 2, which is de-energized for the landing.
    let (_, residual) = residual_trip(
        Case {
            onset: Onset::From(residual_crossing_s),
            lost: Some(2),
            ..Case::new(Fault::GapModeResidual, slow_gap_drift(2))
        },
        2,
    );
    let limit = residual_limit_m();
    assert!(residual > limit && residual < 1.5 * limit, "{residual} m");
}

#[test]
fn gap_mode_residual_on_a_drifting_middle_gap_sensor_under_the_centralized_controller_lands() {
    // Gap sensor 3 (middle left) drifts up at 10 mm/s under six-centralized,
    // which follows the gaps' modes and leaves their residual in the
    // readings. A middle magnet's bias b shows as -2b at both ends of its
    // rail: the ends pass the 1 mm limit at b ~ 0.5 mm, and magnet 3 is
    // named by its reading's move against its flux density (its flux gap
    // error sits at -1.2 mm in a healthy hold, the ends' at -0.3 mm: the
    // error itself would name an end magnet). Its own residual is ~b.
    let (_, residual) = residual_trip(
        Case {
            onset: Onset::From(residual_crossing_s),
            lost: Some(3),
            procedure: |_| "six-centralized".into(),
            ..Case::new(Fault::GapModeResidual, slow_gap_drift(3))
        },
        3,
    );
    let limit = residual_limit_m();
    assert!(
        residual > 0.4 * limit && residual < 0.75 * limit,
        "{residual} m"
    );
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
