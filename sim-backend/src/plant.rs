//! The nonlinear plant: the rigid bogie in heave, roll, pitch, lateral and
//! yaw (Eq. 4.12-4.13, Table 4.1), its flexible modes (Eq. 4.14), six
//! electromagnets with fringing and stagger (Eq. 2.20-2.23), their coils
//! behind current amplifiers whose output saturates at the bus voltage
//! (Eq. 4.20-4.22 with the back-EMF sign of ERRATA.md), the rail's eddy-current
//! lateral damping, and one-sided contacts with the landing skids and the
//! rail. Integrated with classical RK4 at a fixed step, inputs held over each
//! control period (zero-order hold, as the DAQ's outputs are).

use maglev_calibration::{LawTerms, MagnetAnchor};

use crate::disturbance::Disturbances;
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
    forces_now: Forces,
    /// The sign of each coil current at the start of the present step: a
    /// freewheeling coil sees the bus against that sign for the whole step.
    freewheel_sign: [f64; MAGNETS],
    /// Where each magnet's laws were last evaluated exactly; evaluations in
    /// between expand around it (MagnetModel::terms_near), which keeps the
    /// transcendental functions off the hot path.
    anchors: [MagnetAnchor; MAGNETS],
    /// Coils whose circuit is open (fault injection): no current flows.
    coil_open: [bool; MAGNETS],
}

/// All magnets at one instant, one array per quantity (so the loops over
/// magnets are straight and vectorizable). Nothing here depends on the
/// inputs, so the evaluation at the start of a step serves every input.
#[derive(Debug, Clone, Copy, Default)]
struct Forces {
    gap_m: [f64; MAGNETS],
    gap_rate_m_s: [f64; MAGNETS],
    /// Offset from the rail's centre line, stagger included.
    lateral_offset_m: [f64; MAGNETS],
    /// The gap the laws are evaluated at (held at the force floor).
    law_gap_m: [f64; MAGNETS],
    current_a: [f64; MAGNETS],
    lift_n: [f64; MAGNETS],
    /// Lateral force on the magnet plus eddy damping (N, +y).
    lateral_n: [f64; MAGNETS],
    /// Net downward force on the bogie at this station: contacts less lift.
    down_force_n: [f64; MAGNETS],
    flux_density_t: [f64; MAGNETS],
    inductance_h: [f64; MAGNETS],
}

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
        let first_anchor = model.magnet.anchor(x[0].max(model.force_floor_gap_m), 0.0);
        let mut plant = Self {
            model,
            config,
            x,
            t: 0.0,
            inputs: PlantInputs::default(),
            truth: Truth::default(),
            contacts: ContactLog::default(),
            forces_now: Forces::default(),
            freewheel_sign: [0.0; MAGNETS],
            anchors: [first_anchor; MAGNETS],
            coil_open: [false; MAGNETS],
        };
        plant.apply_holds();
        plant.refresh_anchors();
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

    /// Opens (or closes again) magnet `i`'s coil circuit (0-based): an open
    /// coil carries no current from the next step on, whatever its amplifier does.
    pub fn set_coil_open(&mut self, i: usize, open: bool) {
        self.coil_open[i] = open;
        if open {
            self.x[CURRENT + i] = 0.0;
            self.forces_now = self.forces(self.t, &self.x);
            self.update_truth();
        }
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
        for i in 0..MAGNETS {
            if self.coil_open[i] {
                self.x[CURRENT + i] = 0.0;
            }
        }
        self.apply_holds();
        self.refresh_anchors();
        self.forces_now = self.forces(self.t, &self.x);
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

    /// Takes a new anchor for each magnet whose state has moved away from its own.
    fn refresh_anchors(&mut self) {
        let (rail_m, _) = self.config.disturbances.rail_m(self.t);
        let (gap, _, u, _) = self.stations(&self.x, rail_m, 0.0);
        for i in 0..MAGNETS {
            let z = gap[i].max(self.model.force_floor_gap_m);
            if !self.model.magnet.anchor_is_fresh(&self.anchors[i], z, u[i]) {
                self.anchors[i] = self.model.magnet.anchor(z, u[i]);
            }
        }
    }

    /// Every magnet's gap, gap rate, offset from its rail (stagger included)
    /// and offset rate in state `x`, given the rail's displacement: the output
    /// matrix of Eq. 4.10 / 4.18 applied to the coordinates.
    #[allow(clippy::type_complexity)]
    fn stations(
        &self,
        x: &StateVec,
        rail_m: f64,
        rail_rate: f64,
    ) -> (
        [f64; MAGNETS],
        [f64; MAGNETS],
        [f64; MAGNETS],
        [f64; MAGNETS],
    ) {
        let m = &self.model;
        let mut gap = [0.0; MAGNETS];
        let mut rate = [0.0; MAGNETS];
        let mut u = [0.0; MAGNETS];
        let mut u_rate = [0.0; MAGNETS];
        for i in 0..MAGNETS {
            let (xi, yi) = (m.magnet_x_m[i], m.magnet_y_m[i]);
            gap[i] = x[0] + x[1] * yi - x[2] * xi - rail_m;
            rate[i] = x[NQ] + x[NQ + 1] * yi - x[NQ + 2] * xi - rail_rate;
            u[i] = x[3] + x[4] * xi + m.stagger_m[i];
            u_rate[i] = x[NQ + 3] + x[NQ + 4] * xi;
        }
        for k in 0..MAX_MODES {
            let (q, q_rate) = (x[5 + k], x[NQ + 5 + k]);
            for i in 0..MAGNETS {
                gap[i] += m.mode_shape[k][i] * q;
                rate[i] += m.mode_shape[k][i] * q_rate;
            }
        }
        (gap, rate, u, u_rate)
    }

    /// Every magnet's forces at state `x` and time `t`: force laws with
    /// saturation, eddy damping, contacts (the coil comes in `derivative`).
    fn forces(&self, t: f64, x: &StateVec) -> Forces {
        let m = &self.model;
        let mm = &m.magnet;
        let (rail_m, rail_rate) = self.config.disturbances.rail_m(t);
        let (gap_m, gap_rate_m_s, lateral_offset_m, lateral_rate_m_s) =
            self.stations(x, rail_m, rail_rate);
        let mut law_gap_m = [0.0; MAGNETS];
        let mut terms = [LawTerms::default(); MAGNETS];
        let mut in_reach = [true; MAGNETS];
        for i in 0..MAGNETS {
            law_gap_m[i] = gap_m[i].max(m.force_floor_gap_m);
            (terms[i], in_reach[i]) =
                mm.terms_near(&self.anchors[i], law_gap_m[i], lateral_offset_m[i]);
        }
        for i in 0..MAGNETS {
            if !in_reach[i] {
                terms[i] = mm.terms(law_gap_m[i], lateral_offset_m[i]);
            }
        }
        let mut f = Forces {
            gap_m,
            gap_rate_m_s,
            lateral_offset_m,
            law_gap_m,
            current_a: [0.0; MAGNETS],
            ..Forces::default()
        };
        f.current_a.copy_from_slice(&x[CURRENT..]);
        for i in 0..MAGNETS {
            let point = mm.point(&terms[i]);
            let current = f.current_a[i];
            let unsaturated_b = mm.flux_density_at(&point, current);
            let saturation = mm.saturation_factor(unsaturated_b);
            // Force goes as B^2 (Eq. 2.57): saturation lowers it by the factor squared.
            let force_factor = saturation * saturation;
            f.lift_n[i] = mm.lift_at(&point, current) * force_factor;
            f.lateral_n[i] = mm.lateral_at(&point, current) * force_factor
                - m.eddy_lateral_damping_n_s_per_m * lateral_rate_m_s[i];
            f.flux_density_t[i] = unsaturated_b * saturation;
            f.inductance_h[i] = point.inductance_h;
            // One-sided contacts: the skid pushes up past the resting gap,
            // the rail pushes down past zero; neither ever pulls.
            let (gap, rate) = (gap_m[i], gap_rate_m_s[i]);
            let skid = m.skid_stiffness_n_per_m * (gap - m.resting_gap_m)
                + m.skid_damping_n_s_per_m * rate;
            let rail = -m.rail_stiffness_n_per_m * gap - m.rail_damping_n_s_per_m * rate;
            let skid_up_n = if gap > m.resting_gap_m {
                skid.max(0.0)
            } else {
                0.0
            };
            let rail_down_n = if gap < 0.0 { rail.max(0.0) } else { 0.0 };
            f.down_force_n[i] = rail_down_n - skid_up_n - f.lift_n[i];
        }
        f
    }

    /// The voltage each amplifier puts on its coil, and each coil current's rate.
    fn coils(&self, f: &Forces) -> ([f64; MAGNETS], [f64; MAGNETS]) {
        let m = &self.model;
        let mut voltage = [0.0; MAGNETS];
        let mut rate = [0.0; MAGNETS];
        if self.config.drive == Drive::IdealCurrent {
            return (voltage, rate);
        }
        for i in 0..MAGNETS {
            let current = f.current_a[i];
            voltage[i] = if self.inputs.amplifier_enabled[i] {
                (m.amplifier_gain_v_per_a * (self.inputs.current_command_a[i] - current))
                    .clamp(-m.bus_voltage_v, m.bus_voltage_v)
            } else {
                -m.bus_voltage_v * self.freewheel_sign[i]
            };
            // Eq. 4.22 with the sign of ERRATA.md: L dI/dt = V - R I + L I z'/z.
            rate[i] = if self.coil_open[i] {
                0.0
            } else {
                (voltage[i] - m.coil_resistance_ohm * current) / f.inductance_h[i]
                    + current * f.gap_rate_m_s[i] / f.law_gap_m[i]
            };
        }
        (voltage, rate)
    }

    /// The state derivative at time `t` given the magnets' forces there.
    fn derivative(&self, t: f64, x: &StateVec, f: &Forces) -> StateVec {
        let m = &self.model;
        let d = &self.config.disturbances;
        let mass = m.mass_kg + d.payload_kg(t);
        let mut heave_f = mass * m.gravity_m_s2;
        let mut roll_t = 0.0;
        let mut pitch_t = 0.0;
        let mut lateral_f = d.wind_force_n(t);
        let mut yaw_t = 0.0;
        for i in 0..MAGNETS {
            heave_f += f.down_force_n[i];
            roll_t += m.magnet_y_m[i] * f.down_force_n[i];
            pitch_t -= m.magnet_x_m[i] * f.down_force_n[i];
            lateral_f += f.lateral_n[i];
            yaw_t += m.magnet_x_m[i] * f.lateral_n[i];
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
        for k in 0..MAX_MODES {
            let w = m.mode_omega_rad_s[k];
            let mut modal_f = 0.0;
            for i in 0..MAGNETS {
                modal_f += m.mode_shape[k][i] * f.down_force_n[i];
            }
            // Eq. 4.14 with modal damping: q'' + 2 zeta w q' + w^2 q = Psi^T F.
            dx[NQ + 5 + k] = modal_f - 2.0 * zeta * w * x[NQ + 5 + k] - w * w * x[5 + k];
        }
        let (_, current_rate) = self.coils(f);
        dx[CURRENT..].copy_from_slice(&current_rate);
        dx
    }

    fn coords(x: &StateVec, offset: usize) -> Coords {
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

    fn update_truth(&mut self) {
        let f = self.forces_now;
        let dx = self.derivative(self.t, &self.x, &f);
        let (voltage, _) = self.coils(&f);
        let m = &self.model;
        let mut truth = Truth {
            time_s: self.t,
            position: Self::coords(&self.x, 0),
            velocity: Self::coords(&self.x, NQ),
            acceleration: Self::coords(&dx, NQ),
            magnets: [MagnetTruth::default(); MAGNETS],
            rail_m: self.config.disturbances.rail_m(self.t).0,
            wind_force_n: self.config.disturbances.wind_force_n(self.t),
        };
        for i in 0..MAGNETS {
            let on_rail = f.gap_m[i] < 0.0;
            truth.magnets[i] = MagnetTruth {
                gap_m: f.gap_m[i],
                gap_rate_m_s: f.gap_rate_m_s[i],
                lateral_offset_m: f.lateral_offset_m[i],
                current_a: f.current_a[i],
                force_z_n: f.lift_n[i],
                force_y_n: f.lateral_n[i],
                flux_density_t: f.flux_density_t[i],
                coil_voltage_v: voltage[i],
                inductance_h: f.inductance_h[i],
                accel_m_s2: m.gap_m(i, &truth.acceleration),
                on_skid: f.gap_m[i] > m.resting_gap_m,
                on_rail,
            };
            if on_rail && !self.truth.magnets[i].on_rail {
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
