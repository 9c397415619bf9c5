//! Fault injection for the simulated bench (issue 5): a schedule of faults,
//! each at a plant time, that [`crate::SimDaq`] applies to the sensors, the
//! amplifiers, the coils, the digital inputs and the DAQ itself. Read from a
//! TOML file (`FaultSchedule::load`) or built in code by a test harness.
//!
//! ```toml
//! [[faults]]
//! at_s = 4.0                 # plant time from the run's start (s)
//! kind = "sensor_stuck"      # see InjectedFault
//! sensor = "gap"             # gap | lateral | hall | accel | monitor
//! index = 3                  # 1-based magnet (or laser) number
//! ```

use std::path::Path;

use maglev_calibration::{read_toml, FileError};
use serde::{Deserialize, Serialize};

use crate::model::MAGNETS;
use crate::sensors::CHANNELS;

/// A kind of analog sensor of the bogie.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorKind {
    Gap,
    Lateral,
    Hall,
    Accel,
    Monitor,
}

/// One fault and what it does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum InjectedFault {
    /// The sensor's wire opens: its channel reads the ADC's low rail (-10 V).
    SensorOpen { sensor: SensorKind, index: usize },
    /// The sensor's output freezes at its present value (quantized volts).
    SensorStuck { sensor: SensorKind, index: usize },
    /// The sensor's output drifts at `v_per_s` from the fault's time on.
    SensorDrift {
        sensor: SensorKind,
        index: usize,
        v_per_s: f64,
    },
    /// Extra white noise of `rms_v` on the channel for `duration_s`.
    NoiseBurst {
        sensor: SensorKind,
        index: usize,
        rms_v: f64,
        duration_s: f64,
    },
    /// The magnet's amplifier dies: no output, its coil freewheels to zero.
    AmplifierDead { magnet: usize },
    /// The magnet's coil opens: its current is zero at once.
    CoilOpen { magnet: usize },
    /// Every `read_scan` fails for `duration_s` (the plant runs on).
    DaqTimeout { duration_s: f64 },
    /// The daemon stalls: one `read_scan` returns only after the plant has
    /// run `duration_s` under the last outputs, with no write in between
    /// (and, with `SimDaq::set_wall_clock_stalls`, after as much wall-clock
    /// time, so that a paced loop wakes that late).
    LoopStall { duration_s: f64 },
    /// The hardware e-stop is pressed (and stays pressed).
    EstopPress,
    /// The amplifiers' fault line is raised (and stays raised).
    AmplifierFaultInput,
}

impl InjectedFault {
    /// The analog channel (in `SensorChain::sample`'s order) a sensor fault acts on.
    pub fn channel(&self) -> Option<usize> {
        let (sensor, index) = match *self {
            Self::SensorOpen { sensor, index }
            | Self::SensorStuck { sensor, index }
            | Self::SensorDrift { sensor, index, .. }
            | Self::NoiseBurst { sensor, index, .. } => (sensor, index),
            _ => return None,
        };
        Some(crate::sensors::channel_of(sensor, index.saturating_sub(1)))
    }
}

/// A fault at a plant time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScheduledFault {
    pub at_s: f64,
    #[serde(flatten)]
    pub fault: InjectedFault,
}

/// The schedule, in time order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSchedule {
    #[serde(default)]
    pub faults: Vec<ScheduledFault>,
}

impl FaultSchedule {
    pub fn new(mut faults: Vec<ScheduledFault>) -> Self {
        faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        Self { faults }
    }

    /// One fault at `at_s`.
    pub fn one(at_s: f64, fault: InjectedFault) -> Self {
        Self::new(vec![ScheduledFault { at_s, fault }])
    }

    /// Reads and checks a schedule file: times finite and not negative,
    /// magnet and sensor numbers in range, durations above zero.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let s = Self::new(read_toml::<FaultSchedule>(path)?.value.faults);
        for (k, f) in s.faults.iter().enumerate() {
            let field = |x: &str| format!("faults[{k}].{x}");
            let bad = |x: &str, v: String, why: &str| Err(FileError::new(path, field(x), v, why));
            if !(f.at_s.is_finite() && f.at_s >= 0.0) {
                return bad(
                    "at_s",
                    f.at_s.to_string(),
                    "must be a time from the run's start",
                );
            }
            match f.fault {
                InjectedFault::SensorOpen { sensor, index }
                | InjectedFault::SensorStuck { sensor, index }
                | InjectedFault::SensorDrift { sensor, index, .. }
                | InjectedFault::NoiseBurst { sensor, index, .. } => {
                    let n = if sensor == SensorKind::Lateral {
                        2
                    } else {
                        MAGNETS
                    };
                    if !(1..=n).contains(&index) {
                        return bad("index", index.to_string(), "must be a sensor number from 1");
                    }
                }
                InjectedFault::AmplifierDead { magnet } | InjectedFault::CoilOpen { magnet } => {
                    if !(1..=MAGNETS).contains(&magnet) {
                        return bad("magnet", magnet.to_string(), "must be a magnet, 1..6");
                    }
                }
                InjectedFault::DaqTimeout { duration_s }
                | InjectedFault::LoopStall { duration_s }
                    if !(duration_s.is_finite() && duration_s > 0.0) =>
                {
                    return bad("duration_s", duration_s.to_string(), "must be above zero");
                }
                _ => {}
            }
        }
        Ok(s)
    }
}

/// What the injected faults do now, kept by `SimDaq`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FaultState {
    pub open: [bool; CHANNELS],
    pub stuck: [Option<f64>; CHANNELS],
    /// (start time, volts per second)
    pub drift: [Option<(f64, f64)>; CHANNELS],
    /// (end time, rms volts)
    pub noise: [Option<(f64, f64)>; CHANNELS],
    pub amplifier_dead: [bool; MAGNETS],
    pub coil_open: [bool; MAGNETS],
    pub daq_timeout_until_s: f64,
    pub estop: bool,
    pub amplifier_fault: bool,
}

impl Default for FaultState {
    fn default() -> Self {
        Self {
            open: [false; CHANNELS],
            stuck: [None; CHANNELS],
            drift: [None; CHANNELS],
            noise: [None; CHANNELS],
            amplifier_dead: [false; MAGNETS],
            coil_open: [false; MAGNETS],
            daq_timeout_until_s: f64::NEG_INFINITY,
            estop: false,
            amplifier_fault: false,
        }
    }
}

/// What the simulated bench saw of the safety chain: when the amplifiers'
/// heartbeat watchdog tripped, when each injected fault took effect, and
/// each magnet's landing on its skid (the speed it touched down at).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLog {
    /// Plant time of the first heartbeat-watchdog trip.
    pub watchdog_tripped_s: Option<f64>,
    /// Plant time the first scheduled fault took effect.
    pub first_fault_s: Option<f64>,
    /// Per magnet: the fastest skid touchdown (m/s, gap opening rate at contact).
    pub touchdown_speed_m_s: [f64; MAGNETS],
    /// Per magnet: the last time it touched down on its skid.
    pub touchdown_s: [Option<f64>; MAGNETS],
    /// Per magnet: the true gap after the last control period.
    pub final_gap_m: [f64; MAGNETS],
    /// Per magnet: the smallest true gap it reached (its closest approach
    /// to the rail).
    pub min_gap_m: [f64; MAGNETS],
    /// Per magnet: the true coil current after the last control period.
    pub final_current_a: [f64; MAGNETS],
}

impl Default for SafetyLog {
    fn default() -> Self {
        Self {
            watchdog_tripped_s: None,
            first_fault_s: None,
            touchdown_speed_m_s: [0.0; MAGNETS],
            touchdown_s: [None; MAGNETS],
            final_gap_m: [0.0; MAGNETS],
            min_gap_m: [f64::INFINITY; MAGNETS],
            final_current_a: [0.0; MAGNETS],
        }
    }
}

impl SafetyLog {
    /// The fastest touchdown of any magnet.
    pub fn max_touchdown_speed_m_s(&self) -> f64 {
        self.touchdown_speed_m_s.iter().fold(0.0, |a, &b| a.max(b))
    }

    /// The smallest true gap any magnet reached.
    pub fn min_gap_m(&self) -> f64 {
        self.min_gap_m.iter().fold(f64::INFINITY, |a, &b| a.min(b))
    }
}
