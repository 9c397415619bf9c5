//! The electromagnet laws against the numbers the dissertation and the
//! parameter file give, and against their own derivatives and inverses.

use std::f64::consts::PI;

use maglev_calibration::{BogieParams, MagnetModel};
use proptest::prelude::*;

const NOMINAL_GAP_M: f64 = 0.010;

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("the shipped parameter file must load")
}

fn model() -> MagnetModel {
    MagnetModel::new(&params().magnet)
}

/// The weight each of `magnets` magnets carries (N).
fn weight_share_n(magnets: f64) -> f64 {
    let p = params();
    p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / magnets
}

#[track_caller]
fn assert_close(actual: f64, expected: f64, tolerance: f64, what: &str) {
    assert!(
        (actual - expected).abs() <= tolerance,
        "{what}: {actual} is not within {tolerance} of {expected}"
    );
}

#[test]
fn equilibrium_current_at_10_mm_is_12_33_a_with_six_magnets() {
    let i = model().equilibrium_current_a(weight_share_n(6.0), NOMINAL_GAP_M);
    assert_close(i, 12.33, 0.05, "six-magnet equilibrium current (A)");
}

#[test]
fn equilibrium_current_at_10_mm_is_15_10_a_with_four_magnets() {
    let i = model().equilibrium_current_a(weight_share_n(4.0), NOMINAL_GAP_M);
    assert_close(i, 15.10, 0.05, "four-magnet equilibrium current (A)");
}

#[test]
fn equilibrium_currents_stay_below_the_continuous_rating() {
    let p = params();
    let i = model().equilibrium_current_a(weight_share_n(4.0), NOMINAL_GAP_M);
    assert!(i < p.magnet.max_continuous_current_a, "{i} A");
}

#[test]
fn inductance_at_10_mm_centred_is_0_683_h_and_matches_the_nameplate() {
    let p = params();
    let l = model().inductance_h(NOMINAL_GAP_M, 0.0);
    assert_close(l, 0.683, 0.005, "L(10 mm, 0) (H)");
    assert_close(
        l,
        p.magnet.coil_inductance_h,
        0.01,
        "against the nameplate (H)",
    );
}

#[test]
fn inductance_falls_as_the_gap_opens_and_as_the_magnet_leaves_its_rail() {
    let m = model();
    let l0 = m.inductance_h(NOMINAL_GAP_M, 0.0);
    assert!(m.inductance_h(0.015, 0.0) < l0);
    assert!(m.inductance_h(0.005, 0.0) > l0);
    for y in [0.001, 0.003, 0.008] {
        let left = m.inductance_h(NOMINAL_GAP_M, y);
        assert!(left < l0, "L at y = {y} is {left}, not below {l0}");
        assert_close(
            m.inductance_h(NOMINAL_GAP_M, -y),
            left,
            1e-15,
            "L is even in y",
        );
    }
}

#[test]
fn flux_density_at_the_six_magnet_equilibrium_is_about_0_52_t() {
    let m = model();
    let i = m.equilibrium_current_a(weight_share_n(6.0), NOMINAL_GAP_M);
    let b = m.flux_density_t(i, NOMINAL_GAP_M, 0.0);
    assert_close(b, 0.52, 0.01, "B at equilibrium (T)");
}

#[test]
fn lift_force_is_a_negative_spring_and_falls_with_lateral_offset() {
    let m = model();
    let i = 12.33;
    let f0 = m.lift_force_n(i, NOMINAL_GAP_M, 0.0);
    assert!(m.lift_force_n(i, 0.011, 0.0) < f0);
    assert!(m.lift_force_n(i, 0.009, 0.0) > f0);
    assert!(m.lift_force_n(i, NOMINAL_GAP_M, 0.002) < f0);
    assert_close(
        m.lift_force_n(i, NOMINAL_GAP_M, -0.002),
        m.lift_force_n(i, NOMINAL_GAP_M, 0.002),
        1e-9,
        "lift is even in y",
    );
    assert_close(
        m.lift_force_n(2.0 * i, NOMINAL_GAP_M, 0.0),
        4.0 * f0,
        1e-9,
        "lift goes as I^2",
    );
}

/// Central finite differences of the lift force at (I, z, y).
fn finite_difference_gradients(m: &MagnetModel, i: f64, z: f64, y: f64) -> [f64; 3] {
    let hi = 1e-6 * i.abs().max(1.0);
    let hz = 1e-7;
    let hy = 1e-7;
    [
        (m.lift_force_n(i, z + hz, y) - m.lift_force_n(i, z - hz, y)) / (2.0 * hz),
        (m.lift_force_n(i + hi, z, y) - m.lift_force_n(i - hi, z, y)) / (2.0 * hi),
        (m.lift_force_n(i, z, y + hy) - m.lift_force_n(i, z, y - hy)) / (2.0 * hy),
    ]
}

#[test]
fn lift_gradients_agree_with_central_finite_differences() {
    let m = model();
    let points = [
        (12.33, 0.010, 0.0),
        (15.10, 0.010, 0.0),
        (12.33, 0.010, 0.002),
        (20.0, 0.006, -0.003),
        (5.0, 0.019, 0.004),
        (-12.33, 0.010, 0.001),
        (30.0, 0.004, -0.0005),
    ];
    for (i, z, y) in points {
        let g = m.lift_gradients(i, z, y);
        let analytic = [
            g.dforce_dgap_n_per_m,
            g.dforce_dcurrent_n_per_a,
            g.dforce_dlateral_n_per_m,
        ];
        let numeric = finite_difference_gradients(&m, i, z, y);
        let force = m.lift_force_n(i, z, y);
        // The natural scales of each derivative, so a zero derivative (dF/dy
        // at y = 0) is compared against something meaningful.
        let scales = [force / z, force / i.abs(), force / z];
        for k in 0..3 {
            let tolerance = 1e-6 * analytic[k].abs().max(scales[k]);
            assert!(
                (analytic[k] - numeric[k]).abs() <= tolerance,
                "gradient {k} at (I = {i}, z = {z}, y = {y}): analytic {} numeric {}",
                analytic[k],
                numeric[k]
            );
        }
        assert!(g.dforce_dgap_n_per_m < 0.0, "dF/dz must be negative");
    }
}

#[test]
fn lift_gradients_at_zero_current_are_finite() {
    let g = model().lift_gradients(0.0, NOMINAL_GAP_M, 0.001);
    assert_eq!(g.dforce_dcurrent_n_per_a, 0.0);
    assert_eq!(g.dforce_dgap_n_per_m, 0.0);
    assert_eq!(g.dforce_dlateral_n_per_m, 0.0);
}

#[test]
fn lift_gradient_in_y_vanishes_at_the_centre_line() {
    let g = model().lift_gradients(12.33, NOMINAL_GAP_M, 0.0);
    assert_eq!(g.dforce_dlateral_n_per_m, 0.0);
}

#[test]
fn current_for_lift_refuses_to_push() {
    let m = model();
    assert_eq!(m.current_for_lift_a(0.0, NOMINAL_GAP_M, 0.0), 0.0);
    assert_eq!(m.current_for_lift_a(-500.0, NOMINAL_GAP_M, 0.0), 0.0);
}

proptest! {
    #[test]
    fn current_for_lift_inverts_lift_force(
        force in 1.0f64..20_000.0,
        gap in 0.002f64..0.025,
        lateral in -0.010f64..0.010,
    ) {
        let m = model();
        let i = m.current_for_lift_a(force, gap, lateral);
        prop_assert!(i > 0.0);
        let back = m.lift_force_n(i, gap, lateral);
        prop_assert!((back - force).abs() <= 1e-9 * force, "{} -> {} A -> {}", force, i, back);
    }

    #[test]
    fn gap_from_flux_inverts_flux_density_at_the_centre_line(
        current in 0.5f64..35.0,
        gap in 0.002f64..0.025,
        negative in any::<bool>(),
    ) {
        let m = model();
        let current = if negative { -current } else { current };
        let b = m.flux_density_t(current, gap, 0.0);
        let back = m.gap_from_flux_m(b, current);
        prop_assert!(back.is_some(), "no gap for B = {} at I = {}", b, current);
        let back = back.unwrap_or(f64::NAN);
        prop_assert!((back - gap).abs() <= 1e-9 * gap, "{} -> {} T -> {}", gap, b, back);
    }

    #[test]
    fn lateral_force_pulls_back_towards_the_rail(
        current in 0.5f64..35.0,
        gap in 0.002f64..0.025,
        offset in 1e-5f64..0.010,
    ) {
        let m = model();
        prop_assert!(m.lateral_force_n(current, gap, offset) < 0.0);
        prop_assert!(m.lateral_force_n(current, gap, -offset) > 0.0);
        let sum = m.lateral_force_n(current, gap, offset) + m.lateral_force_n(current, gap, -offset);
        prop_assert!(sum.abs() <= 1e-9 * m.lateral_force_n(current, gap, offset).abs());
    }
}

#[test]
fn gap_from_flux_has_no_answer_when_b_cannot_come_from_a_gap() {
    let p = params().magnet;
    let m = model();
    assert_eq!(m.gap_from_flux_m(0.5, 0.0), None);
    // At or below the fringing term mu0 N I / (pi W) of Eq. 2.55 no positive gap gives B.
    let i = 12.33;
    let fringe_only = p.mu0 * p.turns * i / (PI * p.pole_width_m);
    assert_eq!(m.gap_from_flux_m(fringe_only, i), None);
    assert_eq!(m.gap_from_flux_m(0.5 * fringe_only, i), None);
}

#[test]
fn lateral_force_is_zero_on_the_centre_line() {
    assert_eq!(model().lateral_force_n(12.33, NOMINAL_GAP_M, 0.0), 0.0);
}

#[test]
fn lateral_stiffness_at_the_centre_is_2_fz_over_pi_w_rho() {
    let p = params();
    let m = model();
    let i = m.equilibrium_current_a(weight_share_n(6.0), NOMINAL_GAP_M);
    let h = 1e-7;
    let stiffness = -(m.lateral_force_n(i, NOMINAL_GAP_M, h)
        - m.lateral_force_n(i, NOMINAL_GAP_M, -h))
        / (2.0 * h);
    let fz = m.lift_force_n(i, NOMINAL_GAP_M, 0.0);
    let rho = m.rho(NOMINAL_GAP_M, 0.0);
    let expected = 2.0 * fz / (PI * p.magnet.pole_width_m * rho);
    assert_close(stiffness, expected, 1e-6 * expected, "k_y (N/m)");
    assert_close(
        stiffness,
        41_000.0,
        500.0,
        "k_y at the six-magnet point (N/m)",
    );
}

#[test]
fn evaluation_near_an_anchor_agrees_with_the_exact_laws() {
    let p = maglev_calibration::BogieParams::odu_bogie().unwrap();
    let m = maglev_calibration::MagnetModel::new(&p.magnet);
    for (z0, y0) in [
        (0.010, 0.0),
        (0.010, 0.0075),
        (0.0095, -0.015),
        (0.019, 0.002),
        (0.002, 0.015),
    ] {
        let anchor = m.anchor(z0, y0);
        for (dz, dy) in [
            (0.0, 0.0),
            (1e-6, 0.0),
            (-5e-6, 2e-6),
            (9e-5 * z0 / 0.01, -3e-5),
            (3e-4, 3e-4),
        ] {
            let near = m.at_near(&anchor, z0 + dz, y0 + dy);
            let exact = m.at(z0 + dz, y0 + dy);
            for (a, b) in [
                (near.rho, exact.rho),
                (near.epsilon, exact.epsilon),
                (near.inductance_h, exact.inductance_h),
                (near.inv_inductance_per_h, 1.0 / exact.inductance_h),
                (near.bracket_over_gap, exact.bracket_over_gap),
                (near.inv_gap2, exact.inv_gap2),
            ] {
                assert!(
                    (a - b).abs() <= 1e-12 * b.abs().max(1e-3),
                    "at z0 {z0} y0 {y0} + ({dz}, {dy}): {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn series_terms_agree_with_the_exact_ones_out_to_the_edge_of_their_reach() {
    let p = maglev_calibration::BogieParams::odu_bogie().unwrap();
    let m = maglev_calibration::MagnetModel::new(&p.magnet);
    let reach = maglev_calibration::magnetics::ANCHOR_REACH;
    let mut compared = 0;
    for z0 in [0.002, 0.005, 0.010, 0.019] {
        for y0 in [-0.03, -0.01, -0.002, 0.0, 0.001, 0.0075, 0.02, 0.04] {
            let anchor = m.anchor(z0, y0);
            let w0: f64 = y0 / z0;
            // The lateral series converge within sqrt(1 + w0^2) of w0.
            let radius = (1.0 + w0 * w0).sqrt();
            for along in [-0.999, -0.5, -0.01, 0.3, 0.999] {
                for relative_dz in [-0.999 * reach, 0.0, 0.999 * reach] {
                    let z = z0 * (1.0 + relative_dz);
                    let y = (w0 + along * reach * radius) * z;
                    let (near, in_reach) = m.terms_near(&anchor, z, y);
                    assert!(in_reach, "({z}, {y}) from the anchor at ({z0}, {y0})");
                    let exact = m.terms(z, y);
                    for (name, a, b) in [
                        ("atan w", near.atan_w, exact.atan_w),
                        ("ln(1 + w^2)", near.ln1p_w2, exact.ln1p_w2),
                        ("ln z", near.ln_gap, exact.ln_gap),
                    ] {
                        assert!(
                            (a - b).abs() <= 1e-14 * b.abs().max(1.0),
                            "{name} at ({z}, {y}) from ({z0}, {y0}): {a} vs {b}"
                        );
                    }
                    compared += 1;
                }
            }
        }
    }
    assert_eq!(compared, 4 * 8 * 5 * 3);
}
