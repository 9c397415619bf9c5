//! The closed loop as the daemon will run it: SimDaq (volts, noise,
//! quantization, anti-alias filter) -> drivers' SensorModels (volts -> SI)
//! -> controller -> current command volts -> SimDaq.

use std::f64::consts::PI;

use maglev_calibration::BogieParams;
use maglev_controllers::{
    build_controller, gain_file_path, Controller, GainFile, Measurements, Setpoints, MAGNETS,
};
use maglev_drivers::{
    ChannelMap, CurrentCommand, Daq, InputScan, OutputFrame, SensorModels, SignalIndex,
};
use maglev_sim::{
    BogieModel, Disturbances, Drive, InitialState, Plant, PlantConfig, SensorChain, SensorSet,
    SimDaq, StaggerLayout, Truth,
};

pub struct Rig {
    pub params: BogieParams,
    pub controller: Box<dyn Controller>,
    daq: SimDaq,
    models: SensorModels,
    index: SignalIndex,
    scan: InputScan,
    pub time_s: f64,
    started: bool,
}

pub fn params() -> BogieParams {
    BogieParams::odu_bogie().expect("shipped parameters")
}

impl Rig {
    pub fn new(config: &str, disturbances: Disturbances, seed: u64) -> Self {
        let params = params();
        let path = gain_file_path(config);
        let gains = GainFile::load(&path, &params)
            .expect("shipped gain file")
            .value;
        let controller = build_controller(&params, &gains, &path).expect("controller");
        let stagger = if gains.stagger {
            StaggerLayout::Staggered
        } else {
            StaggerLayout::Centred
        };
        let model = BogieModel::new(&params, stagger).expect("model");
        let plant = Plant::new(
            model,
            PlantConfig {
                drive: Drive::Amplifier,
                substeps: 1,
                period_s: 1.0 / params.sensors.sample_rate_hz,
                initial: InitialState::Resting,
                disturbances,
            },
        );
        let sensors = SensorChain::new(&params, SensorSet::nominal(&params), seed);
        let map = ChannelMap::lab().expect("channel map");
        let daq = SimDaq::new(
            plant,
            sensors,
            &map,
            CurrentCommand::from_params(&params),
            maglev_sim::Pacing::Lockstep,
        );
        Self {
            models: SensorModels::nominal(&params),
            index: map.index,
            params,
            controller,
            daq,
            scan: InputScan::default(),
            time_s: 0.0,
            started: false,
        }
    }

    fn measure(&mut self) -> Measurements {
        self.daq.read_scan(&mut self.scan).expect("scan");
        let v = &self.scan.ai_v;
        let ix = &self.index;
        let mut m = Measurements::at([0.0; MAGNETS], [0.0; MAGNETS]);
        for i in 0..MAGNETS {
            let gap = self.models.gap[i].to_si(v[ix.gap[i]]);
            let hall = self.models.hall[i].to_si(v[ix.hall[i]]);
            m.gap_valid[i] = gap.is_ok();
            m.flux_valid[i] = hall.is_ok();
            m.gap_m[i] = gap.unwrap_or(f64::NAN);
            m.flux_density_t[i] = hall.unwrap_or(f64::NAN);
            m.accel_m_s2[i] = self.models.accel[i].to_si(v[ix.accel[i]]).unwrap_or(0.0);
            m.current_a[i] = self.models.current_monitor[i]
                .to_si(v[ix.current_monitor[i]])
                .unwrap_or(0.0);
        }
        for l in 0..2 {
            let y = self.models.lateral[l].to_si(v[ix.lateral[l]]);
            m.lateral_valid[l] = y.is_ok();
            m.lateral_m[l] = y.unwrap_or(f64::NAN);
        }
        m
    }

    /// One control period with the given setpoints.
    pub fn tick(&mut self, sp: &Setpoints) {
        let m = self.measure();
        if !self.started {
            self.controller.reset(&m, sp);
            self.started = true;
        }
        let cmd = self.controller.step(&m, sp);
        let mut out = OutputFrame::default();
        for i in 0..MAGNETS {
            out.ao_v[self.index.current_command[i]] =
                self.models.current_command[i].to_volts(cmd.current_command_a[i]);
        }
        self.index.amplifier_enable.drive(&mut out.do_bits, true);
        self.daq.write(&out).expect("write");
        self.time_s += 1.0 / self.params.sensors.sample_rate_hz;
    }

    pub fn truth(&self) -> &Truth {
        self.daq.plant().truth()
    }

    pub fn rail_contacts(&self) -> u32 {
        self.daq.plant().contacts().rail_contacts.iter().sum()
    }

    pub fn first_rail_contact_s(&self) -> Option<f64> {
        self.daq.plant().contacts().first_rail_contact_s
    }

    pub fn active(&self) -> [bool; MAGNETS] {
        self.controller.active()
    }
}

/// The gap profile of a run: rest at 19 mm until `lift_s`, a cosine ramp
/// to 10 mm over `ramp_s`, hold until `land_s`, a cosine ramp back to 19 mm.
#[derive(Debug, Clone, Copy)]
pub struct Profile {
    pub rest_gap_m: f64,
    pub hold_gap_m: f64,
    pub lift_s: f64,
    pub ramp_s: f64,
    pub land_s: f64,
}

impl Profile {
    pub fn standard(p: &BogieParams, land_s: f64) -> Self {
        Self {
            rest_gap_m: p.gap.resting_m,
            hold_gap_m: p.gap.nominal_m,
            lift_s: 0.3,
            ramp_s: 2.0,
            land_s,
        }
    }

    pub fn gap_m(&self, t: f64) -> f64 {
        let blend = |tau: f64| 0.5 * (1.0 - (PI * (tau / self.ramp_s).clamp(0.0, 1.0)).cos());
        let (a, b) = (self.rest_gap_m, self.hold_gap_m);
        if t < self.land_s {
            a + (b - a) * blend(t - self.lift_s)
        } else {
            b + (a - b) * blend(t - self.land_s)
        }
    }

    pub fn setpoints(&self, t: f64) -> Setpoints {
        Setpoints::common_gap(self.gap_m(t))
    }
}
