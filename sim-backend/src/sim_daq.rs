//! `SimDaq`: the simulated bogie behind the [`Daq`] trait, with the same
//! channel map, volts and digital lines as the lab's boards.
//!
//! Each `read_scan` after the first advances the plant by exactly one control
//! period under the outputs last written (zero-order hold), then samples the
//! sensors. In lockstep mode that is all: a run is as fast as the machine and
//! bit-for-bit repeatable for a seed. In paced mode `read_scan` also waits
//! until the scan's wall-clock time, so the plant runs in real time.
//!
//! The simulated amplifiers carry the lab's heartbeat watchdog (off unless
//! [`SimDaq::set_heartbeat_watchdog`]): when the heartbeat output has not
//! toggled for longer than its time they disable themselves, whatever the
//! enable line says, and stay disabled until the enable line goes low. A
//! [`FaultSchedule`] injects sensor, amplifier, coil, DAQ and loop faults.

use std::time::{Duration, Instant};

use maglev_drivers::{
    ChannelMap, CurrentCommand, Daq, DaqError, InputScan, OutputFrame, SignalIndex,
};

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use maglev_calibration::BogieParams;

use crate::disturbance::Disturbances;
use crate::faults::{FaultSchedule, FaultState, InjectedFault, SafetyLog};
use crate::model::{BogieModel, ModelError, StaggerLayout, MAGNETS};
use crate::plant::{Drive, InitialState, Plant, PlantConfig, PlantInputs};
use crate::sensors::{SensorChain, SensorSet, CHANNELS};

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

/// What a simulated bench at rest on its skids is made of: the daemon's
/// `sim` backend and `maglev-sim serve` both build theirs from it.
#[derive(Debug, Clone)]
pub struct RestingBench<'a> {
    pub params: &'a BogieParams,
    pub map: &'a ChannelMap,
    pub stagger: StaggerLayout,
    pub disturbances: Disturbances,
    pub sensors: SensorSet,
    pub noise_seed: u64,
    pub period_s: f64,
    /// The amplifiers' heartbeat watchdog (s).
    pub heartbeat_watchdog_s: f64,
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
    /// The last outputs written, as the plant takes them (before the watchdog).
    written: PlantInputs,
    enable_line: bool,
    watchdog_s: Option<f64>,
    heartbeat_level: bool,
    last_toggle_s: f64,
    watchdog_tripped: bool,
    schedule: FaultSchedule,
    next_fault: usize,
    faults: FaultState,
    fault_rng: Pcg64Mcg,
    safety: SafetyLog,
    on_skid: [bool; MAGNETS],
    /// An injected loop stall also sleeps its duration (paced runs).
    wall_clock_stalls: bool,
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
            written: PlantInputs::default(),
            enable_line: false,
            watchdog_s: None,
            heartbeat_level: false,
            last_toggle_s: 0.0,
            watchdog_tripped: false,
            schedule: FaultSchedule::default(),
            next_fault: 0,
            faults: FaultState::default(),
            fault_rng: Pcg64Mcg::seed_from_u64(0x5afe),
            safety: SafetyLog::default(),
            on_skid: [true; MAGNETS],
            wall_clock_stalls: false,
        }
    }

    /// The bogie at rest on its skids, its coils behind the amplifiers
    /// (one RK4 step a control period), in lockstep, with the heartbeat
    /// watchdog armed and no faults scheduled.
    pub fn resting(b: RestingBench) -> Result<Self, ModelError> {
        let plant = Plant::new(
            BogieModel::new(b.params, b.stagger)?,
            PlantConfig {
                drive: Drive::Amplifier,
                substeps: 1,
                period_s: b.period_s,
                initial: InitialState::Resting,
                disturbances: b.disturbances,
            },
        );
        let sensors = SensorChain::new(b.params, b.sensors, b.noise_seed);
        let mut daq = Self::new(
            plant,
            sensors,
            b.map,
            CurrentCommand::from_params(b.params),
            Pacing::Lockstep,
        );
        daq.set_heartbeat_watchdog(Some(b.heartbeat_watchdog_s));
        Ok(daq)
    }

    /// Arms the amplifiers' heartbeat watchdog: they disable themselves when
    /// the heartbeat line has not toggled for longer than `watchdog_s`
    /// (`None`: no watchdog, the default).
    pub fn set_heartbeat_watchdog(&mut self, watchdog_s: Option<f64>) {
        self.watchdog_s = watchdog_s;
        self.last_toggle_s = self.plant.time_s();
    }

    /// Whether an injected [`InjectedFault::LoopStall`] also holds the
    /// calling thread for its duration (default: no). A paced loop then
    /// wakes that late, as it would after a real stall; in lockstep the
    /// stall is plant time only and the loop cannot see it.
    pub fn set_wall_clock_stalls(&mut self, on: bool) {
        self.wall_clock_stalls = on;
    }

    /// The faults to inject, at plant times.
    pub fn set_fault_schedule(&mut self, schedule: FaultSchedule) {
        self.schedule = FaultSchedule::new(schedule.faults);
        self.next_fault = 0;
    }

    /// What the bench saw: watchdog trip, fault times, skid touchdowns.
    pub fn safety_log(&self) -> &SafetyLog {
        &self.safety
    }

    /// Whether the heartbeat watchdog holds the amplifiers disabled now.
    pub fn watchdog_tripped(&self) -> bool {
        self.watchdog_tripped
    }

    /// The plant time the watchdog measures from: the heartbeat's last
    /// toggle (or the last write with the enable line low).
    pub fn heartbeat_last_toggle_s(&self) -> f64 {
        self.last_toggle_s
    }

    /// Per magnet: whether its amplifier conducts now (enable line, e-stop,
    /// watchdog and dead amplifiers taken into account).
    pub fn amplifiers_enabled(&self) -> [bool; MAGNETS] {
        self.plant_inputs().amplifier_enabled
    }

    /// The plant inputs after the amplifiers' own logic: e-stop, watchdog, dead amplifiers.
    fn plant_inputs(&self) -> PlantInputs {
        let mut inputs = self.written;
        let cut = self.estop_pressed() || self.watchdog_tripped || !self.enable_line;
        for i in 0..MAGNETS {
            inputs.amplifier_enabled[i] = !cut && !self.faults.amplifier_dead[i];
        }
        inputs
    }

    fn estop_pressed(&self) -> bool {
        self.bench.estop_pressed || self.faults.estop
    }

    /// Applies the scheduled faults due by the plant's present time.
    fn apply_due_faults(&mut self) {
        let now = self.plant.time_s();
        while let Some(f) = self.schedule.faults.get(self.next_fault).copied() {
            if f.at_s > now + 1e-12 {
                break;
            }
            self.next_fault += 1;
            self.safety.first_fault_s.get_or_insert(now);
            let ch = f.fault.channel();
            match f.fault {
                InjectedFault::SensorOpen { .. } => self.faults.open[ch.unwrap_or(0)] = true,
                InjectedFault::SensorStuck { .. } => {
                    // Frozen at the next sample's value (set in read_scan).
                    self.faults.stuck[ch.unwrap_or(0)] = Some(f64::NAN);
                }
                InjectedFault::SensorDrift { v_per_s, .. } => {
                    self.faults.drift[ch.unwrap_or(0)] = Some((now, v_per_s))
                }
                InjectedFault::NoiseBurst {
                    rms_v, duration_s, ..
                } => self.faults.noise[ch.unwrap_or(0)] = Some((now + duration_s, rms_v)),
                InjectedFault::AmplifierDead { magnet } => {
                    self.faults.amplifier_dead[magnet - 1] = true
                }
                InjectedFault::CoilOpen { magnet } => {
                    self.faults.coil_open[magnet - 1] = true;
                    self.plant.set_coil_open(magnet - 1, true);
                }
                InjectedFault::DaqTimeout { duration_s } => {
                    self.faults.daq_timeout_until_s = now + duration_s
                }
                InjectedFault::LoopStall { duration_s } => {
                    let periods = (duration_s / self.plant.config().period_s).round() as u64;
                    for _ in 0..periods {
                        self.step_plant();
                    }
                    if self.wall_clock_stalls {
                        std::thread::sleep(Duration::from_secs_f64(duration_s));
                    }
                }
                InjectedFault::EstopPress => self.faults.estop = true,
                InjectedFault::AmplifierFaultInput => self.faults.amplifier_fault = true,
            }
            let inputs = self.plant_inputs();
            self.plant.set_inputs(&inputs);
        }
    }

    /// One control period of the plant, with the watchdog and the skid log.
    fn step_plant(&mut self) {
        self.plant.advance();
        let now = self.plant.time_s();
        if let Some(w) = self.watchdog_s {
            if !self.watchdog_tripped && self.enable_line && now - self.last_toggle_s > w + 1e-12 {
                self.watchdog_tripped = true;
                self.safety.watchdog_tripped_s.get_or_insert(now);
                let inputs = self.plant_inputs();
                self.plant.set_inputs(&inputs);
            }
        }
        let (s, model) = (self.plant.sensed(), self.plant.model());
        for i in 0..MAGNETS {
            let on_skid = model.on_skid(s.gap_m[i]);
            if on_skid && !self.on_skid[i] {
                let v = s.gap_rate_m_s[i].abs();
                self.safety.touchdown_speed_m_s[i] = self.safety.touchdown_speed_m_s[i].max(v);
                self.safety.touchdown_s[i] = Some(now);
            }
            self.on_skid[i] = on_skid;
            self.safety.final_gap_m[i] = s.gap_m[i];
            self.safety.min_gap_m[i] = self.safety.min_gap_m[i].min(s.gap_m[i]);
            self.safety.final_current_a[i] = s.current_a[i];
        }
    }

    /// Lets the plant run on for `duration_s` with the amplifiers'
    /// outputs off (zero commands, enable low), as the bench does after the
    /// daemon has stopped: the bogie settles where physics puts it.
    pub fn coast(&mut self, duration_s: f64) {
        self.written = PlantInputs::default();
        self.enable_line = false;
        let inputs = self.plant_inputs();
        self.plant.set_inputs(&inputs);
        let periods = (duration_s / self.plant.config().period_s).round() as u64;
        for _ in 0..periods {
            self.step_plant();
        }
    }

    /// The injected sensor faults on one scan's volts (channel order).
    fn corrupt(&mut self, volts: &mut [f64; CHANNELS]) {
        let now = self.plant.time_s();
        for c in 0..CHANNELS {
            if let Some((t0, rate)) = self.faults.drift[c] {
                volts[c] = (volts[c] + rate * (now - t0)).clamp(-10.0, 10.0);
            }
            if let Some((until, rms)) = self.faults.noise[c] {
                if now < until {
                    let n: f64 = StandardNormal.sample(&mut self.fault_rng);
                    volts[c] = (volts[c] + rms * n).clamp(-10.0, 10.0);
                }
            }
            if let Some(v) = self.faults.stuck[c] {
                if v.is_nan() {
                    self.faults.stuck[c] = Some(volts[c]);
                } else {
                    volts[c] = v;
                }
            }
            if self.faults.open[c] {
                volts[c] = -10.0;
            }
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
            self.step_plant();
        }
        self.apply_due_faults();
        if self.pacing == Pacing::RealTime {
            self.wait_for_scan_time();
        }
        self.scans += 1;
        let mut volts = self.sensors.sample(self.plant.sensed());
        if self.next_fault > 0 {
            self.corrupt(&mut volts);
        }
        SensorChain::place(&volts, &self.index, scan);
        let mut di = 0;
        self.index.estop.drive(&mut di, self.estop_pressed());
        self.index.amplifier_fault.drive(
            &mut di,
            self.bench.amplifier_fault || self.faults.amplifier_fault,
        );
        scan.di = di;
        if self.plant.time_s() < self.faults.daq_timeout_until_s {
            return Err(DaqError::Timeout { timeout_us: 100 });
        }
        Ok(())
    }

    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError> {
        self.enable_line = self.index.amplifier_enable.is_asserted(out.do_bits);
        let heartbeat = self.index.heartbeat.is_asserted(out.do_bits);
        if heartbeat != self.heartbeat_level {
            self.heartbeat_level = heartbeat;
            self.last_toggle_s = self.plant.time_s();
        }
        if !self.enable_line {
            // The watchdog re-arms only with the enable line low.
            self.watchdog_tripped = false;
            self.last_toggle_s = self.plant.time_s();
        }
        for i in 0..MAGNETS {
            let volts = out.ao_v[self.index.current_command[i]];
            // The amplifier's command input is clipped like the DAQ output.
            self.written.current_command_a[i] = self.command[i].to_amps(volts.clamp(-10.0, 10.0));
        }
        let inputs = self.plant_inputs();
        self.plant.set_inputs(&inputs);
        Ok(())
    }
}
