//! The controlled landing path: an abort during the hold lands the bogie and
//! the run reports failure; a pressed e-stop or an amplifier fault stops the
//! run in preflight before anything is energized.

mod common;

use maglev_sim::BenchInputs;
use maglevd::rt::Failure;
use maglevd::sample::FailReason;
use maglevd::{Fault, Reaction, StageKind};

#[test]
fn six_magnet_decentralized_lands_after_abort() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The hold runs from 2.35 s to 6.35 s: abort in its middle.
    let r = common::run_in(dir.path(), "six-decentralized", |o| {
        o.abort_after_s = Some(4.0)
    });
    assert!(!r.succeeded);
    assert!(r.aborted);
    assert!(r.landed, "not landed: {:?}", r.loop_report.final_gap_m);
    let f: Failure = r.loop_report.failure.expect("a failure");
    assert_eq!(f.stage, StageKind::Hold);
    assert_eq!(f.reason, FailReason::Abort);
    assert_eq!(r.first_fault(), Fault::OperatorAbort);
    assert_eq!(r.loop_report.interlocks.reaction, Reaction::Land);
    // Landed and disarmed: the run went through land and disarm after the abort.
    let names: Vec<&str> = r.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(
        names,
        ["preflight", "arm", "lift", "hold", "land", "disarm"]
    );
    assert!(
        (r.stages[3].duration_s - 1.65).abs() < 1e-3,
        "{}",
        r.stages[3].duration_s
    );
    assert!(r.loop_report.final_current_a.iter().all(|c| c.abs() < 0.5));
}

#[test]
fn an_abort_during_the_lift_lands_from_where_the_bogie_is() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), "four-centralized", |o| {
        o.abort_after_s = Some(1.0)
    });
    assert!(!r.succeeded && r.aborted && r.landed);
    assert_eq!(
        r.loop_report.failure.expect("failure").stage,
        StageKind::Lift
    );
}

#[test]
fn a_pressed_estop_fails_preflight_and_nothing_is_energized() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), "six-centralized", |o| {
        o.bench = BenchInputs {
            estop_pressed: true,
            amplifier_fault: false,
        }
    });
    assert!(!r.succeeded);
    assert_eq!(r.first_fault(), Fault::EStop);
    assert_eq!(r.loop_report.interlocks.reaction, Reaction::SafeOff);
    assert_eq!(
        r.loop_report.failure.expect("failure").stage,
        StageKind::Preflight
    );
    assert!(r
        .stages
        .iter()
        .all(|s| s.magnets.iter().all(|m| m.peak_current_a < 0.5)));
}
