//! The injected faults and disturbances of issue 5 that no interlock of the
//! table needs to catch, each with its stated outcome (SAFETY.md, "Faults
//! that ride through"): six magnets, decentralized, the fault 1.65 s into
//! the hold. A ride-through means the procedure succeeds with every gap
//! within the hold's limit; otherwise the test names the check that lands
//! the bogie, and every outcome ends with the bogie on its skids, softly,
//! never on the rail.

mod common;

use maglev_sim::{FaultSchedule, InjectedFault, SensorKind};
use maglevd::{Fault, RunReport, StageKind};

/// Faults are injected at this plant time: 1.65 s into the hold.
const AT_S: f64 = 4.0;
/// The hold's gap-error limit in the shipped procedures (m).
const HOLD_MAX_GAP_ERROR_M: f64 = 0.0015;
/// Touchdown speed limits (m/s), as in tests/interlocks.rs.
const LAND_TOUCHDOWN_MAX_M_S: f64 = 0.1;
const DROP_TOUCHDOWN_MAX_M_S: f64 = 0.5;

fn run(procedure: &str, dir: &std::path::Path, fault: Option<InjectedFault>) -> RunReport {
    common::run_in(dir, procedure, |o| {
        if let Some(f) = fault {
            o.faults = FaultSchedule::one(AT_S, f);
        }
    })
}

/// Every magnet on its skid after the run, touched down below `limit`, none on the rail.
fn assert_on_skids(r: &RunReport, limit_m_s: f64) {
    let (safety, contacts) = r.sim.expect("the simulated bench");
    for i in 0..6 {
        assert!(
            safety.final_gap_m[i] >= 0.018,
            "magnet {} not on its skid: {} m",
            i + 1,
            safety.final_gap_m[i]
        );
    }
    let v = safety.max_touchdown_speed_m_s();
    println!("fastest touchdown {v:.4} m/s (limit {limit_m_s})");
    assert!(v < limit_m_s, "touched down at {v} m/s");
    assert_eq!(contacts.rail_contacts, [0; 6], "a magnet reached the rail");
}

/// The worst gap error of the hold (m), over the active magnets.
fn hold_max_gap_error_m(r: &RunReport) -> f64 {
    r.stages
        .iter()
        .filter(|s| s.stage == StageKind::Hold.name())
        .flat_map(|s| s.magnets.iter().map(|m| m.gap_error_max_m))
        .fold(0.0, f64::max)
}

fn assert_rides_through(r: &RunReport) {
    assert!(r.succeeded, "the run must succeed");
    assert_eq!(r.first_fault(), Fault::None);
    let e = hold_max_gap_error_m(r);
    println!("hold: worst gap error {:.3} mm", e * 1e3);
    assert!(e < HOLD_MAX_GAP_ERROR_M, "hold gap error {e} m");
    assert_on_skids(r, LAND_TOUCHDOWN_MAX_M_S);
}

#[test]
fn a_noise_burst_ten_times_the_gap_sensors_noise_rides_through() {
    // 0.02 V rms (50 um) on gap sensor 1 for 0.5 s, ten times its own noise.
    let dir = tempfile::tempdir().expect("tempdir");
    let r = run(
        "six-decentralized",
        dir.path(),
        Some(InjectedFault::NoiseBurst {
            sensor: SensorKind::Gap,
            index: 1,
            rms_v: 0.02,
            duration_s: 0.5,
        }),
    );
    assert_rides_through(&r);
}

#[test]
fn a_payload_step_of_30_percent_rides_through() {
    // +680 kg (30 % of 2267 kg) 1 s into the hold: the currents rise by
    // sqrt(1.3), the integrators take the step up, the gaps stay in the band.
    let dir = tempfile::tempdir().expect("tempdir");
    let p = common::procedure_variant(
        dir.path(),
        "payload-step-six-decentralized",
        &[("mass_kg = 340.0", "mass_kg = 680.1")],
    );
    let r = run(&p, dir.path(), None);
    assert_rides_through(&r);
}

#[test]
fn a_loop_stall_shorter_than_the_watchdog_rides_through_in_lockstep() {
    // In lockstep the loop has no wall clock: a 3 ms stall is 3 ms of plant
    // time under the last outputs, which the bogie rides out (paced, the
    // loop sees it: tests/interlocks.rs, wakeup_latency).
    let dir = tempfile::tempdir().expect("tempdir");
    let r = run(
        "six-decentralized",
        dir.path(),
        Some(InjectedFault::LoopStall { duration_s: 0.003 }),
    );
    assert_rides_through(&r);
    let (safety, _) = r.sim.expect("the bench");
    assert_eq!(safety.watchdog_tripped_s, None);
}

#[test]
fn a_daq_outage_within_the_control_free_budget_rides_through() {
    // 2 ms of failed reads, under the budget (0.2 x the heave pole's
    // 23.2 ms e-folding time = 4.65 ms): the loop retries every tick with
    // the outputs held, logs the unread scans (the 2 ms and the tick it
    // ends on) as dropouts, and goes on.
    let dir = tempfile::tempdir().expect("tempdir");
    let r = run(
        "six-decentralized",
        dir.path(),
        Some(InjectedFault::DaqTimeout { duration_s: 0.002 }),
    );
    assert_rides_through(&r);
    assert_eq!(r.loop_report.unread_scans, 21);
    assert_eq!(
        r.logger.dropped_ticks, 21,
        "the unread scans are dropouts in the log"
    );
}

#[test]
fn a_loop_stall_longer_than_the_watchdog_drops_the_bogie_onto_its_skids() {
    // 20 ms without a heartbeat toggle: the amplifiers' watchdog (5 ms)
    // disables them during the stall, whatever the daemon does after it.
    let dir = tempfile::tempdir().expect("tempdir");
    let r = run(
        "six-decentralized",
        dir.path(),
        Some(InjectedFault::LoopStall { duration_s: 0.02 }),
    );
    assert!(!r.succeeded);
    let (safety, _) = r.sim.expect("the bench");
    let tripped = safety.watchdog_tripped_s.expect("the watchdog tripped");
    let after = tripped - safety.first_fault_s.expect("the stall");
    println!(
        "watchdog tripped {:.2} ms into the stall; first fault {}",
        after * 1e3,
        r.first_fault().name()
    );
    // The last toggle was written the tick before the stall: 5 ms from it.
    assert!(
        (0.0049..=0.0052).contains(&after),
        "watchdog {after} s into the stall"
    );
    assert_on_skids(&r, DROP_TOUCHDOWN_MAX_M_S);
}
