//! The interlocks' hooks (issue 5 fills them in): one ordered reaction
//! enum, the highest active reaction wins and is latched, and the first
//! fault that tripped is latched (PX4's failsafe framework, LinuxCNC's
//! estop_latch). What exists now: the gap limits `min_safe_m` / `max_safe_m`
//! of the parameter file, invalid sensor readings, e-stop, amplifier fault,
//! DAQ errors and overruns, each with its reaction.

/// What the loop does about the faults in force, in order of precedence:
/// the highest wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[repr(u8)]
pub enum Reaction {
    #[default]
    None = 0,
    /// Logged, the run goes on.
    Warn = 1,
    /// Controlled landing on the present magnets, then disarm.
    Land = 2,
    /// Currents to zero, amplifiers disabled at once: the bogie drops onto its skids.
    SafeOff = 3,
}

impl Reaction {
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Warn => "warn",
            Self::Land => "land",
            Self::SafeOff => "safe_off",
        }
    }
}

/// One fault condition the loop checks every tick. The discriminant is its
/// bit in `Sample::active_faults`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum Fault {
    #[default]
    None = 0,
    /// An active magnet's gap below the parameter file's `gap.min_safe_m`.
    GapBelowMinSafe = 1,
    /// An active magnet's gap above `gap.max_safe_m`.
    GapAboveMaxSafe = 2,
    /// A gap or Hall reading of an active magnet, or a laser, out of its band.
    SensorInvalid = 3,
    /// An accelerometer or current monitor reading out of its band.
    MonitorInvalid = 4,
    EStop = 5,
    AmplifierFault = 6,
    DaqError = 7,
    /// A tick finished after the next tick's deadline.
    Overrun = 8,
    /// More consecutive overruns than the config allows.
    OverrunsRepeated = 9,
    /// A stage's exit condition failed or timed out.
    StageFailed = 10,
    /// The operator (command ring, signal, `--abort-after`) asked to abort.
    OperatorAbort = 11,
}

impl Fault {
    pub const ALL: [Fault; 11] = [
        Fault::GapBelowMinSafe,
        Fault::GapAboveMaxSafe,
        Fault::SensorInvalid,
        Fault::MonitorInvalid,
        Fault::EStop,
        Fault::AmplifierFault,
        Fault::DaqError,
        Fault::Overrun,
        Fault::OverrunsRepeated,
        Fault::StageFailed,
        Fault::OperatorAbort,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::GapBelowMinSafe => "gap_below_min_safe",
            Self::GapAboveMaxSafe => "gap_above_max_safe",
            Self::SensorInvalid => "sensor_invalid",
            Self::MonitorInvalid => "monitor_invalid",
            Self::EStop => "estop",
            Self::AmplifierFault => "amplifier_fault",
            Self::DaqError => "daq_error",
            Self::Overrun => "overrun",
            Self::OverrunsRepeated => "overruns_repeated",
            Self::StageFailed => "stage_failed",
            Self::OperatorAbort => "operator_abort",
        }
    }

    /// The reaction each fault asks for.
    pub fn reaction(self) -> Reaction {
        match self {
            Self::None => Reaction::None,
            Self::MonitorInvalid | Self::Overrun => Reaction::Warn,
            Self::GapBelowMinSafe
            | Self::GapAboveMaxSafe
            | Self::SensorInvalid
            | Self::OverrunsRepeated
            | Self::StageFailed
            | Self::OperatorAbort => Reaction::Land,
            Self::EStop | Self::AmplifierFault | Self::DaqError => Reaction::SafeOff,
        }
    }

    pub fn bit(self) -> u32 {
        1 << self as u32
    }

    pub fn from_u8(v: u8) -> Fault {
        Self::ALL
            .iter()
            .copied()
            .find(|f| *f as u8 == v)
            .unwrap_or(Fault::None)
    }
}

/// The latch: the reaction in force only rises during a run (a reset needs
/// an operator's acknowledgement, issue 5), and the first fault whose
/// reaction is `Land` or higher is kept.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Interlocks {
    pub reaction: Reaction,
    pub first_fault: Fault,
    pub first_fault_tick: u64,
    /// The faults active on the last tick (bits).
    pub active: u32,
}

/// What changed on this tick, for events.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Update {
    /// Faults that became active this tick (bits).
    pub raised: u32,
    /// Whether the reaction in force rose.
    pub reaction_rose: bool,
}

impl Interlocks {
    /// Takes this tick's active faults (bits) and latches.
    pub fn update(&mut self, tick: u64, active: u32) -> Update {
        let raised = active & !self.active;
        self.active = active;
        let before = self.reaction;
        for f in Fault::ALL {
            if active & f.bit() != 0 {
                let r = f.reaction();
                if r >= Reaction::Land && self.first_fault == Fault::None {
                    self.first_fault = f;
                    self.first_fault_tick = tick;
                }
                // Warnings are not latched into the reaction in force.
                if r > self.reaction && r >= Reaction::Land {
                    self.reaction = r;
                }
            }
        }
        Update {
            raised,
            reaction_rose: self.reaction > before,
        }
    }

    /// The reaction of this tick: the latched one, or Warn while a warning is active.
    pub fn current(&self) -> Reaction {
        let warn = Fault::ALL
            .iter()
            .any(|f| self.active & f.bit() != 0 && f.reaction() == Reaction::Warn);
        if self.reaction == Reaction::None && warn {
            Reaction::Warn
        } else {
            self.reaction
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reactions_are_ordered_and_the_highest_wins() {
        assert!(Reaction::None < Reaction::Warn);
        assert!(Reaction::Warn < Reaction::Land);
        assert!(Reaction::Land < Reaction::SafeOff);
        let mut i = Interlocks::default();
        i.update(1, Fault::GapAboveMaxSafe.bit() | Fault::EStop.bit());
        assert_eq!(i.reaction, Reaction::SafeOff);
    }

    #[test]
    fn the_first_trip_is_latched_and_the_reaction_never_falls() {
        let mut i = Interlocks::default();
        assert_eq!(
            i.update(3, Fault::Overrun.bit()).raised,
            Fault::Overrun.bit()
        );
        assert_eq!(i.current(), Reaction::Warn);
        assert_eq!(i.first_fault, Fault::None);
        i.update(5, Fault::GapBelowMinSafe.bit());
        i.update(6, Fault::EStop.bit());
        i.update(7, 0);
        assert_eq!(i.first_fault, Fault::GapBelowMinSafe);
        assert_eq!(i.first_fault_tick, 5);
        assert_eq!(i.reaction, Reaction::SafeOff);
        assert_eq!(i.current(), Reaction::SafeOff);
    }
}
