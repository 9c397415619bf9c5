//! The discrete closed loop of every shipped configuration on the linearized
//! bogie is stable, and the flux loop makes each scheme less sensitive to the
//! operating gap.

use maglev_calibration::BogieParams;
use maglev_controllers::analysis::{
    closed_loop, flux_loop_margins, pole_spread, sensor_delay_samples,
};
use maglev_controllers::{GainFile, CONFIGURATIONS};

fn params() -> BogieParams {
    BogieParams::odu_bogie().unwrap()
}

#[test]
fn every_configuration_is_stable_in_discrete_time_at_the_nominal_gap() {
    let p = params();
    let delay = sensor_delay_samples(&p);
    assert_eq!(delay, 3);
    for name in CONFIGURATIONS {
        let gains = GainFile::shipped(name, &p).unwrap();
        let cl = closed_loop(&p, &gains, p.gap.nominal_m, delay).unwrap();
        println!(
            "{name}: {} states, max |lambda| = {:.7}, margin {:.2e}",
            cl.states,
            cl.spectral_radius(),
            cl.margin()
        );
        assert!(
            cl.fixed_point_error < 1e-9,
            "{name}: operating state is not a fixed point ({})",
            cl.fixed_point_error
        );
        assert!(
            cl.eigenvalues.iter().all(|e| e.norm() < 1.0),
            "{name}: unstable, max |lambda| {}",
            cl.spectral_radius()
        );
    }
}

#[test]
fn flux_inner_loop_has_margins() {
    let p = params();
    let delay = sensor_delay_samples(&p);
    for name in ["six-decentralized-flux", "four-centralized-flux"] {
        let gains = GainFile::shipped(name, &p).unwrap();
        for gap_mm in [8.0, 10.0, 14.0, 19.0] {
            let m = flux_loop_margins(&p, &gains, gap_mm * 1e-3, delay).unwrap();
            println!("{name} at {gap_mm} mm: {m:?}");
            assert!(
                m.phase_margin_deg > 45.0 && m.gain_margin_db > 6.0,
                "{name} at {gap_mm} mm: {m:?}"
            );
        }
    }
}

fn spread(p: &BogieParams, name: &str) -> f64 {
    let gains = GainFile::shipped(name, p).unwrap();
    pole_spread(
        p,
        &gains,
        0.010,
        &[0.008, 0.012, 0.014],
        sensor_delay_samples(p),
    )
    .unwrap()
}

#[test]
fn flux_feedback_makes_each_scheme_less_sensitive_to_the_operating_gap() {
    let p = params();
    for scheme in [
        "six-decentralized",
        "six-centralized",
        "four-decentralized",
        "four-centralized",
    ] {
        let without = spread(&p, scheme);
        let with = spread(&p, &format!("{scheme}-flux"));
        println!("{scheme}: closed-loop pole spread over 8-14 mm: {without:.1} rad/s without flux, {with:.1} rad/s with");
        assert!(
            with < without,
            "{scheme}: {with} with flux, {without} without"
        );
    }
}
