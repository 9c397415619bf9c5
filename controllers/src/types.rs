//! The controller's inputs and outputs, in SI units, fixed size: one tick's
//! measurements, the setpoints of that tick, and the current commands.

/// Number of magnet stations on the bogie (Table 4.1).
pub const MAGNETS: usize = 6;
/// Number of lateral lasers (front at x = +1.2 m, rear at x = -1.2 m).
pub const LATERALS: usize = 2;

/// One tick's measurements, converted to SI by the sensor models.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurements {
    /// Gap of each magnet, rail underside to pole face (m, larger = lower).
    pub gap_m: [f64; MAGNETS],
    /// Lateral displacement of the bogie against the rails at the front and
    /// rear laser (m, left positive).
    pub lateral_m: [f64; LATERALS],
    /// Flux density at each pole face from its Hall sensor (T).
    pub flux_density_t: [f64; MAGNETS],
    /// Vertical acceleration at each magnet (m/s^2, down positive); monitored,
    /// not used by the control laws.
    pub accel_m_s2: [f64; MAGNETS],
    /// Amplifier current monitors (A); monitored, not used by the control laws.
    pub current_a: [f64; MAGNETS],
    /// Whether each magnet's gap reading, and its Hall reading, are valid
    /// this tick. An invalid reading is not fed to its filter: the last
    /// valid filtered value is held (the interlocks decide whether to land).
    pub gap_valid: [bool; MAGNETS],
    pub flux_valid: [bool; MAGNETS],
    /// Whether each lateral laser's reading is valid this tick.
    pub lateral_valid: [bool; LATERALS],
}

impl Measurements {
    /// Every reading valid, at the given gaps and flux densities, nothing else.
    pub fn at(gap_m: [f64; MAGNETS], flux_density_t: [f64; MAGNETS]) -> Self {
        Self {
            gap_m,
            lateral_m: [0.0; LATERALS],
            flux_density_t,
            accel_m_s2: [0.0; MAGNETS],
            current_a: [0.0; MAGNETS],
            gap_valid: [true; MAGNETS],
            flux_valid: [true; MAGNETS],
            lateral_valid: [true; LATERALS],
        }
    }
}

/// One tick's setpoints from the procedure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoints {
    /// Commanded gap of each magnet (m). The centralized scheme turns these
    /// into heave, roll, pitch and twist commands with T1 (Eq. 4.26).
    pub gap_m: [f64; MAGNETS],
    /// Commanded lateral displacement (m, left positive); centralized only.
    pub lateral_m: f64,
    /// Commanded yaw (rad); centralized only.
    pub yaw_rad: f64,
    /// The bogie is held laterally (a restraint, as in the lateral release
    /// of cases 2-a / 2-b, Sec. 4.6.4): the lateral and yaw loops track the
    /// measurement and output nothing, so they neither wind up against the
    /// restraint nor store a demand; once released they start from the
    /// held offset, integrators empty, and ramp their reference to the
    /// command at the setpoint rate (bumpless). Centralized only.
    pub lateral_held: bool,
}

impl Setpoints {
    /// The same gap for every magnet, no lateral or yaw offset.
    pub fn common_gap(gap_m: f64) -> Self {
        Self {
            gap_m: [gap_m; MAGNETS],
            lateral_m: 0.0,
            yaw_rad: 0.0,
            lateral_held: false,
        }
    }
}

/// The controller's output for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Commands {
    /// Current command of each amplifier (A); zero for inactive magnets.
    pub current_command_a: [f64; MAGNETS],
}
