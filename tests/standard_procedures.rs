//! Each of the eight standard procedures (four- and six-magnet x
//! decentralized / centralized x with / without flux feedback) runs to its
//! end on the simulated bogie in lockstep: preflight, arm, lift to 10 mm,
//! hold, land, disarm, with no interlock trip, the gap held within
//! tolerance, and the bogie back on its skids.

mod common;

fn succeeds(procedure: &str) {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), procedure, |_| {});
    assert!(r.succeeded, "{procedure}: {:?}", r.loop_report.failure);
    assert!(
        r.landed,
        "{procedure}: not landed: {:?}",
        r.loop_report.final_gap_m
    );
    assert_eq!(r.first_fault(), maglevd::Fault::None, "{procedure}");
    assert_eq!(r.loop_report.dropped_samples, 0);
    let names: Vec<&str> = r.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(
        names,
        ["preflight", "arm", "lift", "hold", "land", "disarm"]
    );
    let hold = &r.stages[3];
    let active = r.active.iter().filter(|a| **a).count();
    assert_eq!(hold.magnets.len(), active, "{procedure}");
    for m in &hold.magnets {
        assert!(
            m.gap_error_rms_m < 1e-4,
            "{procedure}: magnet {} hold RMS {} m",
            m.magnet,
            m.gap_error_rms_m
        );
        assert!(
            m.gap_error_max_m < 5e-4,
            "{procedure}: magnet {} hold max {} m",
            m.magnet,
            m.gap_error_max_m
        );
        assert!(
            m.peak_current_a > 5.0 && m.peak_current_a < 35.0,
            "{procedure}: magnet {} {} A",
            m.magnet,
            m.peak_current_a
        );
        assert!(m.peak_flux_density_t > 0.3 && m.peak_flux_density_t < 1.0);
    }
    assert!(r.log_path.is_file());
    assert_eq!(r.logger.samples, r.loop_report.ticks);
}

#[test]
fn six_decentralized_lifts_holds_and_lands() {
    succeeds("six-decentralized");
}

#[test]
fn six_decentralized_flux_lifts_holds_and_lands() {
    succeeds("six-decentralized-flux");
}

#[test]
fn six_centralized_lifts_holds_and_lands() {
    succeeds("six-centralized");
}

#[test]
fn six_centralized_flux_lifts_holds_and_lands() {
    succeeds("six-centralized-flux");
}

#[test]
fn four_decentralized_lifts_holds_and_lands() {
    succeeds("four-decentralized");
}

#[test]
fn four_decentralized_flux_lifts_holds_and_lands() {
    succeeds("four-decentralized-flux");
}

#[test]
fn four_centralized_lifts_holds_and_lands() {
    succeeds("four-centralized");
}

#[test]
fn four_centralized_flux_lifts_holds_and_lands() {
    succeeds("four-centralized-flux");
}

#[test]
fn a_gap_step_during_the_hold_is_followed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let r = common::run_in(dir.path(), "gap-step-six-decentralized", |_| {});
    assert!(r.succeeded, "{:?}", r.loop_report.failure);
}

#[test]
fn lockstep_runs_repeat_bit_for_bit_with_a_seed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let a = common::run_in(dir.path(), "four-decentralized", |o| o.seed = 3);
    let b = common::run_in(dir.path(), "four-decentralized", |o| o.seed = 3);
    let c = common::run_in(dir.path(), "four-decentralized", |o| o.seed = 4);
    assert_eq!(a.stages, b.stages);
    assert_eq!(a.loop_report.final_gap_m, b.loop_report.final_gap_m);
    assert_ne!(a.stages, c.stages);
}
