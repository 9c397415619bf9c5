//! The interlocks (issue 5): one ordered reaction enum, the highest active
//! reaction wins and is latched, and the first fault that tripped is latched
//! with its magnet, value and tick (PX4's failsafe framework, LinuxCNC's
//! estop_latch). The latch starts faulted after boot: nothing is energized
//! until an operator's acknowledgement arrives with every condition clear.
//! Each fault's limit, debounce, reaction and deadline are data
//! (`[interlocks]` in the daemon's config, [`crate::config::InterlocksConfig`]);
//! the loop evaluates them every tick without allocating. SAFETY.md at the
//! repository's root tabulates them with the test that proves each.

/// What the loop does about the faults in force, in order of precedence:
/// the highest wins.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Default,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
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
    /// The software e-stop (`Command::EStop`): the same reaction as the button.
    SoftwareEStop = 12,
    /// An active magnet's monitored coil current above its peak limit
    /// (`magnet.max_peak_current_a`).
    CoilOverCurrent = 13,
    /// An active coil's I^2 t thermal state (first-order, time constant
    /// `coil_thermal.time_constant_s`) above the square of its continuous
    /// rating (`magnet.max_continuous_current_a`).
    CoilThermal = 14,
    /// An enabled amplifier's current monitor differs from its command by
    /// more than the limit for longer than the current loop allows.
    CurrentDisagree = 15,
    /// A laser's lateral displacement beyond its limit.
    LateralLimit = 16,
    /// An active magnet's gap sensor reads the same raw value for longer
    /// than the limit allows (noise alone moves it every few ticks).
    SensorStuck = 17,
    /// An active magnet's flux density (Hall) above the configured limit,
    /// which must sit below the Hall sensor's range and the iron's
    /// saturation (`magnet.saturation_flux_density_t`).
    FluxOverLimit = 18,
    /// An energized magnet's eddy-current gap reading disagrees with the gap
    /// its flux density and current imply (Eq. 2.55 inverted,
    /// `MagnetModel::gap_from_flux_m`) by more than the limit.
    GapFluxDisagree = 19,
    /// The loop woke up later than the limit after its deadline (paced runs).
    WakeupLatency = 20,
    /// The logger thread could not write the log (disk full, write error).
    LoggerFailure = 21,
    /// An active magnet's gap reading against the gap the other active
    /// gaps predict through the gap modes (leave-one-out least squares,
    /// `rt::GapModeResidual`) by more than the limit.
    GapModeResidual = 22,
    /// A magnet was lost and the magnets left cannot carry the bogie
    /// level, each pulling at least the limit's fraction of an even share
    /// (`Geometry::shares_the_weight_without`): a landing on them would
    /// pivot the bogie and lift a corner towards the rail.
    UnlandableLoss = 23,
}

impl Fault {
    pub const ALL: [Fault; 23] = [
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
        Fault::SoftwareEStop,
        Fault::CoilOverCurrent,
        Fault::CoilThermal,
        Fault::CurrentDisagree,
        Fault::LateralLimit,
        Fault::SensorStuck,
        Fault::FluxOverLimit,
        Fault::GapFluxDisagree,
        Fault::WakeupLatency,
        Fault::LoggerFailure,
        Fault::GapModeResidual,
        Fault::UnlandableLoss,
    ];

    /// One slot per discriminant (`Fault as usize`), for the loop's tables.
    pub const SLOTS: usize = 24;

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
            Self::SoftwareEStop => "software_estop",
            Self::CoilOverCurrent => "coil_over_current",
            Self::CoilThermal => "coil_thermal",
            Self::CurrentDisagree => "current_disagree",
            Self::LateralLimit => "lateral_limit",
            Self::SensorStuck => "sensor_stuck",
            Self::FluxOverLimit => "flux_over_limit",
            Self::GapFluxDisagree => "gap_flux_disagree",
            Self::WakeupLatency => "wakeup_latency",
            Self::LoggerFailure => "logger_failure",
            Self::GapModeResidual => "gap_mode_residual",
            Self::UnlandableLoss => "unlandable_loss",
        }
    }

    /// The reaction each fault asks for by default (the config's
    /// `[interlocks]` table may change it for the configurable ones).
    pub fn reaction(self) -> Reaction {
        match self {
            Self::None => Reaction::None,
            Self::MonitorInvalid | Self::Overrun => Reaction::Warn,
            Self::GapBelowMinSafe
            | Self::GapAboveMaxSafe
            | Self::SensorInvalid
            | Self::OverrunsRepeated
            | Self::StageFailed
            | Self::OperatorAbort
            | Self::CoilThermal
            | Self::CurrentDisagree
            | Self::LateralLimit
            | Self::SensorStuck
            | Self::FluxOverLimit
            | Self::GapFluxDisagree
            | Self::GapModeResidual
            | Self::WakeupLatency
            | Self::LoggerFailure => Reaction::Land,
            Self::EStop
            | Self::SoftwareEStop
            | Self::AmplifierFault
            | Self::DaqError
            | Self::CoilOverCurrent
            | Self::UnlandableLoss => Reaction::SafeOff,
        }
    }

    /// Whether the fault indicts the magnet's own gap measurement while the
    /// magnet carries current: a reading beyond the skids' travel, one the
    /// flux density contradicts, or one the other gaps contradict. Its controller would then pull the magnet
    /// towards the rail chasing a wrong reading, so the landing de-energizes
    /// that magnet and lands on the others.
    pub fn distrusts_gap_sensor(self) -> bool {
        matches!(
            self,
            Self::GapAboveMaxSafe | Self::GapFluxDisagree | Self::GapModeResidual
        )
    }

    /// Whether the fault, raised on one magnet, costs the landing that
    /// magnet: its gap reading (above) or its coil current
    /// (`current_disagree`: a dead amplifier or an open coil). The
    /// controller lands on the others (`Controller::lose`), or the loop
    /// safes off where they cannot share the weight (`unlandable_loss`).
    pub fn loses_magnet(self) -> bool {
        self.distrusts_gap_sensor() || self == Self::CurrentDisagree
    }

    pub fn from_name(name: &str) -> Option<Fault> {
        Self::ALL.iter().copied().find(|f| f.name() == name)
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

// Active faults travel as bits of a u32 (`Sample::active_faults`).
const _: () = assert!(Fault::SLOTS <= 32);

/// The latch: the reaction in force only rises until an operator's
/// acknowledgement resets it with every condition clear, and the first fault
/// whose reaction is `Land` or higher is kept with its magnet and value. It
/// starts faulted (`reset_ok` false, LinuxCNC's estop_latch): the loop keeps
/// the amplifiers disabled and the heartbeat still until a reset edge
/// ([`Interlocks::acknowledge`]) finds no fault active.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interlocks {
    pub reaction: Reaction,
    pub first_fault: Fault,
    pub first_fault_tick: u64,
    /// The magnet (1-based, 0 for none) and value (SI) of the first fault.
    pub first_fault_magnet: u8,
    pub first_fault_value: f64,
    /// The faults active on the last tick (bits).
    pub active: u32,
    /// Acknowledged with every condition clear since boot or the last trip.
    pub reset_ok: bool,
    /// The reaction of each fault, by discriminant.
    pub reactions: [Reaction; Fault::SLOTS],
}

impl Default for Interlocks {
    fn default() -> Self {
        let mut reactions = [Reaction::None; Fault::SLOTS];
        for f in Fault::ALL {
            reactions[f as usize] = f.reaction();
        }
        Self {
            reaction: Reaction::None,
            first_fault: Fault::None,
            first_fault_tick: 0,
            first_fault_magnet: 0,
            first_fault_value: 0.0,
            active: 0,
            reset_ok: false,
            reactions,
        }
    }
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
    /// The latch with each fault's reaction from a table (by discriminant).
    pub fn with_reactions(reactions: [Reaction; Fault::SLOTS]) -> Self {
        Self {
            reactions,
            ..Self::default()
        }
    }

    /// The reaction `f` asks for here.
    pub fn reaction_of(&self, f: Fault) -> Reaction {
        self.reactions[f as usize]
    }

    /// Takes this tick's active faults (bits) and latches.
    pub fn update(&mut self, tick: u64, active: u32) -> Update {
        self.update_detailed(tick, active, &[(0, 0.0); Fault::SLOTS])
    }

    /// As [`Interlocks::update`], with each fault's magnet (1-based, 0 for
    /// none) and value, by discriminant, for the latched first fault.
    pub fn update_detailed(
        &mut self,
        tick: u64,
        active: u32,
        detail: &[(u8, f64); Fault::SLOTS],
    ) -> Update {
        let raised = active & !self.active;
        self.active = active;
        let before = self.reaction;
        for f in Fault::ALL {
            if active & f.bit() != 0 {
                let r = self.reaction_of(f);
                if r >= Reaction::Land && self.first_fault == Fault::None {
                    self.first_fault = f;
                    self.first_fault_tick = tick;
                    (self.first_fault_magnet, self.first_fault_value) = detail[f as usize];
                }
                // Warnings are not latched into the reaction in force.
                if r > self.reaction && r >= Reaction::Land {
                    self.reaction = r;
                }
            }
        }
        if self.reaction >= Reaction::Land {
            // A trip needs a new acknowledgement.
            self.reset_ok = false;
        }
        Update {
            raised,
            reaction_rose: self.reaction > before,
        }
    }

    /// The operator's reset edge: accepted only with no fault active at all
    /// (warnings included); it clears the latched reaction and first fault.
    /// Returns whether the latch is now OK.
    pub fn acknowledge(&mut self) -> bool {
        if self.active == 0 {
            self.reaction = Reaction::None;
            self.first_fault = Fault::None;
            self.first_fault_tick = 0;
            self.first_fault_magnet = 0;
            self.first_fault_value = 0.0;
            self.reset_ok = true;
        }
        self.reset_ok
    }

    /// The reaction of this tick: the latched one, or Warn while a warning is active.
    pub fn current(&self) -> Reaction {
        let warn = Fault::ALL
            .iter()
            .any(|f| self.active & f.bit() != 0 && self.reaction_of(*f) == Reaction::Warn);
        if self.reaction == Reaction::None && warn {
            Reaction::Warn
        } else {
            self.reaction
        }
    }
}

/// Per fault: a raw condition becomes an active fault only after it has held
/// for its debounce (in ticks); it clears at once when the condition clears.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Debounce {
    need: [u32; Fault::SLOTS],
    count: [u32; Fault::SLOTS],
}

impl Debounce {
    /// `need[f as usize]`: ticks a condition must hold (0 and 1 both mean at once).
    pub fn new(need: [u32; Fault::SLOTS]) -> Self {
        Self {
            need,
            count: [0; Fault::SLOTS],
        }
    }

    /// This tick's raw conditions (bits) -> the faults that are active.
    #[inline]
    pub fn apply(&mut self, raw: u32) -> u32 {
        let mut active = 0;
        for k in 1..Fault::SLOTS {
            if raw & (1 << k) != 0 {
                self.count[k] = self.count[k].saturating_add(1);
                if self.count[k] >= self.need[k].max(1) {
                    active |= 1 << k;
                }
            } else {
                self.count[k] = 0;
            }
        }
        active
    }
}

/// The I^2 t thermal model of one coil: a first-order lag of the current's
/// square, `tau d(theta)/dt = I^2 - theta`, so `theta` settles at the square
/// of the RMS current over the last few `tau`. It trips when `theta` passes
/// the square of the continuous rating: a coil may carry its peak current
/// for a while, never more than its continuous rating on average.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoilThermal {
    /// Per coil, A^2.
    pub theta_a2: [f64; 6],
    alpha: f64,
}

impl CoilThermal {
    pub fn new(dt_s: f64, time_constant_s: f64) -> Self {
        Self {
            theta_a2: [0.0; 6],
            alpha: 1.0 - (-dt_s / time_constant_s).exp(),
        }
    }

    #[inline]
    pub fn update(&mut self, current_a: &[f64; 6]) {
        for (t, i) in self.theta_a2.iter_mut().zip(current_a) {
            if i.is_finite() {
                *t += self.alpha * (i * i - *t);
            }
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

    #[test]
    fn the_latch_starts_faulted_and_resets_only_with_every_condition_clear() {
        let mut i = Interlocks::default();
        assert!(!i.reset_ok, "faulted after boot");
        i.update(0, Fault::EStop.bit());
        assert!(!i.acknowledge(), "refused while the e-stop is pressed");
        assert_eq!(i.reaction, Reaction::SafeOff);
        i.update(1, Fault::Overrun.bit());
        assert!(!i.acknowledge(), "refused while a warning is active");
        i.update(2, 0);
        assert!(i.acknowledge());
        assert_eq!(i.reaction, Reaction::None);
        assert_eq!(i.first_fault, Fault::None);
        i.update(3, Fault::LateralLimit.bit());
        assert!(!i.reset_ok, "a trip needs a new acknowledgement");
    }

    #[test]
    fn the_first_fault_keeps_its_magnet_and_value() {
        let mut i = Interlocks::default();
        let mut d = [(0u8, 0.0f64); Fault::SLOTS];
        d[Fault::CoilOverCurrent as usize] = (4, 36.5);
        i.update_detailed(9, Fault::CoilOverCurrent.bit(), &d);
        assert_eq!(
            (i.first_fault, i.first_fault_magnet, i.first_fault_value),
            (Fault::CoilOverCurrent, 4, 36.5)
        );
    }

    #[test]
    fn debounce_needs_the_condition_to_hold_and_clears_at_once() {
        let mut need = [0u32; Fault::SLOTS];
        need[Fault::CurrentDisagree as usize] = 3;
        let mut d = Debounce::new(need);
        let b = Fault::CurrentDisagree.bit() | Fault::EStop.bit();
        assert_eq!(d.apply(b), Fault::EStop.bit());
        assert_eq!(d.apply(b), Fault::EStop.bit());
        assert_eq!(d.apply(b), b);
        assert_eq!(d.apply(0), 0);
        assert_eq!(d.apply(b), Fault::EStop.bit());
    }

    #[test]
    fn the_thermal_model_settles_at_the_square_of_the_rms_current() {
        let mut t = CoilThermal::new(1e-3, 1.0);
        for _ in 0..20_000 {
            t.update(&[30.0, 0.0, 10.0, 0.0, 0.0, 0.0]);
        }
        assert!((t.theta_a2[0] - 900.0).abs() < 1e-3);
        assert!((t.theta_a2[2] - 100.0).abs() < 1e-3);
        // One time constant of 35 A from cold reaches 63 %.
        let mut t = CoilThermal::new(1e-3, 1.0);
        for _ in 0..1000 {
            t.update(&[35.0; 6]);
        }
        assert!((t.theta_a2[0] / 1225.0 - 0.632).abs() < 0.01);
    }

    #[test]
    fn every_fault_has_a_unique_name_and_slot() {
        let mut seen = std::collections::HashSet::new();
        for f in Fault::ALL {
            assert!((f as usize) < Fault::SLOTS);
            assert!(seen.insert(f.name()));
            assert_eq!(Fault::from_name(f.name()), Some(f));
            assert_eq!(Fault::from_u8(f as u8), f);
        }
    }
}
