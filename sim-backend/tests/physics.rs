//! The plant's physics, checked apart from any controller: equilibrium, the
//! open-loop instability at its predicted rate, passive lateral guidance,
//! free fall onto the skids, the skids' sliding friction, and rail contact.

use maglev_calibration::BogieParams;
use maglev_sim::{
    BogieModel, Disturbances, Drive, InitialState, Plant, PlantConfig, PlantInputs, StaggerLayout,
    MAGNETS,
};

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("the shipped parameter file loads")
}

fn plant(p: &BogieParams, drive: Drive, initial: InitialState, stagger: StaggerLayout) -> Plant {
    disturbed_plant(p, drive, initial, stagger, Disturbances::default())
}

fn disturbed_plant(
    p: &BogieParams,
    drive: Drive,
    initial: InitialState,
    stagger: StaggerLayout,
    disturbances: Disturbances,
) -> Plant {
    let model = BogieModel::new(p, stagger).expect("model");
    Plant::new(
        model,
        PlantConfig {
            drive,
            substeps: 1,
            period_s: 1.0 / p.sensors.sample_rate_hz,
            initial,
            disturbances,
        },
    )
}

fn ideal_currents(current_a: [f64; MAGNETS]) -> PlantInputs {
    PlantInputs {
        current_command_a: current_a,
        amplifier_enabled: [true; MAGNETS],
    }
}

fn equilibrium_current_a(p: &BogieParams) -> f64 {
    let model = BogieModel::new(p, StaggerLayout::Centred).unwrap();
    let weight_share_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / 6.0;
    model
        .magnet
        .equilibrium_current_a(weight_share_n, p.gap.nominal_m)
}

#[test]
fn equilibrium_current_holds_the_bogie_still_at_10_mm() {
    let p = params();
    let i0 = equilibrium_current_a(&p);
    assert!((i0 - 12.33).abs() < 0.05, "equilibrium current {i0} A");
    let initial = InitialState::Levitated {
        gap_m: 0.010,
        lateral_m: 0.0,
        current_a: [i0; MAGNETS],
    };
    let sim = plant(&p, Drive::IdealCurrent, initial, StaggerLayout::Centred);
    let truth = sim.truth();
    // The flexible modes sit at their static deflection, a few tens of
    // micrometres at the magnets, so the rigid body is in balance but for the
    // force those micrometres make.
    let lift_n: f64 = truth.magnets.iter().map(|m| m.force_z_n).sum();
    let weight_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2;
    assert!(
        (lift_n - weight_n).abs() < 1e-3 * weight_n,
        "lift {lift_n} N, weight {weight_n} N"
    );
    assert!(
        truth.acceleration.heave.abs() < 0.01,
        "heave acceleration {}",
        truth.acceleration.heave
    );
    assert!(
        truth.acceleration.roll.abs() < 1e-3,
        "roll acceleration {}",
        truth.acceleration.roll
    );
    assert!(
        truth.acceleration.pitch.abs() < 1e-3,
        "pitch acceleration {}",
        truth.acceleration.pitch
    );
    for m in &truth.magnets {
        assert!((m.gap_m - 0.010).abs() < 1e-4, "gap {} m", m.gap_m);
        assert!(
            (m.inductance_h - 0.683).abs() < 0.005,
            "L = {} H",
            m.inductance_h
        );
        assert!(
            (m.flux_density_t - 0.52).abs() < 0.01,
            "B = {} T",
            m.flux_density_t
        );
    }
}

#[test]
fn four_magnet_equilibrium_current_is_15_10_a() {
    let p = params();
    let model = BogieModel::new(&p, StaggerLayout::Centred).unwrap();
    let share_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / 4.0;
    let i0 = model.magnet.equilibrium_current_a(share_n, p.gap.nominal_m);
    assert!((i0 - 15.10).abs() < 0.05, "{i0} A");
}

#[test]
fn heave_diverges_at_the_rate_of_the_linearization() {
    let p = params();
    let i0 = equilibrium_current_a(&p);
    let model = BogieModel::new(&p, StaggerLayout::Centred).unwrap();
    let k_z = -6.0
        * model
            .magnet
            .lift_gradients(i0, 0.010, 0.0)
            .dforce_dgap_n_per_m;
    let predicted = (k_z / p.vehicle.mass_kg).sqrt();
    // Two runs from rest, one with every gap 1 um wider: their difference is
    // the linear response to a heave perturbation, d0 cosh(lambda t).
    let d0 = 1e-6;
    let start = |gap_m: f64| {
        let initial = InitialState::Levitated {
            gap_m,
            lateral_m: 0.0,
            current_a: [i0; MAGNETS],
        };
        let mut sim = plant(&p, Drive::IdealCurrent, initial, StaggerLayout::Centred);
        sim.set_inputs(&ideal_currents([i0; MAGNETS]));
        sim
    };
    let mut base = start(0.010);
    let mut perturbed = start(0.010 + d0);
    let mean_gap = |s: &Plant| s.truth().magnets.iter().map(|m| m.gap_m).sum::<f64>() / 6.0;
    // Measure lambda once the difference has grown 100-fold (still linear).
    while mean_gap(&perturbed) - mean_gap(&base) < 100.0 * d0 {
        base.advance();
        perturbed.advance();
        assert!(base.time_s() < 1.0, "no divergence within 1 s");
    }
    let measured = ((mean_gap(&perturbed) - mean_gap(&base)) / d0).acosh() / base.time_s();
    let error = (measured - predicted).abs() / predicted;
    assert!(
        error < 0.05,
        "measured {measured:.2} 1/s, predicted sqrt(k_z/m) = {predicted:.2} 1/s"
    );
}

#[test]
fn lateral_offset_without_stagger_meets_a_restoring_force() {
    let p = params();
    let i0 = equilibrium_current_a(&p);
    for offset_m in [0.002, -0.002] {
        let initial = InitialState::Levitated {
            gap_m: 0.010,
            lateral_m: offset_m,
            current_a: [i0; MAGNETS],
        };
        let sim = plant(&p, Drive::IdealCurrent, initial, StaggerLayout::Centred);
        let total_n: f64 = sim.truth().magnets.iter().map(|m| m.force_y_n).sum();
        assert!(
            total_n * offset_m < 0.0,
            "offset {offset_m} m meets {total_n} N"
        );
        // About 41 kN/m per magnet (ERRATA.md, lateral guidance).
        let stiffness = -total_n / offset_m / 6.0;
        assert!((stiffness - 41e3).abs() < 2e3, "{stiffness} N/m per magnet");
    }
}

#[test]
fn without_current_the_bogie_falls_at_g_and_rests_on_its_skids() {
    let p = params();
    let initial = InitialState::Levitated {
        gap_m: 0.010,
        lateral_m: 0.0,
        current_a: [0.0; MAGNETS],
    };
    let mut sim = plant(&p, Drive::IdealCurrent, initial, StaggerLayout::Centred);
    sim.set_inputs(&ideal_currents([0.0; MAGNETS]));
    for m in &sim.truth().magnets {
        assert!(
            (m.accel_m_s2 - 9.81).abs() < 1e-9,
            "falls at {} m/s^2",
            m.accel_m_s2
        );
    }
    for _ in 0..10_000 {
        sim.advance();
    }
    for m in &sim.truth().magnets {
        assert!(m.on_skid, "magnet not on its skid");
        assert!((m.gap_m - 0.019).abs() < 1e-4, "rests at {} m", m.gap_m);
        assert!(
            m.gap_rate_m_s.abs() < 1e-4,
            "still moving at {} m/s",
            m.gap_rate_m_s
        );
    }
    assert_eq!(sim.contacts().rail_contacts, [0; MAGNETS]);
}

#[test]
fn a_closing_gap_ends_in_reported_rail_contact_never_passing_through() {
    let p = params();
    let i0 = equilibrium_current_a(&p);
    let initial = InitialState::Levitated {
        gap_m: 0.010,
        lateral_m: 0.0,
        current_a: [1.2 * i0; MAGNETS],
    };
    let mut sim = plant(&p, Drive::IdealCurrent, initial, StaggerLayout::Centred);
    sim.set_inputs(&ideal_currents([1.2 * i0; MAGNETS]));
    let mut lowest_gap_m = f64::INFINITY;
    for _ in 0..5_000 {
        sim.advance();
        for m in &sim.truth().magnets {
            lowest_gap_m = lowest_gap_m.min(m.gap_m);
        }
    }
    assert!(
        sim.contacts().rail_contacts.iter().all(|&n| n >= 1),
        "{:?}",
        sim.contacts()
    );
    assert!(sim.contacts().first_rail_contact_s.is_some());
    for m in &sim.truth().magnets {
        assert!(m.on_rail, "magnet not clamped to the rail at the end");
        assert!(
            m.gap_rate_m_s.abs() < 1e-3,
            "still moving at {} m/s",
            m.gap_rate_m_s
        );
    }
    assert!(
        lowest_gap_m > -1e-3,
        "pole face went {lowest_gap_m} m into the rail"
    );
}

/// A resting bogie pushed sideways by a steady force, from 0.5 s on.
fn resting_bogie_pushed_sideways(p: &BogieParams, force_n: f64) -> Plant {
    let gust = maglev_calibration::params::WindGust {
        amplitude_n: force_n,
        start_s: 0.5,
        end_s: 100.0,
        shape: maglev_calibration::params::GustShape::OneMinusCosine,
        rise_s: 0.01,
    };
    let disturbances = Disturbances {
        wind_gust: Some(gust),
        ..Disturbances::default()
    };
    disturbed_plant(
        p,
        Drive::Amplifier,
        InitialState::Resting,
        StaggerLayout::Centred,
        disturbances,
    )
}

#[test]
fn skids_hold_the_resting_bogie_below_their_friction_limit_and_slide_above_it() {
    let p = params();
    let weight_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2;
    let limit_n = p.contact.skid_friction_coefficient * weight_n;
    // Three times the dissertation's gust (Sec. 3.5.3), well below mu m g:
    // the skids hold, but for the regularized friction's creep at F / c
    // over the six skids (a quarter of a millimetre per second).
    let force_n = 3.0 * 471.18;
    let mut held = resting_bogie_pushed_sideways(&p, force_n);
    for _ in 0..25_000 {
        held.advance();
    }
    let creep_m_s = held.truth().velocity.lateral;
    let expected_m_s = force_n / (6.0 * p.contact.skid_friction_damping_n_s_per_m);
    assert!(
        (creep_m_s - expected_m_s).abs() < 0.05 * expected_m_s && creep_m_s < 3e-4,
        "creeps at {creep_m_s} m/s under {force_n} N, F / c = {expected_m_s}"
    );
    // Twice the Coulomb limit: it slides at (F - mu m g) / m.
    let force_n = 2.0 * limit_n;
    let mut sliding = resting_bogie_pushed_sideways(&p, force_n);
    for _ in 0..10_000 {
        sliding.advance();
    }
    // The magnets' eddy-current damping acts on the sliding bogie too.
    let truth = sliding.truth();
    let eddy_n = 6.0 * sliding.model().eddy_lateral_damping_n_s_per_m * truth.velocity.lateral;
    let expected_m_s2 = (force_n - limit_n - eddy_n) / p.vehicle.mass_kg;
    let accel_m_s2 = truth.acceleration.lateral;
    assert!(
        (accel_m_s2 - expected_m_s2).abs() < 0.01 * expected_m_s2,
        "slides at {accel_m_s2} m/s^2, (F - mu N - eddy) / m = {expected_m_s2}"
    );
}
