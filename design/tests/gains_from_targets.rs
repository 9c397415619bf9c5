//! The eight shipped gain files are the placement of their targets
//! (`calibration/gains/targets/`): regenerated, they come out byte for
//! byte, and the poles they realize sit on the declared targets.

use maglev_calibration::BogieParams;
use maglev_controllers::{gain_file_path, GainFile, CONFIGURATIONS};
use maglev_design::place::{design_shipped, place, realize, target_poles, unknowns_of};
use maglev_design::targets::{targets_path, Targets};

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("shipped parameters")
}

#[test]
fn regenerating_every_shipped_gain_file_from_its_targets_reproduces_it() {
    let p = params();
    for name in CONFIGURATIONS {
        let (text, placement) = design_shipped(&p, name).unwrap_or_else(|e| panic!("{e}"));
        let shipped = std::fs::read_to_string(gain_file_path(name)).expect("shipped gain file");
        println!("{name}: {} Newton steps", placement.iterations);
        assert!(
            text == shipped,
            "{name}: `maglev-design place {name}` writes another file:\n{text}"
        );
    }
}

#[test]
fn every_shipped_gain_file_realizes_its_targets_within_two_percent_at_the_nominal_gap() {
    let p = params();
    for name in CONFIGURATIONS {
        let targets = Targets::load(&targets_path(name), &p)
            .expect("targets")
            .value;
        let gains = GainFile::shipped(name, &p).expect("gains");
        let wanted = target_poles(&p, &targets).expect("target poles");
        let (realized, _) = realize(&p, &gains, &wanted).expect("realized poles");
        for r in realized {
            let e = r.target.error(r.pole.s);
            println!(
                "{name} {}: target {:.2}, realized {:.2} ({:.3} %)",
                r.target.field,
                r.target.s,
                r.pole.s,
                100.0 * e
            );
            assert!(
                e < 0.02,
                "{name} {}: {:.2} % off",
                r.target.field,
                100.0 * e
            );
        }
    }
}

#[test]
fn new_targets_are_placed_on_the_whole_discrete_loop() {
    // The designer's intent the hand-written file's comment stated (heave pair
    // at 60 rad/s, zeta 0.7, real pole -15) is realizable; the gains that
    // realize it are not the design model's.
    let p = params();
    let mut targets = Targets::load(&targets_path("six-decentralized"), &p)
        .expect("targets")
        .value;
    let t = targets.gap_loop.as_mut().expect("gap loop");
    t.pair.wn_rad_s = 60.0;
    t.pair.zeta = 0.7;
    let start = unknowns_of(&GainFile::shipped("six-decentralized", &p).expect("gains"));
    let placed = place(&p, &targets, &start).unwrap_or_else(|e| panic!("{e}"));
    let g = placed.gains.gap_loop.expect("gap loop");
    println!(
        "heave at (s + 15)(s^2 + 2 0.7 60 s + 60^2) on the whole loop: kp {} ki {} kd {} \
         ({} Newton steps; the design model's (s+15)(s^2+84s+3600) + 1852 s^-2 spring gives \
         kp 6712, ki 54000, kd 99)",
        g.kp_per_s2, g.ki_per_s3, g.kd_per_s, placed.iterations
    );
    for r in &placed.realized {
        assert!(r.target.error(r.pole.s) < 2e-3, "{:?}", r);
    }
    // The coils, the filters and the delay move the poles: the design model's
    // gains realized 91 rad/s, and 60 rad/s needs a third more damping gain.
    assert!(g.kd_per_s > 1.2 * 99.0, "kd {}", g.kd_per_s);
}
