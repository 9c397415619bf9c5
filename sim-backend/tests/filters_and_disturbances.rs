//! The anti-aliasing filter's response, the disturbances' shapes, and paced
//! mode's hold on wall-clock time (a lower bound only, so a slow machine
//! cannot fail it).

use std::time::{Duration, Instant};

use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, CurrentCommand, Daq, InputScan};
use maglev_sim::butterworth::{Butterworth, FilterBank};
use maglev_sim::disturbance::{gust_force_n, GapVariation, PayloadStep};
use maglev_sim::{
    BogieModel, Disturbances, Drive, InitialState, Pacing, Plant, PlantConfig, SensorChain,
    SensorSet, SimDaq, StaggerLayout,
};

fn params() -> BogieParams {
    BogieParams::odu_bogie().unwrap()
}

#[test]
fn the_anti_aliasing_filter_is_an_8_pole_butterworth_at_its_corner() {
    let p = params();
    let aa = p.sensors.anti_alias_filter;
    let fs = p.sensors.sample_rate_hz;
    let f = Butterworth::low_pass(aa.order, aa.cutoff_hz, fs);
    assert!(
        (f.gain_at(0.0, fs) - 1.0).abs() < 1e-12,
        "DC gain {}",
        f.gain_at(0.0, fs)
    );
    let corner_db = 20.0 * f.gain_at(aa.cutoff_hz, fs).log10();
    assert!(
        (corner_db + 3.01).abs() < 0.05,
        "{corner_db} dB at the corner"
    );
    // Flat where the control loops work: under 0.01 dB loss at 100 Hz.
    assert!(20.0 * f.gain_at(100.0, fs).log10() > -0.01);
    // A step settles to its value with unit DC gain.
    let mut bank = FilterBank::<1>::default();
    let mut y = [0.0];
    for _ in 0..200 {
        y = [1.0];
        bank.filter(&f, &mut y);
    }
    assert!((y[0] - 1.0).abs() < 1e-9, "step settles at {}", y[0]);
}

#[test]
fn the_gust_rises_holds_and_falls_with_1_cosine_edges() {
    let g = params().disturbances.wind_gust;
    assert_eq!(gust_force_n(&g, g.start_s - 1.0), 0.0);
    assert!((gust_force_n(&g, g.start_s + 0.5 * g.rise_s) - 0.5 * g.amplitude_n).abs() < 1e-9);
    assert!((gust_force_n(&g, 0.5 * (g.start_s + g.end_s)) - g.amplitude_n).abs() < 1e-12);
    assert!((gust_force_n(&g, g.end_s - 0.5 * g.rise_s) - 0.5 * g.amplitude_n).abs() < 1e-9);
    assert_eq!(gust_force_n(&g, g.end_s + 0.1), 0.0);
}

#[test]
fn a_payload_step_and_a_rail_variation_act_on_the_resting_bogie() {
    let p = params();
    let start = |disturbances: Disturbances| {
        let model = BogieModel::new(&p, StaggerLayout::Centred).unwrap();
        Plant::new(
            model,
            PlantConfig {
                drive: Drive::IdealCurrent,
                substeps: 1,
                period_s: 1e-4,
                initial: InitialState::Resting,
                disturbances,
            },
        )
    };
    let mut plain = start(Disturbances::default());
    // 30 % more mass compresses the skids 30 % more.
    let mut loaded = start(Disturbances {
        payload_step: Some(PayloadStep {
            time_s: 0.1,
            mass_kg: 0.3 * p.vehicle.mass_kg,
        }),
        ..Default::default()
    });
    // The rail moving 1 mm at 2 Hz: the bogie on its skids rides with it.
    let mut varied = start(Disturbances {
        gap_variation: Some(GapVariation {
            amplitude_m: 0.001,
            freq_hz: 2.0,
            start_s: 0.0,
            duration_s: 10.0,
        }),
        ..Default::default()
    });
    for k in 0..5000 {
        plain.advance();
        loaded.advance();
        if k < 1250 {
            varied.advance();
        }
    }
    let compression = |s: &Plant| s.truth().magnets[2].gap_m - p.gap.resting_m;
    let ratio = compression(&loaded) / compression(&plain);
    assert!((ratio - 1.3).abs() < 0.05, "skid compression ratio {ratio}");
    // A quarter period in (0.125 s) the rail is 1 mm lower.
    let truth = varied.truth();
    assert!(
        (truth.rail_m - 0.001).abs() < 1e-9,
        "rail at {} m",
        truth.rail_m
    );
    let rode_m = truth.position.heave - plain.truth().position.heave;
    assert!(
        (rode_m - 0.001).abs() < 5e-5,
        "the bogie moved {rode_m} m with the rail"
    );
}

#[test]
fn paced_mode_holds_the_plant_to_wall_clock_time() {
    let p = params();
    let map = ChannelMap::lab().unwrap();
    let model = BogieModel::new(&p, StaggerLayout::Centred).unwrap();
    let plant = Plant::new(
        model,
        PlantConfig {
            drive: Drive::Amplifier,
            substeps: 1,
            period_s: 1e-4,
            initial: InitialState::Resting,
            disturbances: Disturbances::default(),
        },
    );
    let sensors = SensorChain::new(&p, SensorSet::nominal(&p), 1);
    let mut daq = SimDaq::new(
        plant,
        sensors,
        &map,
        CurrentCommand::from_params(&p),
        Pacing::RealTime,
    );
    let mut scan = InputScan::default();
    let start = Instant::now();
    for _ in 0..=500 {
        daq.read_scan(&mut scan).unwrap();
    }
    // 500 periods of 100 us after the first scan: never sooner than 50 ms.
    assert!(
        start.elapsed() >= Duration::from_millis(50),
        "{:?}",
        start.elapsed()
    );
    assert!((daq.plant().time_s() - 0.05).abs() < 1e-9);
}
