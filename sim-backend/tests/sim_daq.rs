//! The simulated bogie behind the Daq trait: determinism for a seed, noise
//! that changes with the seed and nothing else, 12-bit quantization, the
//! digital lines, and the open-loop CSV.

use std::path::Path;

use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, CurrentCommand, Daq, InputScan, OutputFrame, SensorModels};
use maglev_sim::scenario::{run_open_loop, Scenario};
use maglev_sim::{
    BenchInputs, BogieModel, Disturbances, Drive, InitialState, Pacing, Plant, PlantConfig,
    SensorChain, SensorSet, SimDaq, StaggerLayout, MAGNETS,
};

fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("parameter file")
}

fn sim(p: &BogieParams, map: &ChannelMap, seed: u64) -> SimDaq {
    let model = BogieModel::new(p, StaggerLayout::Centred).unwrap();
    let plant = Plant::new(
        model,
        PlantConfig {
            drive: Drive::Amplifier,
            substeps: 1,
            period_s: 1.0 / p.sensors.sample_rate_hz,
            initial: InitialState::Resting,
            disturbances: Disturbances::default(),
        },
    );
    SimDaq::new(
        plant,
        SensorChain::new(p, SensorSet::nominal(p), seed),
        map,
        CurrentCommand::from_params(p),
        Pacing::Lockstep,
    )
}

/// Runs 2000 scans with the amplifiers enabled and a 5 A command; returns
/// the scans and the true gaps.
fn record(p: &BogieParams, map: &ChannelMap, seed: u64) -> (Vec<InputScan>, Vec<[f64; MAGNETS]>) {
    let mut daq = sim(p, map, seed);
    let models = SensorModels::nominal(p);
    let mut out = OutputFrame::default();
    map.index.amplifier_enable.drive(&mut out.do_bits, true);
    for i in 0..MAGNETS {
        out.ao_v[map.index.current_command[i]] = models.current_command[i].to_volts(5.0);
    }
    let mut scans = Vec::new();
    let mut gaps = Vec::new();
    let mut scan = InputScan::default();
    for _ in 0..2000 {
        daq.read_scan(&mut scan).unwrap();
        daq.write(&out).unwrap();
        scans.push(scan);
        gaps.push(std::array::from_fn(|i| {
            daq.plant().truth().magnets[i].gap_m
        }));
    }
    (scans, gaps)
}

#[test]
fn one_seed_gives_bit_identical_runs() {
    let p = params();
    let map = ChannelMap::lab().unwrap();
    let (a, ga) = record(&p, &map, 42);
    let (b, gb) = record(&p, &map, 42);
    assert_eq!(a, b);
    assert_eq!(ga, gb);
}

#[test]
fn another_seed_changes_only_the_noise() {
    let p = params();
    let map = ChannelMap::lab().unwrap();
    let (a, ga) = record(&p, &map, 1);
    let (b, gb) = record(&p, &map, 2);
    // The plant is driven open loop: the true trajectory is the same.
    assert_eq!(ga, gb);
    assert_ne!(a, b, "the noise did not change with the seed");
    // The scans differ by no more than the noise (6 sigma) and a code step.
    let step_v = 20.0 / 4096.0;
    let gap_noise_v = p.sensors.gap_sensor.noise_rms_m * 10.0 / 0.025;
    for (x, y) in a.iter().zip(&b) {
        for &k in &map.index.gap {
            let d = (x.ai_v[k] - y.ai_v[k]).abs();
            assert!(
                d <= 2.0 * 6.0 * gap_noise_v + 2.0 * step_v,
                "gap channel {k} differs by {d} V"
            );
        }
    }
}

#[test]
fn every_reading_sits_on_a_12_bit_code() {
    let p = params();
    let map = ChannelMap::lab().unwrap();
    let (scans, _) = record(&p, &map, 3);
    let step_v = 20.0 / 4096.0;
    for scan in &scans {
        for &v in &scan.ai_v[..map.analog_inputs.len()] {
            let code = (v + 10.0) / step_v;
            assert!((code - code.round()).abs() < 1e-9, "{v} V is not on a code");
            assert!((0.0..=4095.0).contains(&code.round()));
        }
    }
}

#[test]
fn resting_bogie_reads_its_resting_gap_and_zero_flux() {
    let p = params();
    let map = ChannelMap::lab().unwrap();
    let models = SensorModels::nominal(&p);
    let mut daq = sim(&p, &map, 5);
    let mut scan = InputScan::default();
    daq.read_scan(&mut scan).unwrap();
    for i in 0..MAGNETS {
        let gap = models.gap[i]
            .to_si(scan.ai_v[map.index.gap[i]])
            .expect("gap in band");
        assert!((gap - 0.019).abs() < 50e-6, "gap {i} reads {gap} m");
        let b = models.hall[i]
            .to_si(scan.ai_v[map.index.hall[i]])
            .expect("Hall in band");
        assert!(b.abs() < 0.01, "Hall {i} reads {b} T at rest");
    }
    assert!(
        !map.index.estop.is_asserted(scan.di),
        "e-stop reads pressed"
    );
    assert!(
        !map.index.amplifier_fault.is_asserted(scan.di),
        "amplifier fault reads raised"
    );
}

#[test]
fn a_pressed_estop_reads_asserted_and_cuts_the_amplifiers() {
    let p = params();
    let map = ChannelMap::lab().unwrap();
    let models = SensorModels::nominal(&p);
    let mut daq = sim(&p, &map, 6);
    let mut out = OutputFrame::default();
    map.index.amplifier_enable.drive(&mut out.do_bits, true);
    for i in 0..MAGNETS {
        out.ao_v[map.index.current_command[i]] = models.current_command[i].to_volts(5.0);
    }
    let mut scan = InputScan::default();
    for _ in 0..500 {
        daq.read_scan(&mut scan).unwrap();
        daq.write(&out).unwrap();
    }
    assert!(
        daq.plant().truth().magnets[0].current_a > 4.5,
        "current did not rise"
    );
    daq.set_bench_inputs(BenchInputs {
        estop_pressed: true,
        amplifier_fault: false,
    });
    for _ in 0..500 {
        daq.read_scan(&mut scan).unwrap();
        daq.write(&out).unwrap();
    }
    assert!(map.index.estop.is_asserted(scan.di));
    for m in &daq.plant().truth().magnets {
        assert_eq!(
            m.current_a, 0.0,
            "coil still carries current with the e-stop pressed"
        );
    }
}

#[test]
fn open_loop_csv_is_repeatable_and_has_unit_suffixed_columns() {
    let p = params();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/free-fall.toml");
    let scenario = Scenario::load(&path).unwrap();
    let mut a = Vec::new();
    let mut b = Vec::new();
    let rows = run_open_loop(&p, &scenario, &mut a).unwrap();
    run_open_loop(&p, &scenario, &mut b).unwrap();
    assert_eq!(a, b);
    let text = String::from_utf8(a).unwrap();
    let header = text.lines().next().unwrap();
    for col in [
        "time_s",
        "heave_m",
        "lateral_m",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
        "gap_1_m",
        "gap_6_m",
        "current_1_a",
        "force_z_1_n",
        "force_y_6_n",
        "b_1_t",
        "b_6_t",
    ] {
        assert!(header.split(',').any(|c| c == col), "missing column {col}");
    }
    assert_eq!(rows, 501);
    assert_eq!(text.lines().count(), 502);
}

#[test]
fn a_scenario_with_a_bad_field_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/free-fall.toml"),
    )
    .unwrap()
    .replace("duration_s = 0.5", "duration_s = -1.0");
    std::fs::write(&path, text).unwrap();
    let err = Scenario::load(&path).unwrap_err();
    assert_eq!(err.field, "duration_s");
    assert!(err.to_string().contains("bad.toml"), "{err}");
}
