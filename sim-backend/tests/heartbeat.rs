//! The simulated amplifiers' heartbeat watchdog (SAFETY.md): they stay
//! enabled while the heartbeat output toggles, disable themselves when it
//! has not toggled for longer than the watchdog time (also across a loop
//! stall, with no write at all), and re-arm only with the enable line low.

use maglev_calibration::BogieParams;
use maglev_drivers::{ChannelMap, CurrentCommand, Daq, InputScan, OutputFrame, SensorModels};
use maglev_sim::{
    BogieModel, Disturbances, Drive, FaultSchedule, InitialState, InjectedFault, Pacing, Plant,
    PlantConfig, SensorChain, SensorSet, SimDaq, StaggerLayout, MAGNETS,
};

const WATCHDOG_S: f64 = 0.005;

fn sim() -> (SimDaq, ChannelMap, SensorModels) {
    let p = BogieParams::odu_bogie().expect("parameter file");
    let map = ChannelMap::lab().expect("channel map");
    let plant = Plant::new(
        BogieModel::new(&p, StaggerLayout::Centred).unwrap(),
        PlantConfig {
            drive: Drive::Amplifier,
            substeps: 1,
            period_s: 1.0 / p.sensors.sample_rate_hz,
            initial: InitialState::Resting,
            disturbances: Disturbances::default(),
        },
    );
    let mut daq = SimDaq::new(
        plant,
        SensorChain::new(&p, SensorSet::nominal(&p), 1),
        &map,
        CurrentCommand::from_params(&p),
        Pacing::Lockstep,
    );
    daq.set_heartbeat_watchdog(Some(WATCHDOG_S));
    (daq, map, SensorModels::nominal(&p))
}

/// `ticks` scans with enable high and 5 A commanded; the heartbeat toggles
/// while `toggling`.
fn drive(daq: &mut SimDaq, map: &ChannelMap, models: &SensorModels, ticks: usize, toggling: bool) {
    let mut scan = InputScan::default();
    for k in 0..ticks {
        daq.read_scan(&mut scan).unwrap();
        let mut out = OutputFrame::default();
        map.index.amplifier_enable.drive(&mut out.do_bits, true);
        map.index
            .heartbeat
            .drive(&mut out.do_bits, toggling && k % 2 == 0);
        for i in 0..MAGNETS {
            out.ao_v[map.index.current_command[i]] = models.current_command[i].to_volts(5.0);
        }
        daq.write(&out).unwrap();
    }
}

#[test]
fn a_toggling_heartbeat_keeps_the_amplifiers_enabled() {
    let (mut daq, map, models) = sim();
    drive(&mut daq, &map, &models, 2000, true);
    assert!(!daq.watchdog_tripped());
    assert!(daq.plant().truth().magnets[0].current_a > 4.5);
}

#[test]
fn a_still_heartbeat_disables_the_amplifiers_within_the_watchdog_time() {
    let (mut daq, map, models) = sim();
    drive(&mut daq, &map, &models, 1000, true);
    let stopped_s = daq.plant().time_s();
    drive(&mut daq, &map, &models, 200, false);
    let tripped = daq.safety_log().watchdog_tripped_s.expect("tripped");
    let after = tripped - stopped_s;
    println!(
        "watchdog tripped {:.2} ms after the last toggle",
        after * 1e3
    );
    assert!(
        after > WATCHDOG_S - 2e-4 && after <= WATCHDOG_S + 2e-4,
        "{after}"
    );
    drive(&mut daq, &map, &models, 500, false);
    assert!(daq
        .plant()
        .truth()
        .magnets
        .iter()
        .all(|m| m.current_a == 0.0));
    // Toggling again does not re-enable them: only a low enable re-arms.
    drive(&mut daq, &map, &models, 100, true);
    assert!(daq.watchdog_tripped());
    let mut scan = InputScan::default();
    daq.read_scan(&mut scan).unwrap();
    daq.write(&OutputFrame::default()).unwrap();
    assert!(!daq.watchdog_tripped());
}

#[test]
fn a_loop_stall_trips_the_watchdog_without_any_write() {
    let (mut daq, map, models) = sim();
    daq.set_fault_schedule(FaultSchedule::one(
        0.1,
        InjectedFault::LoopStall { duration_s: 0.02 },
    ));
    drive(&mut daq, &map, &models, 1500, true);
    let s = daq.safety_log();
    let t = s.watchdog_tripped_s.expect("tripped during the stall");
    assert!(t > 0.1 && t < 0.1 + WATCHDOG_S + 3e-4, "{t}");
}
