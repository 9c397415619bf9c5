//! The nonlinear plant: the rigid bogie in heave, roll, pitch, lateral and
//! yaw (Eq. 4.12-4.13, Table 4.1), its flexible modes (Eq. 4.14), six
//! electromagnets with fringing and stagger (Eq. 2.20-2.23), their coils
//! behind current amplifiers whose output saturates at the bus voltage
//! (Eq. 4.20-4.22 with the back-EMF sign of ERRATA.md), the rail's eddy-current
//! lateral damping, and one-sided contacts with the landing skids and the
//! rail. Integrated with classical RK4 at a fixed step, inputs held over each
//! control period (zero-order hold, as the DAQ's outputs are).

use crate::disturbance::Disturbances;
use maglev_calibration::MagnetAnchor;

use crate::model::{BogieModel, Coords, MAGNETS, MAX_MODES};

/// Number of generalized coordinates (5 rigid + the flexible slots).
const NQ: usize = 5 + MAX_MODES;
/// Length of the state vector: coordinates, rates, coil currents.
const NX: usize = 2 * NQ + MAGNETS;
const CURRENT: usize = 2 * NQ;

type StateVec = [f64; NX];

/// How the coils are driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Drive {
    /// Through the PWM current amplifiers (Eq. 4.21): the inputs are current
    /// commands, the coil current follows with its own dynamics.
    Amplifier,
    /// Ideal current sources: the coil currents are the inputs, exactly.
    /// For checking the mechanics and force laws apart from the coils.
    IdealCurrent,
}

/// What the plant is told each control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantInputs {
    /// Current command per magnet (A); the coil current itself with
    /// [`Drive::IdealCurrent`].
    pub current_command_a: [f64; MAGNETS],
    /// Whether the amplifiers are enabled. Disabled amplifiers put no
    /// voltage on their coils but let the current decay through their
    /// freewheeling diodes against the bus.
    pub amplifier_enabled: [bool; MAGNETS],
}

impl Default for PlantInputs {
    fn default() -> Self {
        Self {
            current_command_a: [0.0; MAGNETS],
            amplifier_enabled: [false; MAGNETS],
        }
    }
}

/// The starting point of a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum InitialState {
    /// Sitting on the landing skids, coils dead.
    Resting,
    /// Every gap at `gap_m`, at rest, with the given coil currents.
    Levitated {
        gap_m: f64,
        #[serde(default)]
        lateral_m: f64,
        current_a: [f64; MAGNETS],
    },
}

/// Everything that defines a simulated run besides the inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    pub drive: Drive,
    /// RK4 steps per control period.
    pub substeps: usize,
    /// The control period (s): one DAQ scan.
    pub period_s: f64,
    pub initial: InitialState,
    pub disturbances: Disturbances,
}

/// One magnet's state as the physics sees it, after a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MagnetTruth {
    pub gap_m: f64,
    pub gap_rate_m_s: f64,
    /// Offset from the rail's centre line, stagger included.
    pub lateral_offset_m: f64,
    pub current_a: f64,
    /// Lift force, Eq. 2.20 (N, up).
    pub force_z_n: f64,
    /// Lateral force on the magnet, Eq. 2.21, plus eddy damping (N, +y).
    pub force_y_n: f64,
    pub flux_density_t: f64,
    pub coil_voltage_v: f64,
    pub inductance_h: f64,
    /// Vertical acceleration of the station (m/s^2, down +), gravity excluded.
    pub accel_m_s2: f64,
    pub on_skid: bool,
    pub on_rail: bool,
}

/// The true state of the bogie at the current time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    pub time_s: f64,
    pub position: Coords,
    pub velocity: Coords,
    pub acceleration: Coords,
    pub magnets: [MagnetTruth; MAGNETS],
    /// The rail's downward displacement (gap variation).
    pub rail_m: f64,
    pub wind_force_n: f64,
}

/// Counts of contact events since the start.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactLog {
    /// How many times a magnet has touched the rail (rising edges, per magnet).
    pub rail_contacts: [u32; MAGNETS],
    /// When the first rail contact happened.
    pub first_rail_contact_s: Option<f64>,
}

/// The simulated bogie.
#[derive(Debug, Clone)]
pub struct Plant {
    model: BogieModel,
    config: PlantConfig,
    x: StateVec,
    t: f64,
    inputs: PlantInputs,
    truth: Truth,
    contacts: ContactLog,
    /// The magnets' forces at the present state, valid until it changes.
    forces_now: AllForces,
    /// The sign of each coil current at the start of the present step: a
    /// freewheeling coil sees the bus against that sign for the whole step.
    freewheel_sign: [f64; MAGNETS],
    /// Where each magnet's laws were last evaluated exactly; evaluations in
    /// between expand around it (MagnetModel::at_near), which saves the
    /// transcendental functions on the hot path.
    anchors: [MagnetAnchor; MAGNETS],
}

/// One magnet at one instant: everything that does not depend on the
/// inputs, so the evaluation at the start of a step serves every input.
#[derive(Debug, Clone, Copy, Default)]
struct MagnetForces {
    gap_m: f64,
    gap_rate_m_s: f64,
    lateral_offset_m: f64,
    /// The gap the laws are evaluated at (held at the force floor).
    law_gap_m: f64,
    current_a: f64,
    lift_n: f64,
    lateral_n: f64,
    /// Net downward force on the bogie at this station: contacts less lift.
    down_force_n: f64,
    flux_density_t: f64,
    inductance_h: f64,
    on_skid: bool,
    on_rail: bool,
}

/// The forces of all magnets at one state and time.
type AllForces = [MagnetForces; MAGNETS];

impl Plant {
    pub fn new(model: BogieModel, config: PlantConfig) -> Self {
        let mut x = [0.0; NX];
        match config.initial {
            InitialState::Resting => {
                x[0] = model.resting_gap_m + model.skid_static_compression_m();
            }
            InitialState::Levitated {
                gap_m,
                lateral_m,
                current_a,
            } => {
                x[0] = gap_m;
                x[3] = lateral_m;
                x[CURRENT..].copy_from_slice(&current_a);
            }
        }
        let levitated = matches!(config.initial, InitialState::Levitated { .. });
        let model_anchor = model.magnet.anchor(x[0].max(model.force_floor_gap_m), 0.0);
        let mut plant = Self {
            model,
            config,
            x,
            t: 0.0,
            inputs: PlantInputs::default(),
            truth: Truth::default(),
            contacts: ContactLog::default(),
            forces_now: [MagnetForces::default(); MAGNETS],
            freewheel_sign: [0.0; MAGNETS],
            anchors: [model_anchor; MAGNETS],
        };
        plant.apply_holds();
        if levitated {
            plant.settle_flexible_modes();
        }
        plant.refresh_anchors();
        plant.forces_now = plant.forces(plant.t, &plant.x);
        plant.update_truth();
        plant
    }

    /// Sets the flexible modes to their static deflection under the present
    /// magnet forces (Eq. 4.14 with q'' = q' = 0, `w^2 q = Psi^T F`), by fixed-point
    /// iteration since the forces depend on the deflected gaps. A levitated
    /// start then does not ring the modes.
    fn settle_flexible_modes(&mut self) {
        for _ in 0..50 {
            let forces = self.forces(self.t, &self.x);
            let dx = self.derivative(self.t, &self.x, &forces);
            for k in 0..self.model.modes {
                let w2 = self.model.mode_omega_rad_s[k].powi(2);
                self.x[5 + k] += dx[NQ + 5 + k] / w2;
            }
        }
    }

    pub fn model(&self) -> &BogieModel {
        &self.model
    }

    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    pub fn time_s(&self) -> f64 {
        self.t
    }

    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    pub fn contacts(&self) -> &ContactLog {
        &self.contacts
    }

    /// Sets the inputs held over the following control periods.
    pub fn set_inputs(&mut self, inputs: &PlantInputs) {
        self.inputs = *inputs;
        if self.config.drive == Drive::IdealCurrent {
            self.x[CURRENT..].copy_from_slice(&inputs.current_command_a);
        }
    }

    /// Advances the plant by one control period.
    pub fn advance(&mut self) {
        let h = self.config.period_s / self.config.substeps as f64;
        for _ in 0..self.config.substeps {
            self.rk4_step(h);
        }
        self.update_truth();
    }

    fn rk4_step(&mut self, h: f64) {
        let t = self.t;
        let x0 = self.x;
        for i in 0..MAGNETS {
            let current = x0[CURRENT + i];
            self.freewheel_sign[i] = if current == 0.0 {
                0.0
            } else {
                current.signum()
            };
        }
        let k1 = self.derivative(t, &x0, &self.forces_now);
        let x1 = axpy(&x0, 0.5 * h, &k1);
        let k2 = self.derivative(t + 0.5 * h, &x1, &self.forces(t + 0.5 * h, &x1));
        let x2 = axpy(&x0, 0.5 * h, &k2);
        let k3 = self.derivative(t + 0.5 * h, &x2, &self.forces(t + 0.5 * h, &x2));
        let x3 = axpy(&x0, h, &k3);
        let k4 = self.derivative(t + h, &x3, &self.forces(t + h, &x3));
        for j in 0..NX {
            self.x[j] = x0[j] + h / 6.0 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j]);
        }
        self.t = t + h;
        // A disabled amplifier's diodes stop conducting when the current
        // reaches zero: the decay never overshoots into the other sign.
        for i in 0..MAGNETS {
            let before = x0[CURRENT + i];
            let after = self.x[CURRENT + i];
            if self.coil_is_freewheeling(i) && (before == 0.0 || after.signum() != before.signum())
            {
                self.x[CURRENT + i] = 0.0;
            }
        }
        self.apply_holds();
        self.refresh_anchors();
        self.forces_now = self.forces(self.t, &self.x);
    }

    /// Takes a new anchor for each magnet whose state has moved away from its own.
    fn refresh_anchors(&mut self) {
        let (rail_m, _) = self.config.disturbances.rail_m(self.t);
        for i in 0..MAGNETS {
            let (gap, _) = self.station_gap(i, &self.x, rail_m, 0.0);
            let z = gap.max(self.model.force_floor_gap_m);
            let u = self.station_offset(i, &self.x).0;
            if !self.model.magnet.anchor_is_fresh(&self.anchors[i], z, u) {
                self.anchors[i] = self.model.magnet.anchor(z, u);
            }
        }
    }

    /// Magnet i's gap and gap rate in state `x`, given the rail's displacement.
    fn station_gap(&self, i: usize, x: &StateVec, rail_m: f64, rail_rate: f64) -> (f64, f64) {
        let m = &self.model;
        let (xi, yi) = (m.magnet_x_m[i], m.magnet_y_m[i]);
        let mut gap = x[0] + x[1] * yi - x[2] * xi - rail_m;
        let mut rate = x[NQ] + x[NQ + 1] * yi - x[NQ + 2] * xi - rail_rate;
        for k in 0..m.modes {
            gap += m.mode_shape[k][i] * x[5 + k];
            rate += m.mode_shape[k][i] * x[NQ + 5 + k];
        }
        (gap, rate)
    }

    /// Magnet i's offset from its rail's centre line (stagger included) and its rate.
    fn station_offset(&self, i: usize, x: &StateVec) -> (f64, f64) {
        let m = &self.model;
        let xi = m.magnet_x_m[i];
        (
            x[3] + x[4] * xi + m.stagger_m[i],
            x[NQ + 3] + x[NQ + 4] * xi,
        )
    }

    fn coil_is_freewheeling(&self, i: usize) -> bool {
        self.config.drive == Drive::Amplifier && !self.inputs.amplifier_enabled[i]
    }

    /// While a lateral release test holds the bogie, its lateral position is
    /// fixed at the offset and its yaw at zero.
    fn apply_holds(&mut self) {
        if let Some(offset) = self.config.disturbances.lateral_hold_m(self.t) {
            self.x[3] = offset;
            self.x[4] = 0.0;
            self.x[NQ + 3] = 0.0;
            self.x[NQ + 4] = 0.0;
        }
    }

    fn coords(&self, x: &StateVec, offset: usize) -> Coords {
        let mut c = Coords {
            heave: x[offset],
            roll: x[offset + 1],
            pitch: x[offset + 2],
            lateral: x[offset + 3],
            yaw: x[offset + 4],
            modal: [0.0; MAX_MODES],
        };
        c.modal.copy_from_slice(&x[offset + 5..offset + NQ]);
        c
    }

    /// The physics of one magnet apart from its coil: force laws with
    /// saturation, eddy damping, contacts.
    fn magnet_forces(
        &self,
        i: usize,
        gap: f64,
        gap_rate: f64,
        u: f64,
        u_rate: f64,
        current: f64,
    ) -> MagnetForces {
        let m = &self.model;
        let z = gap.max(m.force_floor_gap_m);
        let point = m.magnet.at_near(&self.anchors[i], z, u);
        let unsaturated_b = m.magnet.flux_density_at(&point, current);
        let saturation = m.magnet.saturation_factor(unsaturated_b);
        // Force goes as B^2 (Eq. 2.57): saturation lowers it by the factor squared.
        let force_factor = saturation * saturation;
        let lift_n = m.magnet.lift_at(&point, current) * force_factor;
        let lateral_n = m.magnet.lateral_at(&point, current) * force_factor
            - m.eddy_lateral_damping_n_s_per_m * u_rate;
        let on_skid = gap > m.resting_gap_m;
        let on_rail = gap < 0.0;
        let mut contact_down_n = 0.0;
        if on_skid {
            let push = m.skid_stiffness_n_per_m * (gap - m.resting_gap_m)
                + m.skid_damping_n_s_per_m * gap_rate;
            contact_down_n -= push.max(0.0);
        }
        if on_rail {
            let push = -m.rail_stiffness_n_per_m * gap - m.rail_damping_n_s_per_m * gap_rate;
            contact_down_n += push.max(0.0);
        }
        MagnetForces {
            gap_m: gap,
            gap_rate_m_s: gap_rate,
            lateral_offset_m: u,
            law_gap_m: z,
            current_a: current,
            lift_n,
            lateral_n,
            down_force_n: contact_down_n - lift_n,
            flux_density_t: unsaturated_b * saturation,
            inductance_h: point.inductance_h,
            on_skid,
            on_rail,
        }
    }

    /// Every magnet's forces at state `x` and time `t`.
    fn forces(&self, t: f64, x: &StateVec) -> AllForces {
        let (rail_m, rail_rate) = self.config.disturbances.rail_m(t);
        let mut out = [MagnetForces::default(); MAGNETS];
        for (i, f) in out.iter_mut().enumerate() {
            let (gap, gap_rate) = self.station_gap(i, x, rail_m, rail_rate);
            let (u, u_rate) = self.station_offset(i, x);
            *f = self.magnet_forces(i, gap, gap_rate, u, u_rate, x[CURRENT + i]);
        }
        out
    }

    /// The voltage the amplifier puts on coil i, and the coil current's rate.
    fn coil(&self, i: usize, f: &MagnetForces) -> (f64, f64) {
        let m = &self.model;
        if self.config.drive == Drive::IdealCurrent {
            return (0.0, 0.0);
        }
        let current = f.current_a;
        let v = if self.inputs.amplifier_enabled[i] {
            (m.amplifier_gain_v_per_a * (self.inputs.current_command_a[i] - current))
                .clamp(-m.bus_voltage_v, m.bus_voltage_v)
        } else {
            -m.bus_voltage_v * self.freewheel_sign[i]
        };
        // Eq. 4.22 with the sign of ERRATA.md: L dI/dt = V - R I + L I z'/z.
        let rate = (v - m.coil_resistance_ohm * current) / f.inductance_h
            + current * f.gap_rate_m_s / f.law_gap_m;
        (v, rate)
    }

    /// The state derivative at time `t` given the magnets' forces there.
    fn derivative(&self, t: f64, x: &StateVec, forces: &AllForces) -> StateVec {
        let m = &self.model;
        let d = &self.config.disturbances;
        let mass = m.mass_kg + d.payload_kg(t);
        let mut heave_f = mass * m.gravity_m_s2;
        let mut roll_t = 0.0;
        let mut pitch_t = 0.0;
        let mut lateral_f = d.wind_force_n(t);
        let mut yaw_t = 0.0;
        let mut modal_f = [0.0; MAX_MODES];
        for (i, f) in forces.iter().enumerate() {
            heave_f += f.down_force_n;
            roll_t += m.magnet_y_m[i] * f.down_force_n;
            pitch_t -= m.magnet_x_m[i] * f.down_force_n;
            lateral_f += f.lateral_n;
            yaw_t += m.magnet_x_m[i] * f.lateral_n;
            for k in 0..m.modes {
                modal_f[k] += m.mode_shape[k][i] * f.down_force_n;
            }
        }
        let mut dx = [0.0; NX];
        dx[..NQ].copy_from_slice(&x[NQ..2 * NQ]);
        dx[NQ] = heave_f / mass;
        dx[NQ + 1] = roll_t / m.inertia_roll_kg_m2;
        dx[NQ + 2] = pitch_t / m.inertia_pitch_kg_m2;
        if d.lateral_hold_m(t).is_none() {
            dx[NQ + 3] = lateral_f / mass;
            dx[NQ + 4] = yaw_t / m.inertia_yaw_kg_m2;
        } else {
            dx[3] = 0.0;
            dx[4] = 0.0;
        }
        let zeta = m.mode_damping_ratio;
        for k in 0..m.modes {
            let w = m.mode_omega_rad_s[k];
            // Eq. 4.14 with modal damping: q'' + 2 zeta w q' + w^2 q = Psi^T F.
            dx[NQ + 5 + k] = modal_f[k] - 2.0 * zeta * w * x[NQ + 5 + k] - w * w * x[5 + k];
        }
        for (i, f) in forces.iter().enumerate() {
            dx[CURRENT + i] = self.coil(i, f).1;
        }
        dx
    }

    fn update_truth(&mut self) {
        let forces = self.forces_now;
        let dx = self.derivative(self.t, &self.x, &forces);
        let m = &self.model;
        let mut truth = Truth {
            time_s: self.t,
            position: self.coords(&self.x, 0),
            velocity: self.coords(&self.x, NQ),
            acceleration: self.coords(&dx, NQ),
            magnets: [MagnetTruth::default(); MAGNETS],
            rail_m: self.config.disturbances.rail_m(self.t).0,
            wind_force_n: self.config.disturbances.wind_force_n(self.t),
        };
        for (i, f) in forces.iter().enumerate() {
            truth.magnets[i] = MagnetTruth {
                gap_m: f.gap_m,
                gap_rate_m_s: f.gap_rate_m_s,
                lateral_offset_m: f.lateral_offset_m,
                current_a: f.current_a,
                force_z_n: f.lift_n,
                force_y_n: f.lateral_n,
                flux_density_t: f.flux_density_t,
                coil_voltage_v: self.coil(i, f).0,
                inductance_h: f.inductance_h,
                accel_m_s2: m.gap_m(i, &truth.acceleration),
                on_skid: f.on_skid,
                on_rail: f.on_rail,
            };
            if f.on_rail && !self.truth.magnets[i].on_rail {
                self.contacts.rail_contacts[i] += 1;
                self.contacts.first_rail_contact_s.get_or_insert(self.t);
            }
        }
        self.truth = truth;
    }
}

fn axpy(x: &StateVec, a: f64, k: &StateVec) -> StateVec {
    let mut out = [0.0; NX];
    for j in 0..NX {
        out[j] = x[j] + a * k[j];
    }
    out
}
