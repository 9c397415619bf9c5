//! The operator's gap command in the loop (`Command::SetGap`, issue 7): the
//! loop applies it only in the hold and only within the set-gap range,
//! whatever the server let through. Lockstep runs of six-decentralized on
//! the simulated bogie with the loop's command ring fed directly.

use std::sync::{Arc, Mutex};

use maglevd::rt::{self, Command};
use maglevd::sample::Sample;
use maglevd::{RunOptions, StageKind};

/// The hold's last setpoints, and the nominal gap.
struct Outcome {
    last_hold_setpoint_m: [f64; 6],
    nominal_m: f64,
    succeeded: bool,
}

/// Runs six-decentralized with `before` sent at the first sample (in
/// preflight: lockstep, the loop is never more than its sample ring, 1.6 s,
/// ahead of the observer, and the hold starts 2.35 s in) and `in_hold` at
/// the first sample of the hold.
fn run_with(before: &[Command], in_hold: &[Command]) -> Outcome {
    let opts = RunOptions::new("six-decentralized");
    let prepared = maglevd::prepare(&opts).expect("prepare");
    let (mut daq, setup) = maglevd::run::build(&opts, &prepared).expect("build");
    let nominal_m = setup.plan.nominal_m;
    let last_hold = Arc::new(Mutex::new(None));
    let mut pending = [Some(before.to_vec()), Some(in_hold.to_vec())];
    let seen = Arc::clone(&last_hold);
    let report = rt::run_loop_observed(&mut daq, setup, move |s: &Sample, commands| {
        let slot = usize::from(s.stage == StageKind::Hold);
        if s.stage == StageKind::Preflight || slot == 1 {
            for c in pending[slot].take().unwrap_or_default() {
                commands.push(c).expect("room in the command ring");
            }
        }
        if slot == 1 {
            *seen.lock().unwrap() = Some(s.setpoint_gap_m);
        }
    });
    let last = last_hold.lock().unwrap().expect("hold samples");
    Outcome {
        last_hold_setpoint_m: last,
        nominal_m,
        succeeded: report.failure.is_none(),
    }
}

#[test]
fn a_gap_command_before_the_hold_is_ignored() {
    let o = run_with(
        &[Command::SetGap {
            magnet: 0,
            gap_m: 0.0112,
        }],
        &[],
    );
    assert!(o.succeeded);
    for (i, g) in o.last_hold_setpoint_m.iter().enumerate() {
        assert_eq!(
            *g,
            o.nominal_m,
            "magnet {}: the hold's setpoint moved to {g} m after a set_gap sent in preflight",
            i + 1
        );
    }
}

#[test]
fn in_the_hold_only_a_gap_command_within_the_range_for_a_real_magnet_applies() {
    let o = run_with(
        &[],
        &[
            Command::SetGap {
                magnet: 0,
                gap_m: 0.03,
            }, // above the range
            Command::SetGap {
                magnet: 0,
                gap_m: 0.004,
            }, // below it
            Command::SetGap {
                magnet: 0,
                gap_m: f64::NAN,
            },
            Command::SetGap {
                magnet: 7,
                gap_m: 0.0112,
            }, // no such magnet
            Command::SetGap {
                magnet: 3,
                gap_m: 0.0112,
            },
        ],
    );
    assert!(o.succeeded);
    for (i, g) in o.last_hold_setpoint_m.iter().enumerate() {
        let want = if i == 2 { 0.0112 } else { o.nominal_m };
        assert!(
            (g - want).abs() < 1e-9,
            "magnet {}: setpoint {g} m at the hold's end, expected {want} m",
            i + 1
        );
    }
}
