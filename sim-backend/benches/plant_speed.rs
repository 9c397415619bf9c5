//! How fast the full simulated bogie runs (6 magnets, 4 flexible modes,
//! sensors with anti-aliasing, noise and quantization, 10 kHz scans through
//! `SimDaq`), and how little its results move when the integration step is
//! made 4x finer. A plain gap feedback (written here, not a project
//! controller) holds the bogie levitated. For the speed it reads the
//! quantized, noisy sensors as a controller would; for the accuracy it reads
//! the true gaps, since a quantizer turns the smallest difference into a whole
//! code step and would measure itself instead of the integrator.
//!
//! Goals: >= 200x real time on one core; gaps and currents within 0.1 % of the
//! 4x finer run over the same simulated second.
//!
//! The speed is the simulator's: the full plant through `SimDaq`, driven by
//! the output frames a closed-loop run wrote (the same trajectory, the same
//! work, without this feedback's time, which is a controller's and not the
//! plant's). The closed loop itself is timed too and printed beside it:
//! there each scan also waits for the feedback worked out from the scan
//! before it.
//!
//! It also says where the time goes: the plant alone, replaying the inputs
//! the closed-loop run gave it, the sensor chain alone on what that run's
//! sensors saw, and the rest (the `SimDaq` glue).
//!
//! Then the same on the girder of chapter 5 (the bogie at 30 m/s over its
//! spans, the heave modes of two beams; then with Sec. 6.2's lateral and
//! roll modes, the joints, an ISO 8608 profile and a crosswind), its own
//! closed-loop run recorded and replayed the same way, side by side with
//! the rigid rail's (goal: at least half the rigid rail's speed).

use std::time::Instant;

use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, CurrentCommand, Daq, InputScan, OutputFrame, SensorModels};
use maglev_sim::track::{Crosswind, Iso8608Class, Roughness, TrackConfig};
use maglev_sim::{
    BogieModel, Disturbances, Drive, InitialState, Pacing, Plant, PlantConfig, PlantInputs,
    SensedState, SensorChain, SensorSet, SimDaq, StaggerLayout, MAGNETS,
};

const SIMULATED_S: f64 = 1.0;

struct Run {
    gaps_m: Vec<[f64; MAGNETS]>,
    currents_a: Vec<[f64; MAGNETS]>,
    /// What the plant held after each tick's write, and its truth before it.
    inputs: Vec<PlantInputs>,
    /// What the feedback wrote each tick.
    frames: Vec<OutputFrame>,
    sensed: Vec<SensedState>,
    wall_s: f64,
}

#[derive(Clone, Copy, PartialEq)]
enum Feedback {
    Sensors,
    TrueGaps,
}

/// The rail the bench runs on: the rigid one, or a girder track.
type Rail = Option<TrackConfig>;

/// The girder at Sec. 5.8's top speed over `spans`, heave modes only or
/// with every option of the track.
fn girder_track(everything: bool) -> TrackConfig {
    TrackConfig {
        speed_m_s: 30.0,
        spans: 2,
        start_m: 0.0,
        start_s: 0.0,
        roll_lateral: everything,
        joint_misalignment: everything,
        roughness: everything.then_some(Roughness {
            class: Iso8608Class::A,
            scale: 0.01,
        }),
        crosswind: everything.then_some(Crosswind {
            mean_n: 200.0,
            rms_n: 100.0,
            correlation_length_m: 30.0,
        }),
        seed: 1,
    }
}

/// The bogie levitated at the nominal gap on its equilibrium currents, and those currents.
fn levitated_plant(p: &BogieParams, substeps: usize, rail: Rail) -> (Plant, f64) {
    let model = BogieModel::new(p, StaggerLayout::Centred).expect("model");
    let share_n = p.vehicle.mass_kg * p.vehicle.gravity_m_s2 / MAGNETS as f64;
    let i0 = model.magnet.equilibrium_current_a(share_n, p.gap.nominal_m);
    let plant = Plant::new(
        model,
        PlantConfig {
            drive: Drive::Amplifier,
            substeps,
            period_s: 1.0 / p.sensors.sample_rate_hz,
            initial: InitialState::Levitated {
                gap_m: p.gap.nominal_m,
                lateral_m: 0.0,
                current_a: [i0; MAGNETS],
            },
            disturbances: Disturbances {
                track: rail,
                ..Disturbances::default()
            },
        },
    );
    (plant, i0)
}

/// The levitated plant behind a lockstep `SimDaq`, and its equilibrium currents.
fn levitated_daq(p: &BogieParams, map: &ChannelMap, substeps: usize, rail: Rail) -> (SimDaq, f64) {
    let (plant, i0) = levitated_plant(p, substeps, rail);
    let daq = SimDaq::new(
        plant,
        sensor_chain(p),
        map,
        CurrentCommand::from_params(p),
        Pacing::Lockstep,
    );
    (daq, i0)
}

fn sensor_chain(p: &BogieParams) -> SensorChain {
    SensorChain::new(p, SensorSet::nominal(p), 7)
}

fn run(
    p: &BogieParams,
    map: &ChannelMap,
    substeps: usize,
    feedback: Feedback,
    record: bool,
    rail: Rail,
) -> Run {
    let (mut daq, i0) = levitated_daq(p, map, substeps, rail);
    let period_s = daq.plant().config().period_s;
    let models = SensorModels::nominal(p);
    let ix = map.index;
    let (kp_a_per_m, kd_a_s_per_m, ki_a_per_m_s) = (3000.0, 60.0, 20_000.0);
    // The derivative of the measured gap through a 200 Hz first-order filter.
    let alpha = 1.0 - (-2.0 * std::f64::consts::PI * 200.0 * period_s).exp();
    let rate_hz = 1.0 / period_s;
    let mut last_gap = [p.gap.nominal_m; MAGNETS];
    let mut rate = [0.0; MAGNETS];
    let mut integral = [0.0; MAGNETS];
    let mut scan = InputScan::default();
    let mut out = OutputFrame::default();
    ix.amplifier_enable.drive(&mut out.do_bits, true);
    let ticks = (SIMULATED_S / period_s).round() as usize;
    let mut result = Run {
        gaps_m: Vec::with_capacity(ticks),
        currents_a: Vec::with_capacity(ticks),
        inputs: Vec::with_capacity(ticks),
        frames: Vec::with_capacity(ticks),
        sensed: Vec::with_capacity(ticks),
        wall_s: 0.0,
    };
    let start = Instant::now();
    for _ in 0..ticks {
        daq.read_scan(&mut scan).expect("sim read");
        if record {
            result.sensed.push(*daq.plant().sensed());
        }
        // The gaps first, then the feedback on all six at once (a loop the
        // compiler vectorizes: the benchmark times the plant, not this).
        let gap: [f64; MAGNETS] = match feedback {
            Feedback::Sensors => std::array::from_fn(|i| {
                models.gap[i]
                    .to_si(scan.ai_v[ix.gap[i]])
                    .unwrap_or(last_gap[i])
            }),
            Feedback::TrueGaps => {
                let truth = daq.plant().truth();
                std::array::from_fn(|i| truth.magnets[i].gap_m)
            }
        };
        let mut current = [0.0; MAGNETS];
        for i in 0..MAGNETS {
            rate[i] += alpha * ((gap[i] - last_gap[i]) * rate_hz - rate[i]);
            last_gap[i] = gap[i];
            let error = gap[i] - p.gap.nominal_m;
            integral[i] += error * period_s;
            current[i] =
                i0 + kp_a_per_m * error + kd_a_s_per_m * rate[i] + ki_a_per_m_s * integral[i];
        }
        for i in 0..MAGNETS {
            out.ao_v[ix.current_command[i]] = models.current_command[i].to_volts(current[i]);
        }
        daq.write(&out).expect("sim write");
        if record {
            result.inputs.push(*daq.plant().inputs());
            result.frames.push(out);
            let truth = daq.plant().truth();
            result
                .gaps_m
                .push(std::array::from_fn(|i| truth.magnets[i].gap_m));
            result
                .currents_a
                .push(std::array::from_fn(|i| truth.magnets[i].current_a));
        }
    }
    result.wall_s = start.elapsed().as_secs_f64();
    result
}

/// A replay ended where `recorded` did, so it took the same path and did the same work.
fn assert_took_the_recorded_path(plant: &Plant, recorded: &Run) {
    assert_eq!(
        plant.sensed(),
        recorded.sensed.last().expect("a recorded run")
    );
}

/// Seconds the full plant takes through `SimDaq` (scan, then write), driven
/// by the frames `recorded`'s feedback wrote.
fn full_plant_s(p: &BogieParams, map: &ChannelMap, recorded: &Run, rail: Rail) -> f64 {
    let (mut daq, _) = levitated_daq(p, map, 1, rail);
    let mut scan = InputScan::default();
    let start = Instant::now();
    for frame in &recorded.frames {
        daq.read_scan(&mut scan).expect("sim read");
        daq.write(frame).expect("sim write");
    }
    let wall_s = start.elapsed().as_secs_f64();
    assert_took_the_recorded_path(daq.plant(), recorded);
    wall_s
}

/// Seconds the plant alone takes to replay `recorded`'s inputs (as `SimDaq`
/// steps it: advance, except before the first scan, then the new inputs).
fn plant_alone_s(p: &BogieParams, recorded: &Run, rail: Rail) -> f64 {
    let (mut plant, _) = levitated_plant(p, 1, rail);
    let start = Instant::now();
    for (k, inputs) in recorded.inputs.iter().enumerate() {
        if k > 0 {
            plant.advance();
        }
        plant.set_inputs(inputs);
    }
    let wall_s = start.elapsed().as_secs_f64();
    assert_took_the_recorded_path(&plant, recorded);
    wall_s
}

/// Seconds the sensor chain alone takes to sample what `recorded`'s sensors saw.
fn sensors_alone_s(p: &BogieParams, recorded: &Run) -> f64 {
    let mut sensors = sensor_chain(p);
    let mut checksum = 0.0;
    let start = Instant::now();
    for sensed in &recorded.sensed {
        checksum += sensors.sample(sensed)[0];
    }
    let wall_s = start.elapsed().as_secs_f64();
    assert!(checksum.is_finite());
    wall_s
}

fn best_of_five(mut time_s: impl FnMut() -> f64) -> f64 {
    (0..5).map(|_| time_s()).fold(f64::INFINITY, f64::min)
}

/// The core's clock (GHz) while the benchmark runs, from a chain of
/// dependent 64-bit multiplications (three cycles each on every x86-64 core
/// since 2011; a chain of additions would not do: newer cores fold
/// immediate additions at renaming). This host's clock moves by up to 2x
/// from hour to hour, and the speed with it.
#[cfg(target_arch = "x86_64")]
fn core_clock_ghz() -> Option<f64> {
    const LOOPS: u64 = 10_000_000;
    const CHAIN: u64 = 8;
    let time_s = || {
        let start = Instant::now();
        let (mut x, odd) = (1u64, std::hint::black_box(0x9e37_79b9_7f4a_7c15u64));
        for _ in 0..LOOPS {
            // SAFETY: register arithmetic only.
            unsafe {
                std::arch::asm!(
                    "imul {x}, {m}", "imul {x}, {m}", "imul {x}, {m}", "imul {x}, {m}",
                    "imul {x}, {m}", "imul {x}, {m}", "imul {x}, {m}", "imul {x}, {m}",
                    x = inout(reg) x,
                    m = in(reg) odd,
                    options(pure, nomem, nostack),
                );
            }
        }
        // An odd product is never zero: the chain ran.
        assert_ne!(std::hint::black_box(x), 0);
        start.elapsed().as_secs_f64()
    };
    Some(3.0 * (CHAIN * LOOPS) as f64 / best_of_five(time_s) / 1e9)
}

#[cfg(not(target_arch = "x86_64"))]
fn core_clock_ghz() -> Option<f64> {
    None
}

fn largest_relative_deviation(a: &[[f64; MAGNETS]], b: &[[f64; MAGNETS]]) -> f64 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(u, v)| (u - v).abs() / v.abs().max(1e-12))
        })
        .fold(0.0, f64::max)
}

fn main() {
    let p = BogieParams::odu_bogie().expect("parameter file");
    let map = ChannelMap::lab().expect("channel map");
    // The closed-loop run to replay (also the warm-up), then the best of
    // five of each timing (the least disturbed by the machine).
    let recorded = run(&p, &map, 1, Feedback::Sensors, true, None);
    let best_wall_s = best_of_five(|| full_plant_s(&p, &map, &recorded, None));
    let speed = SIMULATED_S / best_wall_s;
    let closed_loop_s = best_of_five(|| run(&p, &map, 1, Feedback::Sensors, false, None).wall_s);
    let plant_s = best_of_five(|| plant_alone_s(&p, &recorded, None));
    let sensors_s = best_of_five(|| sensors_alone_s(&p, &recorded));
    let scans = SIMULATED_S * p.sensors.sample_rate_hz;
    let coarse = run(&p, &map, 1, Feedback::TrueGaps, true, None);
    let fine = run(&p, &map, 4, Feedback::TrueGaps, true, None);
    let gap_dev = largest_relative_deviation(&coarse.gaps_m, &fine.gaps_m);
    let current_dev = largest_relative_deviation(&coarse.currents_a, &fine.currents_a);
    let held = coarse.gaps_m.last().map_or(0.0, |g| {
        g.iter()
            .map(|z| (z - p.gap.nominal_m).abs())
            .fold(0.0, f64::max)
    });
    println!("plant_speed: full plant (6 magnets, {} flexible modes, sensors, 10 kHz scans, 1 RK4 step per scan)", p.flexible_modes.modes.len());
    println!(
        "  speed: {speed:.0}x real time ({:.3} us per scan)   goal: >= 200x",
        best_wall_s / scans * 1e6
    );
    println!(
        "  (in closed loop, each scan waiting for this bench's feedback on the one before: {:.0}x, {:.3} us per scan)",
        SIMULATED_S / closed_loop_s,
        closed_loop_s / scans * 1e6
    );
    if let Some(ghz) = core_clock_ghz() {
        println!(
            "  core clock {ghz:.2} GHz (a dependent multiply chain): {:.0} cycles per scan; 200x at this clock needs {:.0}",
            best_wall_s / scans * ghz * 1e9,
            ghz * 1e9 / (200.0 * p.sensors.sample_rate_hz)
        );
    }
    println!(
        "  ns per scan: plant {:.0}, sensor chain {:.0}, the rest (SimDaq glue) {:.0}",
        plant_s / scans * 1e9,
        sensors_s / scans * 1e9,
        (best_wall_s - plant_s - sensors_s) / scans * 1e9
    );
    println!("  largest deviation from a 4x finer step over {SIMULATED_S} s: gaps {:.2e} %, currents {:.2e} %   goal: < 0.1 %", 100.0 * gap_dev, 100.0 * current_dev);
    println!(
        "  (largest gap error at the end of the run: {:.1} um)",
        held * 1e6
    );
    println!(
        "  {}",
        if speed >= 200.0 && gap_dev < 1e-3 && current_dev < 1e-3 {
            "goals met"
        } else {
            "GOALS NOT MET"
        }
    );
    println!("plant_speed on the girder (ch. 5) at 30 m/s, side by side with the rigid rail (goal: >= 0.5 of its speed)");
    println!("  (each rail's replay timed in turn, five rounds, the best of each: the host's speed changes alike for all)");
    println!(
        "  {:<52} {:>8} {:>9} {:>6}",
        "rail", "full us", "plant ns", "speed"
    );
    let rails: [(&str, Rail); 3] = [
        ("rigid", None),
        ("girder, heave modes (Sec. 5.8)", Some(girder_track(false))),
        (
            "girder, all: roll, lateral, joints, ISO 8608, wind",
            Some(girder_track(true)),
        ),
    ];
    let recorded: Vec<Run> = rails
        .iter()
        .map(|(_, rail)| run(&p, &map, 1, Feedback::Sensors, true, *rail))
        .collect();
    let (mut full, mut alone) = ([f64::INFINITY; 3], [f64::INFINITY; 3]);
    for _ in 0..5 {
        for (k, (_, rail)) in rails.iter().enumerate() {
            full[k] = full[k].min(full_plant_s(&p, &map, &recorded[k], *rail));
            alone[k] = alone[k].min(plant_alone_s(&p, &recorded[k], *rail));
        }
    }
    for (k, (name, _)) in rails.iter().enumerate() {
        let ratio = full[0] / full[k];
        println!(
            "  {:<52} {:>8.3} {:>9.0} {:>6.2}",
            name,
            full[k] / scans * 1e6,
            alone[k] / scans * 1e9,
            ratio
        );
    }
    // The goal is the chapter 5 girder's; the options of Sec. 6.2 and the
    // profiles are printed beside it.
    println!(
        "  {}",
        if full[0] / full[1] >= 0.5 {
            "girder goal met (heave modes, Sec. 5.8)"
        } else {
            "GIRDER GOAL NOT MET (heave modes, Sec. 5.8)"
        }
    );
}
