//! The girder of chapter 5 against closed-form beam theory: the static
//! deflection of a simply supported span under the bogie's weight, and the
//! natural frequencies its modes ring at once the bogie has left it.

use maglev_calibration::BogieParams;
use maglev_sim::track::TrackConfig;
use maglev_sim::{
    BogieModel, Disturbances, Drive, InitialState, Plant, PlantConfig, PlantInputs, StaggerLayout,
    MAGNETS,
};

fn resting_on_the_girder(p: &BogieParams, track: TrackConfig) -> Plant {
    let mut plant = Plant::new(
        BogieModel::new(p, StaggerLayout::Centred).unwrap(),
        PlantConfig {
            drive: Drive::Amplifier,
            substeps: 1,
            period_s: 1.0 / p.sensors.sample_rate_hz,
            initial: InitialState::Resting,
            disturbances: Disturbances {
                track: Some(track),
                ..Disturbances::default()
            },
        },
    );
    plant.set_inputs(&PlantInputs::default());
    plant
}

fn track(speed_m_s: f64, spans: u32, start_m: f64, start_s: f64) -> TrackConfig {
    TrackConfig {
        speed_m_s,
        spans,
        start_m,
        start_s,
        roll_lateral: false,
        joint_misalignment: false,
        roughness: None,
        crosswind: None,
        seed: 1,
    }
}

/// Deflection at `x` of a simply supported beam (length `l`, rigidity
/// `ei`) under a point load `p` at `a` (Euler-Bernoulli, the textbook's
/// `P b x (L^2 - b^2 - x^2) / (6 L EI)` for `x <= a`, `b = L - a`).
fn point_load_deflection(l: f64, ei: f64, p: f64, a: f64, x: f64) -> f64 {
    let (a, x) = if x <= a { (a, x) } else { (l - a, l - x) };
    let b = l - a;
    p * b * x * (l * l - b * b - x * x) / (6.0 * l * ei)
}

#[test]
fn the_static_deflection_under_the_resting_bogie_is_the_beams_within_one_percent() {
    let p = BogieParams::odu_bogie().unwrap();
    let g = p.girder;
    let period = g.span_m + g.column_rigid_length_m;
    // The bogie stands at mid-span of beam 0 (it would move only after 1e6 s).
    // (Over a joint the deflections are below a micrometre, where five modes
    // of a series converging as 1 / n^4 leave a few percent of nothing.)
    for start_m in [0.5 * period] {
        let plant = resting_on_the_girder(&p, track(10.0, 1, start_m, 1e6));
        let truth = plant.truth();
        let girder = truth.girder.expect("on the girder");
        // Closed form: each magnet's share of the weight spread over its pole
        // face (a quadrature of the point-load formula), on its own beam:
        let share = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / MAGNETS as f64;
        let (l, ei, lm) = (g.span_m, g.flexural_rigidity_n_m2, p.magnet.pole_length_m);
        let local = |s: f64| {
            let beam = (s / period).floor();
            (beam, s - beam * period - 0.5 * g.column_rigid_length_m)
        };
        let stations: Vec<f64> = p.layout.magnets.iter().map(|m| start_m + m.x).collect();
        let pieces = 400;
        let patch = |s: f64, j: usize| s - 0.5 * lm + lm * (j as f64 + 0.5) / pieces as f64;
        let mut worst: f64 = 0.0;
        for (i, &xi) in stations.iter().enumerate() {
            let (beam_i, _) = local(xi);
            // The mean over magnet i's pole face of the deflection the six loads make.
            let mut w = 0.0;
            for j in 0..pieces {
                let (bx, ux) = local(patch(xi, j));
                if bx != beam_i || !(0.0..=l).contains(&ux) {
                    continue;
                }
                for &xk in &stations {
                    for m in 0..pieces {
                        let (bk, uk) = local(patch(xk, m));
                        if bk == bx && (0.0..=l).contains(&uk) {
                            w += point_load_deflection(l, ei, share / pieces as f64, uk, ux);
                        }
                    }
                }
            }
            w /= pieces as f64;
            let sim = girder.deflection_m[i];
            println!(
                "magnet {}: deflection {:.4} mm, beam theory {:.4} mm",
                i + 1,
                sim * 1e3,
                w * 1e3
            );
            worst = worst.max(((sim - w) / w).abs());
        }
        println!(
            "largest relative difference from beam theory: {:.3} % (limit 1 %)",
            100.0 * worst
        );
        assert!(worst < 0.01, "{worst}");
        // The textbook's PL^3 / 48 EI for the whole weight at mid-span bounds
        // what the spread bogie makes.
        let bound = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 * l.powi(3) / (48.0 * ei);
        assert!(girder.deflection_m.iter().all(|&w| w < bound), "{bound}");
    }
}

/// Each mode's coordinate rings freely at its own frequency once the
/// bogie has left the span: zero crossings against `f_n = (n^2 pi / 2 L^2) sqrt(EI / m_b)`.
#[test]
fn a_span_left_behind_rings_at_the_beams_natural_frequencies_within_one_percent() {
    let p = BogieParams::odu_bogie().unwrap();
    let g = p.girder;
    let mut plant = resting_on_the_girder(&p, track(10.0, 2, 0.0, 0.0));
    let period_s = 1.0 / p.sensors.sample_rate_hz;
    // Beam 0 (even slot) is left when the rear magnets pass joint 1 (27 m + 1.4 m at 10 m/s);
    // its slot is cleared when the front magnets reach joint 2 (54 m - 1.2 m).
    let (left_s, cleared_s) = (2.9, 5.2);
    let mut series: Vec<Vec<(f64, f64)>> = vec![Vec::new(); g.modes];
    while plant.time_s() < cleared_s - 0.05 {
        plant.advance();
        let t = plant.time_s();
        if t > left_s {
            let girder = plant.truth().girder.unwrap();
            for (n, s) in series.iter_mut().enumerate() {
                s.push((t, girder.heave[0][n]));
            }
        }
    }
    for (k, s) in series.iter().enumerate() {
        let n = k + 1;
        let want = (n * n) as f64 * std::f64::consts::PI / (2.0 * g.span_m * g.span_m)
            * (g.flexural_rigidity_n_m2 / g.mass_per_length_kg_m).sqrt();
        let damped = want * (1.0 - g.damping_ratio * g.damping_ratio).sqrt();
        // Upward zero crossings, interpolated.
        let crossings: Vec<f64> = s
            .windows(2)
            .filter(|w| w[0].1 < 0.0 && w[1].1 >= 0.0)
            .map(|w| w[0].0 + period_s * w[0].1 / (w[0].1 - w[1].1))
            .collect();
        assert!(
            crossings.len() >= 4,
            "mode {n}: {} crossings",
            crossings.len()
        );
        let f = (crossings.len() - 1) as f64 / (crossings[crossings.len() - 1] - crossings[0]);
        println!("girder heave mode {n}: rings at {f:.4} Hz, beam theory {want:.4} Hz (damped {damped:.4} Hz)");
        assert!((f / damped - 1.0).abs() < 0.01, "mode {n}: {f} vs {damped}");
    }
}
