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

/// `procedure`'s file with a hold of `hold_s` (and its gain file's path made
/// absolute), written into `dir`.
fn with_hold(procedure: &str, hold_s: f64, dir: &std::path::Path) -> String {
    let shipped = maglevd::procedure::procedures_dir();
    let text = std::fs::read_to_string(shipped.join(format!("{procedure}.toml")))
        .expect("shipped procedure")
        .replace(
            "gains = \"../gains/",
            &format!("gains = \"{}/../gains/", shipped.display()),
        )
        .replace(
            "[hold]\nduration_s = 4.0",
            &format!("[hold]\nduration_s = {hold_s}"),
        );
    let path = dir.join(format!("{procedure}-long-hold.toml"));
    std::fs::write(&path, text).expect("write");
    path.display().to_string()
}

/// What a run did with one set_gap at the hold's start.
struct Held {
    succeeded: bool,
    /// The commanded magnet's gap at the hold's end.
    reached_m: f64,
    /// The largest coil current in the hold and the landing.
    peak_current_a: f64,
}

fn hold_at(procedure_file: &str, magnet: u8, gap_m: f64) -> Held {
    let opts = RunOptions::new(procedure_file);
    let prepared = maglevd::prepare(&opts).expect("prepare");
    let (mut daq, setup) = maglevd::run::build(&opts, &prepared).expect("build");
    let seen = Arc::new(Mutex::new((0.0f64, 0.0f64)));
    let s2 = Arc::clone(&seen);
    let mut sent = false;
    let i = usize::from(magnet.max(1)) - 1;
    let report = rt::run_loop_observed(&mut daq, setup, move |s: &Sample, commands| {
        let mut g = s2.lock().unwrap();
        if s.stage == StageKind::Hold {
            if !sent {
                commands
                    .push(Command::SetGap { magnet, gap_m })
                    .expect("room");
                sent = true;
            }
            g.0 = s.gap_m[i];
        }
        if matches!(s.stage, StageKind::Hold | StageKind::Land) {
            g.1 = s.current_a.iter().fold(g.1, |m, c| m.max(c.abs()));
        }
    });
    let (reached_m, peak_current_a) = *seen.lock().unwrap();
    Held {
        succeeded: report.failure.is_none(),
        reached_m,
        peak_current_a,
    }
}

/// The edges of what `set_gap` accepts (the API's reach, `api::gap_limits`)
/// held in a hold long enough to get there (14 s: 10.5 mm at 2 mm/s along
/// the smooth step takes 11.5 s): each is reached, held and landed from
/// with at least 5 A to spare below the 35 A over-current trip. The values
/// the API accepted before (the loop's whole band: 20.5 mm for every
/// magnet; one corner off the others) are refused now, and run through
/// the loop they fail the hold (on the skids; the lateral limit of a
/// bogie twisted by the centralized controller's modes, 1 mm), or bring a
/// coil within 5 A of the trip (the decentralized PIDs fighting the
/// frame's stiffness, 0.5 mm).
#[test]
fn the_ends_of_the_set_gap_reach_are_held_and_landed_with_current_to_spare() {
    let dir = tempfile::tempdir().unwrap();
    let trip_a = 35.0;
    for procedure in ["six-centralized", "six-decentralized"] {
        let file = with_hold(procedure, 14.0, dir.path());
        let prepared = maglevd::prepare(&RunOptions::new(&file)).expect("prepare");
        let reach = maglevd::api::gap_limits::Reach::new(&prepared).expect("a reach");
        let nominal = reach.nominal_m;
        // The largest bend of one corner the reach accepts, in micrometres.
        let corner_um = (1..2000)
            .take_while(|k| {
                let mut g = [nominal; 6];
                g[0] += f64::from(*k) * 1e-6;
                reach.check(&g).is_ok()
            })
            .last()
            .unwrap_or(0);
        // And of one middle magnet, towards the rail.
        let middle_um = (1..2000)
            .take_while(|k| {
                let mut g = [nominal; 6];
                g[2] -= f64::from(*k) * 1e-6;
                reach.check(&g).is_ok()
            })
            .last()
            .unwrap_or(0);
        let cases = [
            (0, reach.uniform.lo_m),
            (0, reach.uniform.hi_m),
            (1, nominal + f64::from(corner_um) * 1e-6),
            (3, nominal - f64::from(middle_um) * 1e-6),
        ];
        for (magnet, gap_m) in cases {
            let h = hold_at(&file, magnet, gap_m);
            println!(
                "{procedure}: magnet {magnet} (0: all) to {gap_m} m: succeeded {}, reached {:.5} m, peak {:.2} A in the hold and landing",
                h.succeeded, h.reached_m, h.peak_current_a
            );
            assert!(h.succeeded, "{procedure} at {gap_m} m for magnet {magnet}");
            assert!(
                h.peak_current_a <= trip_a - 5.0,
                "{procedure}: {:.2} A",
                h.peak_current_a
            );
            if magnet == 0 {
                assert!(
                    (h.reached_m - gap_m).abs() < 2e-4,
                    "{procedure}: {}",
                    h.reached_m
                );
            }
        }
        assert!(reach.check(&[0.0205; 6]).unwrap_err().contains("skids"));
        let mut bent = [nominal; 6];
        bent[0] += 0.0005;
        assert!(reach.check(&bent).unwrap_err().contains("stiffness"));
        let all = hold_at(&file, 0, 0.0205);
        let bend_m = if procedure.contains("decentralized") {
            0.0005
        } else {
            0.001
        };
        let corner = hold_at(&file, 1, nominal + bend_m);
        println!(
            "{procedure}: refused now: every magnet to 20.5 mm: succeeded {}, peak {:.2} A; magnet 1 {bend_m} m off: succeeded {}, peak {:.2} A",
            all.succeeded, all.peak_current_a, corner.succeeded, corner.peak_current_a
        );
        assert!(
            !all.succeeded,
            "the bogie sits on its skids inside the tolerance"
        );
        assert!(
            !corner.succeeded || corner.peak_current_a > trip_a - 5.0,
            "{procedure}: the bend was held with {:.2} A",
            corner.peak_current_a
        );
    }
}
