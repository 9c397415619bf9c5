//! Every configuration lifts the simulated bogie from its skids (19 mm) to
//! 10 mm, holds it, and lands it, driven through SimDaq and the drivers'
//! sensor models as the daemon drives it.

mod common;

use common::{Profile, Rig};
use maglev_controllers::MAGNETS;
use maglev_sim::Disturbances;

struct Outcome {
    steady_error_m: [f64; MAGNETS],
    overshoot_m: f64,
    peak_current_a: f64,
    hold_current_a: f64,
    landed_gap_m: f64,
}

fn lift_hold_land(config: &str) -> (Rig, Outcome) {
    let mut rig = Rig::new(config, Disturbances::default(), 7);
    let p = rig.params.clone();
    let profile = Profile::standard(&p, 6.0);
    let active = rig.active();
    let dt = 1.0 / p.sensors.sample_rate_hz;
    let steps = (9.0 / dt) as usize;
    let mut sum = [0.0; MAGNETS];
    let mut count = 0.0;
    let mut min_gap = f64::INFINITY;
    let mut peak_current: f64 = 0.0;
    let mut hold_current: f64 = 0.0;
    for _ in 0..steps {
        let t = rig.time_s;
        rig.tick(&profile.setpoints(t));
        let truth = rig.truth();
        for i in (0..MAGNETS).filter(|&i| active[i]) {
            let m = &truth.magnets[i];
            peak_current = peak_current.max(m.current_a.abs());
            if t > 2.3 && t < 6.0 {
                min_gap = min_gap.min(m.gap_m);
                hold_current = hold_current.max(m.current_a.abs());
            }
            if t > 5.0 && t < 6.0 {
                sum[i] += m.gap_m - p.gap.nominal_m;
            }
        }
        if t > 5.0 && t < 6.0 {
            count += 1.0;
        }
    }
    let landed = (0..MAGNETS)
        .filter(|&i| active[i])
        .map(|i| rig.truth().magnets[i].gap_m)
        .fold(f64::INFINITY, f64::min);
    let outcome = Outcome {
        steady_error_m: sum.map(|s| s / count),
        overshoot_m: (p.gap.nominal_m - min_gap).max(0.0),
        peak_current_a: peak_current,
        hold_current_a: hold_current,
        landed_gap_m: landed,
    };
    (rig, outcome)
}

fn check(config: &str) {
    let (rig, o) = lift_hold_land(config);
    let p = &rig.params;
    let active = rig.active();
    println!(
        "{config}: steady gap error (mm) {:?}, overshoot {:.3} mm, peak current {:.1} A, hold {:.1} A, landed at {:.2} mm, rail contacts {}",
        o.steady_error_m.map(|e| (e * 1e4).round() / 10.0),
        o.overshoot_m * 1e3,
        o.peak_current_a,
        o.hold_current_a,
        o.landed_gap_m * 1e3,
        rig.rail_contacts()
    );
    if rig.rail_contacts() > 0 {
        println!(
            "{config}: first rail contact at {:?} s",
            rig.first_rail_contact_s()
        );
    }
    for i in (0..MAGNETS).filter(|&i| active[i]) {
        assert!(
            o.steady_error_m[i].abs() < 1e-4,
            "{config}: magnet {} steady error {} m",
            i + 1,
            o.steady_error_m[i]
        );
    }
    assert!(
        o.overshoot_m < 1e-3,
        "{config}: overshoot {} m",
        o.overshoot_m
    );
    assert_eq!(rig.rail_contacts(), 0, "{config}: touched the rail");
    assert!(
        o.peak_current_a <= p.magnet.max_peak_current_a,
        "{config}: peak current {} A",
        o.peak_current_a
    );
    assert!(
        o.hold_current_a <= p.magnet.max_continuous_current_a,
        "{config}: hold current {} A",
        o.hold_current_a
    );
    assert!(
        o.landed_gap_m > p.gap.resting_m - 1e-3,
        "{config}: not landed, gap {} m",
        o.landed_gap_m
    );
}

#[test]
fn six_decentralized_lifts_holds_and_lands() {
    check("six-decentralized");
}

#[test]
fn six_decentralized_flux_lifts_holds_and_lands() {
    check("six-decentralized-flux");
}

#[test]
fn six_centralized_lifts_holds_and_lands() {
    check("six-centralized");
}

#[test]
fn six_centralized_flux_lifts_holds_and_lands() {
    check("six-centralized-flux");
}

#[test]
fn four_decentralized_lifts_holds_and_lands() {
    check("four-decentralized");
}

#[test]
fn four_decentralized_flux_lifts_holds_and_lands() {
    check("four-decentralized-flux");
}

#[test]
fn four_centralized_lifts_holds_and_lands() {
    check("four-centralized");
}

#[test]
fn four_centralized_flux_lifts_holds_and_lands() {
    check("four-centralized-flux");
}
