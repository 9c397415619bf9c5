//! The dissertation's design figures by the tool, beside its statements:
//! the 2-DOF pair's RGA, coupling factor, Niederlinski index, pole-zero
//! maps and MIMO root loci (Sec. 3.3-3.4), the LQR search's gradient
//! (Eq. 3.51 with ERRATA's Eq. 3.49) and convergence, case 4 both ways.

use maglev_calibration::BogieParams;
use maglev_controllers::GainFile;
use maglev_design::figures::{bogie_loci, pair_pd, pairs};
use maglev_design::flux::case4;
use maglev_design::lqr::{Gradient, Problem};
use maglev_design::measures::{dc_measures, locus_gains, root_loci};
use maglev_design::pair::PairScheme;

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("shipped parameters")
}

#[test]
fn the_pairs_rga_is_a_half_decentralized_and_the_identity_centralized_rigid_or_flexible() {
    let p = params();
    let dissertation = [
        ("decentralized, rigid", "[0.5 0.5] (Eq. 3.21), kappa 1"),
        (
            "decentralized, flexible",
            "[0.666 0.333] (Eq. 3.23), kappa 0.25",
        ),
        ("centralized, rigid", "[1 0] (Eq. 3.36), kappa 0"),
        (
            "centralized, flexible",
            "[0.9716 0.0316] (Eq. 3.37), kappa ~0",
        ),
    ];
    for ((label, scheme, pair), (_, theirs)) in pairs(&p, 0.0).into_iter().zip(dissertation) {
        let dc = dc_measures(&pair.model(scheme, false)).expect("G(0) regular");
        println!(
            "{label}: RGA row 1 [{:.4} {:.4}], kappa {:.4}, NI {:.3}   (dissertation: {theirs})",
            dc.rga[0][0], dc.rga[0][1], dc.coupling_factor, dc.niederlinski_index
        );
        let want = if scheme == PairScheme::Decentralized {
            0.5
        } else {
            1.0
        };
        assert!((dc.rga[0][0] - want).abs() < 1e-6, "{label}: {:?}", dc.rga);
        assert!(
            dc.niederlinski_index > 0.0,
            "{label}: the pairing is not structurally unstable"
        );
    }
    // Held at a 2 mm offset the symmetry breaks: centralized still nearly
    // decoupled (the dissertation's flexible 0.97 / 0.03), decentralized not.
    let off = pairs(&p, 0.002);
    let cen = dc_measures(&off[2].2.model(PairScheme::Centralized, false)).expect("regular");
    let dec = dc_measures(&off[0].2.model(PairScheme::Decentralized, false)).expect("regular");
    println!(
        "at y = 2 mm: centralized [{:.4} {:.4}], decentralized [{:.1} {:.1}]",
        cen.rga[0][0], cen.rga[0][1], dec.rga[0][0], dec.rga[0][1]
    );
    assert!(cen.rga[0][0] > 0.95 && cen.rga[0][0] < 1.0);
    assert!(dec.rga[0][0] > 10.0);
}

#[test]
fn the_flexible_pair_has_two_lightly_damped_zeros_and_the_rigid_one_none() {
    let p = params();
    for (label, scheme, pair) in pairs(&p, 0.0) {
        let ss = pair.model(scheme, false);
        let zeros = ss.transmission_zeros();
        let unstable: Vec<_> = ss.poles_s().into_iter().filter(|s| s.re > 1e-6).collect();
        println!("{label}: zeros {zeros:.2?}, unstable poles {unstable:.2?}");
        if pair.is_flexible() {
            assert_eq!(zeros.len(), 2, "{label}");
            for z in zeros {
                // The secondary's resonance sqrt(kappa / m1) = 76.6 rad/s, damped 1 %.
                assert!(
                    (z.norm() - 76.6).abs() < 0.5 && z.re < 0.0 && z.re > -1.0,
                    "{z}"
                );
            }
        } else {
            assert!(zeros.is_empty(), "{label}: {zeros:?}");
        }
        // Heave is unstable by itself; T3 cancels the negative spring.
        assert_eq!(
            unstable.len(),
            usize::from(scheme == PairScheme::Decentralized),
            "{label}"
        );
    }
}

#[test]
fn decentralized_loops_leave_the_lateral_poles_alone_and_centralized_ones_move_them() {
    let p = params();
    for (label, scheme, pair) in pairs(&p, 0.0).into_iter().filter(|x| !x.2.is_flexible()) {
        let ss = pair.model(scheme, true);
        let (h, l) = pair_pd(&pair, scheme);
        let k = pair.pd_feedback(scheme, h, l);
        let loci = root_loci(&ss.a, &ss.b, &k, &ss.c, &locus_gains(3.0, 30));
        // The lateral pair: the open loop's poles with |Im| between 5 and 20 rad/s.
        let lateral = |e: &[nalgebra::Complex<f64>]| {
            e.iter()
                .filter(|s| s.im > 5.0 && s.im < 20.0 && s.re > -1.0)
                .copied()
                .collect::<Vec<_>>()
        };
        let open = lateral(&loci[0].1);
        assert_eq!(open.len(), 1, "{label}: {:?}", loci[0].1);
        let moved = loci
            .iter()
            .map(|(_, e)| {
                e.iter()
                    .map(|s| (s - open[0]).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max);
        println!(
            "{label}: lateral pole {:.2} moves at most {moved:.3} rad/s for k in 0..3",
            open[0]
        );
        match scheme {
            PairScheme::Decentralized => assert!(moved < 1e-6, "{label}: moved {moved}"),
            PairScheme::Centralized => assert!(moved > 5.0, "{label}: moved {moved}"),
        }
    }
    // The whole bogie: six-magnet decentralized leaves its lateral and yaw
    // poles where the passive guidance has them; centralized damps lateral.
    for (name, moves) in [("six-decentralized", false), ("six-centralized", true)] {
        let g = GainFile::shipped(name, &p).expect("gains");
        let loci = bogie_loci(&p, &g, &[0.0, 1.0], 100.0).expect("loci");
        let slowest_lateral = |k: f64| {
            loci.iter()
                .filter(|(g, s, c)| *g == k && c == "lateral" && s.im > 1.0)
                .map(|x| -x.1.re / x.1.norm())
                .fold(f64::INFINITY, f64::min)
        };
        let (before, after) = (slowest_lateral(0.0), slowest_lateral(1.0));
        println!(
            "{name}: the lightest lateral pair's zeta {before:.4} at k = 0, {after:.4} at k = 1"
        );
        assert_eq!(after > 10.0 * before, moves, "{name}");
    }
}

#[test]
fn the_lqr_gradient_matches_differences_of_j_with_the_corrected_eq_3_49_and_the_search_converges() {
    let p = params();
    let g = GainFile::shipped("six-decentralized", &p).expect("gains");
    let l = g.gap_loop.expect("gap loop");
    let problem = Problem::decentralized(&p, &g, 1.0).expect("problem");
    let theta = [l.kp_per_s2, l.ki_per_s3, l.kd_per_s];
    let fd = problem.gradient_by_differences(&theta).expect("stable");
    let corrected = problem
        .gradient(&theta, Gradient::Corrected)
        .expect("stable");
    let printed = problem.gradient(&theta, Gradient::Printed).expect("stable");
    println!("dJ/dtheta: differences {fd:.6?}\n  Eq. 3.51, corrected 3.49 {corrected:.6?}\n  Eq. 3.51, printed 3.49 {printed:.6?}");
    for k in 0..3 {
        assert!((corrected[k] - fd[k]).abs() < 1e-4 * fd[k].abs(), "{k}");
        assert!(
            (printed[k] - fd[k]).abs() > fd[k].abs(),
            "the printed form is off"
        );
    }
    let its = problem
        .search(theta, theta[1], 4, 0.05, &|_| true)
        .expect("search");
    for it in &its {
        println!(
            "  iteration {}: J {:.4}, kp {:.1}, ki {:.1}, kd {:.2}",
            it.iteration, it.j, it.gains[0], it.gains[1], it.gains[2]
        );
    }
    assert!(
        its.windows(2).all(|w| w[1].j < w[0].j),
        "J falls every step"
    );
    assert!(
        its.iter().all(|it| it.gains[1] >= theta[1]),
        "integral action kept"
    );
}

#[test]
fn case_4_is_printed_with_the_outer_loops_retuned_and_on_the_same_targets() {
    let p = params();
    for r in case4(&p).expect("case 4") {
        let (retuned, same) = r.improvements();
        println!(
            "case 4, {}: {:.4} mm without flux; {:.4} mm with flux and its own outer loops ({retuned:.1} % \
             better); {:.4} mm with flux on the same outer targets ({same:.1} % better)   \
             (dissertation: 45.45 % decentralized, 48.5 % centralized)",
            r.scheme,
            r.without_flux_rms_m * 1e3,
            r.flux_retuned_rms_m * 1e3,
            r.flux_same_targets_rms_m * 1e3
        );
        assert!(
            retuned > 0.0 && same > 0.0,
            "the flux loop helps either way"
        );
    }
}

#[test]
fn a_figure_is_written_as_svg() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("pair-pole-zero.svg");
    maglev_design::figures::pair_pole_zero(&params(), &path).expect("figure");
    let text = std::fs::read_to_string(&path).expect("written");
    assert!(text.starts_with("<svg") && text.contains("transmission zeros"));
}
