//! `SimDaq`: the simulated bogie behind the [`Daq`] trait, with the same
//! channel map, volts and digital lines as the lab's boards.
//!
//! Each `read_scan` after the first advances the plant by exactly one control
//! period under the outputs last written (zero-order hold), then samples the
//! sensors. In lockstep mode that is all: a run is as fast as the machine and
//! bit-for-bit repeatable for a seed. In paced mode `read_scan` also waits
//! until the scan's wall-clock time, so the plant runs in real time.

use std::time::{Duration, Instant};

use maglev_drivers::{
    ChannelMap, CurrentCommand, Daq, DaqError, InputScan, OutputFrame, SignalIndex,
};

use crate::model::MAGNETS;
use crate::plant::{Plant, PlantInputs};
use crate::sensors::SensorChain;

/// How the simulated DAQ relates to wall-clock time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// As fast as possible: one scan, one control period of plant time.
    Lockstep,
    /// Each scan waits for its wall-clock time.
    RealTime,
}

/// The operator-side digital inputs of the simulated bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BenchInputs {
    pub estop_pressed: bool,
    pub amplifier_fault: bool,
}

pub struct SimDaq {
    plant: Plant,
    sensors: SensorChain,
    index: SignalIndex,
    command: [CurrentCommand; MAGNETS],
    bench: BenchInputs,
    pacing: Pacing,
    started: Option<Instant>,
    scans: u64,
}

impl SimDaq {
    pub fn new(
        plant: Plant,
        sensors: SensorChain,
        map: &ChannelMap,
        command: CurrentCommand,
        pacing: Pacing,
    ) -> Self {
        Self {
            plant,
            sensors,
            index: map.index,
            command: [command; MAGNETS],
            bench: BenchInputs::default(),
            pacing,
            started: None,
            scans: 0,
        }
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Presses or releases the simulated e-stop, raises or clears the amplifier fault.
    pub fn set_bench_inputs(&mut self, bench: BenchInputs) {
        self.bench = bench;
    }

    /// Scans read so far.
    pub fn scans(&self) -> u64 {
        self.scans
    }

    fn wait_for_scan_time(&mut self) {
        let started = *self.started.get_or_insert_with(Instant::now);
        let due =
            started + Duration::from_secs_f64(self.scans as f64 * self.plant.config().period_s);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

impl Daq for SimDaq {
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError> {
        if self.scans > 0 {
            self.plant.advance();
        }
        if self.pacing == Pacing::RealTime {
            self.wait_for_scan_time();
        }
        self.scans += 1;
        let volts = self.sensors.sample(self.plant.truth());
        SensorChain::place(&volts, &self.index, scan);
        let mut di = 0;
        self.index.estop.drive(&mut di, self.bench.estop_pressed);
        self.index
            .amplifier_fault
            .drive(&mut di, self.bench.amplifier_fault);
        scan.di = di;
        Ok(())
    }

    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError> {
        let enabled =
            self.index.amplifier_enable.is_asserted(out.do_bits) && !self.bench.estop_pressed;
        let mut inputs = PlantInputs::default();
        for i in 0..MAGNETS {
            let volts = out.ao_v[self.index.current_command[i]];
            // The amplifier's command input is clipped like the DAQ output.
            inputs.current_command_a[i] = self.command[i].to_amps(volts.clamp(-10.0, 10.0));
            inputs.amplifier_enabled[i] = enabled;
        }
        self.plant.set_inputs(&inputs);
        Ok(())
    }
}
