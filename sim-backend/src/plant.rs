//! The nonlinear plant: the rigid bogie in heave, roll, pitch, lateral and
//! yaw (Eq. 4.12-4.13, Table 4.1), its flexible modes (Eq. 4.14), six
//! electromagnets with fringing and stagger (Eq. 2.20-2.23), their coils
//! behind current amplifiers whose output saturates at the bus voltage
//! (Eq. 4.20-4.22 with the back-EMF sign of ERRATA.md), the rail's eddy-current
//! lateral damping, and one-sided contacts with the landing skids and the
//! rail. Integrated with classical RK4 at a fixed step, inputs held over each
//! control period (zero-order hold, as the DAQ's outputs are).

use std::cell::OnceCell;

use maglev_calibration::magnetics::{any_lane, larger, smaller, AnchorBank, ANCHOR_REFRESH};

use crate::aligned::CacheAligned;
use crate::disturbance::Disturbances;
use crate::girder::{GirderLanes, GirderModel, GirderTruth, GirderVec, Under};
use crate::isa::{vectorized, HotPath, Tier};
use crate::model::{BogieModel, Coords, MAGNETS, MAX_MODES};

// `stations_at` and `mechanics` write out their sums over the four modes
// and the six magnets as trees.
const _: () = assert!(MAX_MODES == 4 && MAGNETS == 6);
// The state vector: four groups of eight lanes, each where an AVX-512
// register (or an AVX2 pair) starts, so that a stage's derivative and its
// sums are whole vectors, not pieces shuffled across group boundaries.
/// The vertical coordinates: heave, roll, pitch, the modes from [`MODE`],
/// and a spare lane (always 0); the order of [`GENERALIZED_DOWN`].
const VERTICAL: usize = 0;
/// Their rates, in the same order.
const VERTICAL_RATE: usize = 8;
/// The coil currents, padded to the magnets' [`LANES`] (the extra lanes stay 0).
const CURRENT: usize = 16;
/// The lateral group: lateral place and yaw, their rates, four spare lanes.
const LATERAL: usize = 24;
const YAW: usize = 25;
const LATERAL_RATE: usize = 26;
const YAW_RATE: usize = 27;
/// Where the modes start in a vertical group.
const MODE: usize = 3;
/// Length of the state vector.
const NX: usize = 32;

/// The state, cache-line aligned (see `aligned.rs`).
type StateVec = CacheAligned<[f64; NX]>;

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
    /// The girder and the bogie's place along it, when it runs on one.
    pub girder: Option<GirderTruth>,
}

/// What the bench's sensors and its skid log read every scan: the magnets'
/// quantities as arrays, and the bogie's lateral place (the lasers'
/// readings follow from it). A cheap view of the present state; the whole
/// [`Truth`] is built only when asked for.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensedState {
    pub gap_m: [f64; MAGNETS],
    pub gap_rate_m_s: [f64; MAGNETS],
    pub flux_density_t: [f64; MAGNETS],
    /// Vertical acceleration of each station (m/s^2, down +), gravity excluded.
    pub accel_m_s2: [f64; MAGNETS],
    pub current_a: [f64; MAGNETS],
    /// The bogie's lateral place and yaw relative to its rails (on a
    /// girder, to the line through the rails' lateral places under the
    /// front and the rear magnets).
    pub lateral_m: f64,
    pub yaw_rad: f64,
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
    /// The model's data, its anchors and the present step's coil drive:
    /// all that an evaluation of the model reads.
    ev: Evaluator,
    x: StateVec,
    t: f64,
    inputs: PlantInputs,
    /// The truth at the present state, built on first request after each
    /// step (most scans read only [`Plant::sensed`]).
    truth: OnceCell<Truth>,
    contacts: ContactLog,
    /// Which magnets were on the rail at the end of the last step.
    on_rail: [bool; MAGNETS],
    /// What the sensors see now, worked out with each step.
    sensed: SensedState,
    /// The magnets' forces and the state derivative at the present state,
    /// valid until it changes. The derivative's mechanical part (rates and
    /// accelerations) does not depend on the inputs, so it serves both the
    /// truth and the next step's first stage, whose coil part is worked out
    /// anew under that step's inputs.
    now: Evaluation,
    /// Coils whose circuit is open (fault injection): no current flows.
    coil_open: [bool; MAGNETS],
    /// The girder, when the bogie runs along one.
    girder: Option<Box<GirderPart>>,
}

/// The girder's part of the plant: its data, its state, and at the present
/// state its rates (the next step's first stage) and the rail under the stations.
#[derive(Debug, Clone)]
struct GirderPart {
    lanes: GirderLanes,
    g: GirderVec,
    dg: GirderVec,
    under: Under,
    /// The beam under the front magnets (a new one clears its slot).
    front_beam: i64,
    /// A step's stage states and `k2 + k3`, kept between steps so that a
    /// step neither copies nor clears half a kilobyte per vector.
    work: GirderWork,
}

#[derive(Debug, Clone)]
struct GirderWork {
    g1: GirderVec,
    g2: GirderVec,
    g3: GirderVec,
    middle: GirderVec,
    /// The present stage's rate, and its rail.
    k: GirderVec,
    under: Under,
}

/// The width of the magnets' arrays on the hot path: the six magnets padded
/// to eight, two AVX2 registers (four SSE2 ones) with no remainder. The two
/// extra lanes are stations at the centre of gravity (no stagger, no mode
/// shape) that carry no current: evaluated along, never summed.
const LANES: usize = 8;

/// The model's data laid out for the hot path: the magnets' places padded to
/// [`LANES`], the weights of each magnet's downward force in the generalized
/// forces (model.rs: 1 on heave, y on roll, -x on pitch, the mode shape on
/// each mode), and the coefficients of the accelerations (reciprocal
/// inertias: multiplications, not divisions).
/// Its arrays are whole cache lines from an aligned start (the scalar last).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Layout {
    x_m: [f64; LANES],
    y_m: [f64; LANES],
    stagger_m: [f64; LANES],
    mode_shape: [[f64; LANES]; MAX_MODES],
    /// Row i: magnet i's weights on [heave, roll, pitch, mode 1..4, (unused)].
    down_weights: [[f64; GENERALIZED_DOWN]; MAGNETS],
    rates: VerticalRates,
    /// 1 / the inertia about z (1 / (kg m^2)).
    inv_yaw_inertia: f64,
}

/// The coefficients of each lane of the vertical group's acceleration,
/// `q'' = stiffness q + damping q' + force_scale Q` for the lane's
/// generalized force Q. The rigid lanes only scale Q, by 1 / inertia (the
/// heave lane's 1 / mass comes with each evaluation: a payload changes it).
/// The modes' lanes are Eq. 4.14, `q'' = -w^2 q - 2 zeta w q' + Psi^T F`.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct VerticalRates {
    force_scale: [f64; GENERALIZED_DOWN],
    stiffness: [f64; GENERALIZED_DOWN],
    damping: [f64; GENERALIZED_DOWN],
}

/// Heave, roll, pitch and the mode slots, padded to eight lanes: the
/// vertical group of the state.
const GENERALIZED_DOWN: usize = 8;

impl Layout {
    fn new(m: &BogieModel) -> Self {
        let mut l = Self {
            inv_yaw_inertia: 1.0 / m.inertia_yaw_kg_m2,
            x_m: [0.0; LANES],
            y_m: [0.0; LANES],
            stagger_m: [0.0; LANES],
            mode_shape: [[0.0; LANES]; MAX_MODES],
            down_weights: [[0.0; GENERALIZED_DOWN]; MAGNETS],
            rates: VerticalRates {
                force_scale: [0.0; GENERALIZED_DOWN],
                stiffness: [0.0; GENERALIZED_DOWN],
                damping: [0.0; GENERALIZED_DOWN],
            },
        };
        let r = &mut l.rates;
        r.force_scale[1] = 1.0 / m.inertia_roll_kg_m2;
        r.force_scale[2] = 1.0 / m.inertia_pitch_kg_m2;
        for k in 0..MAX_MODES {
            let w = m.mode_omega_rad_s[k];
            r.force_scale[MODE + k] = 1.0;
            r.stiffness[MODE + k] = -w * w;
            r.damping[MODE + k] = -2.0 * m.mode_damping_ratio * w;
        }
        for i in 0..MAGNETS {
            l.x_m[i] = m.magnet_x_m[i];
            l.y_m[i] = m.magnet_y_m[i];
            l.stagger_m[i] = m.stagger_m[i];
            l.down_weights[i][..3].copy_from_slice(&[1.0, m.magnet_y_m[i], -m.magnet_x_m[i]]);
            for k in 0..MAX_MODES {
                l.mode_shape[k][i] = m.mode_shape[k][i];
                l.down_weights[i][3 + k] = m.mode_shape[k][i];
            }
        }
        l
    }

    /// Station i's downward displacement less `rail` for the vertical group
    /// at `x[at..]` (positions, rates or accelerations): row i of the output
    /// matrix of Eq. 4.10 / 4.18. Rigid part and modal part apart, each a
    /// shallow tree of fused multiply-adds, then summed: a short dependency
    /// chain per stage.
    #[inline(always)]
    fn vertical(&self, x: &StateVec, at: usize, i: usize, rail: f64) -> f64 {
        let (q, ms) = (|k: usize| x[at + k], &self.mode_shape);
        let modal = ms[0][i].mul_add(q(MODE), ms[1][i] * q(MODE + 1))
            + ms[2][i].mul_add(q(MODE + 2), ms[3][i] * q(MODE + 3));
        q(1).mul_add(self.y_m[i], (-q(2)).mul_add(self.x_m[i], q(0) - rail)) + modal
    }
}

/// All magnets at one instant, one array per quantity (so the loops over
/// magnets are straight and vectorizable). Nothing here depends on the
/// inputs, so the evaluation at the start of a step serves every input.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct Forces {
    gap_m: [f64; LANES],
    gap_rate_m_s: [f64; LANES],
    /// Offset from the rail's centre line, stagger included.
    lateral_offset_m: [f64; LANES],
    /// 1 / the gap the laws are evaluated at (held at the force floor).
    inv_law_gap: [f64; LANES],
    current_a: [f64; LANES],
    lift_n: [f64; LANES],
    /// Lateral force on the magnet plus eddy damping (N, +y).
    lateral_n: [f64; LANES],
    /// The skid's sliding friction on the rail while it bears (N, +y).
    skid_friction_n: [f64; LANES],
    /// Net downward force on the bogie at this station: contacts less lift.
    down_force_n: [f64; LANES],
    flux_density_t: [f64; LANES],
    inductance_h: [f64; LANES],
    /// 1 / L: the coils multiply.
    inv_inductance_per_h: [f64; LANES],
    /// How far each magnet's state lies from its anchor (see `refresh_anchors`).
    anchor_distance: [f64; LANES],
}

impl Plant {
    pub fn new(model: BogieModel, config: PlantConfig) -> Self {
        let mut x = StateVec::default();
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
                x[LATERAL] = lateral_m;
                x[CURRENT..CURRENT + MAGNETS].copy_from_slice(&current_a);
            }
        }
        let levitated = matches!(config.initial, InitialState::Levitated { .. });
        let girder = config.disturbances.track.map(|track| {
            let lanes = GirderLanes::new(
                &model.girder,
                &GirderModel::new(&model.girder, model.pole_length_m, track.roll_lateral),
                &track,
                &model.magnet_x_m,
                &model.magnet_y_m,
            );
            Box::new(GirderPart {
                front_beam: lanes.front_beam(0.0),
                lanes,
                g: GirderVec::ZERO,
                dg: GirderVec::ZERO,
                under: Under::default(),
                work: GirderWork {
                    g1: GirderVec::ZERO,
                    g2: GirderVec::ZERO,
                    g3: GirderVec::ZERO,
                    middle: GirderVec::ZERO,
                    k: GirderVec::ZERO,
                    under: Under::default(),
                },
            })
        });
        let first_anchor = model.magnet.anchor(x[0].max(model.force_floor_gap_m), 0.0);
        let step_s = config.period_s / config.substeps as f64;
        let payload_kg = config.disturbances.payload_step.map_or(0.0, |p| p.mass_kg);
        let inv_mass = [1.0 / model.mass_kg, 1.0 / (model.mass_kg + payload_kg)];
        let mut plant = Self {
            ev: Evaluator {
                layout: Layout::new(&model),
                model,
                config,
                drive: CoilDrive::default(),
                anchors: AnchorBank::filled(&first_anchor),
                step_s,
                inv_mass,
            },
            x,
            t: 0.0,
            inputs: PlantInputs::default(),
            truth: OnceCell::new(),
            contacts: ContactLog::default(),
            on_rail: [false; MAGNETS],
            sensed: SensedState::default(),
            now: Evaluation::default(),
            coil_open: [false; MAGNETS],
            girder,
        };
        plant.ev.hold(plant.t, &mut plant.x);
        if levitated {
            // Anchors at the start, for the iteration.
            plant.refresh_forces();
            plant.settle_flexible_modes();
        }
        if plant.girder.is_some() {
            plant.settle_girder(levitated);
        }
        plant.changed_outside_a_step();
        plant
    }

    /// Sets the girder to its static deflection under the bogie where it
    /// starts (`w^2 q = Q`), and the bogie down with it, so that its mean gap
    /// stays what the initial state says (levitated: the forces depend on the
    /// gaps, so by fixed-point iteration; resting on its skids: under equal
    /// shares of its weight, which the stiff skids would not let an iteration find).
    fn settle_girder(&mut self, levitated: bool) {
        let heave_at_rest = self.x[VERTICAL];
        let share_n = self.ev.model.mass_kg * self.ev.model.gravity_m_s2 / MAGNETS as f64;
        for _ in 0..if levitated { 30 } else { 1 } {
            let part = self.girder.as_deref_mut().expect("a girder");
            part.lanes.under(self.t, &part.g, &mut part.under);
            let down = if levitated {
                let f = self.ev.forces_on(&part.under, self.t, &self.x);
                std::array::from_fn(|i| -f.down_force_n[i])
            } else {
                [share_n; MAGNETS]
            };
            part.lanes
                .settle(&part.under, &down, &[0.0; MAGNETS], &mut part.g);
            part.lanes.under(self.t, &part.g, &mut part.under);
            let mean_m = part.under.rail_m[..MAGNETS].iter().sum::<f64>() / MAGNETS as f64;
            self.x[VERTICAL] = heave_at_rest + mean_m;
            if levitated {
                self.refresh_forces();
                self.settle_flexible_modes();
            }
        }
    }

    /// Sets the flexible modes to their static deflection under the present
    /// magnet forces (Eq. 4.14 with q'' = q' = 0, `w^2 q = Psi^T F`), by fixed-point
    /// iteration since the forces depend on the deflected gaps. A levitated
    /// start then does not ring the modes.
    fn settle_flexible_modes(&mut self) {
        for _ in 0..50 {
            let ev = &self.ev;
            let forces = match self.girder.as_deref_mut() {
                None => ev.forces(self.t, &self.x),
                Some(part) => {
                    part.lanes.under(self.t, &part.g, &mut part.under);
                    ev.forces_on(&part.under, self.t, &self.x)
                }
            };
            let mut dx = StateVec::default();
            let under = self.girder.as_deref().map_or(Under::default(), |p| p.under);
            match self.girder.as_deref() {
                None => ev.mechanics::<Rigid>(self.t, &self.x, &forces, &(), &mut dx),
                Some(_) => ev.mechanics::<GirderLanes>(self.t, &self.x, &forces, &under, &mut dx),
            }
            for k in 0..self.ev.model.modes {
                let w2 = self.ev.model.mode_omega_rad_s[k].powi(2);
                self.x[MODE + k] += dx[VERTICAL_RATE + MODE + k] / w2;
            }
        }
    }

    pub fn model(&self) -> &BogieModel {
        &self.ev.model
    }

    pub fn config(&self) -> &PlantConfig {
        &self.ev.config
    }

    pub fn time_s(&self) -> f64 {
        self.t
    }

    /// The true state of the bogie now (built on the first call after a step).
    pub fn truth(&self) -> &Truth {
        self.truth.get_or_init(|| self.build_truth())
    }

    /// The part of the present state the sensors read (see [`SensedState`]).
    pub fn sensed(&self) -> &SensedState {
        &self.sensed
    }

    pub fn contacts(&self) -> &ContactLog {
        &self.contacts
    }

    /// Opens (or closes again) magnet `i`'s coil circuit (0-based): an open
    /// coil carries no current from now on, whatever its amplifier or an
    /// ideal current source asks for.
    pub fn set_coil_open(&mut self, i: usize, open: bool) {
        self.coil_open[i] = open;
        if open {
            self.x[CURRENT + i] = 0.0;
            self.changed_outside_a_step();
        }
    }

    /// The inputs held now.
    pub fn inputs(&self) -> &PlantInputs {
        &self.inputs
    }

    /// Sets the inputs held over the following control periods.
    pub fn set_inputs(&mut self, inputs: &PlantInputs) {
        self.inputs = *inputs;
        if self.ev.config.drive == Drive::IdealCurrent {
            // The truth stays the last step's: the new currents act from
            // the next step's first stage on.
            self.truth();
            for i in 0..MAGNETS {
                // An open coil carries none, whatever the source asks for.
                self.x[CURRENT + i] = if self.coil_open[i] {
                    0.0
                } else {
                    inputs.current_command_a[i]
                };
            }
            // The next step's first stage starts from the forces at these currents.
            self.refresh_forces();
        }
    }

    /// Advances the plant by one control period.
    pub fn advance(&mut self) {
        if self.girder.is_some() {
            vectorized(Advance::<GirderLanes>(self, std::marker::PhantomData));
        } else {
            vectorized(Advance::<Rigid>(self, std::marker::PhantomData));
        }
    }

    #[inline(always)]
    fn advance_with<T: Tier, R: Rail>(&mut self) {
        for _ in 0..self.ev.config.substeps {
            self.rk4_step::<T, R>(self.ev.step_s);
        }
        self.stepped();
    }

    #[inline(always)]
    fn rk4_step<T: Tier, R: Rail>(&mut self, h: f64) {
        let t = self.t;
        let x0 = self.x;
        self.ev.drive = self.coil_drive();
        // The first stage's forces and mechanics are the present ones (the
        // last step's last stage, or refresh_forces, left them in `now`);
        // only the coils see the new inputs.
        let mut k1 = self.now.dx;
        k1[CURRENT..CURRENT + LANES].copy_from_slice(&self.ev.coils(&self.now.forces).1);
        let x1 = axpy(&x0, 0.5 * h, &k1);
        let (mut x2, mut x3, mut middle) = (
            StateVec::default(),
            StateVec::default(),
            StateVec::default(),
        );
        let Self {
            ev,
            now,
            sensed,
            x,
            girder,
            ..
        } = self;
        let ev = &*ev;
        let mut rail = R::start_step(R::part(girder), h);
        macro_rules! stage {
            ($t:expr, $x:expr, $out:expr, $end:expr, $n:expr) => {{
                let work = Stage::<R> {
                    ev,
                    t: $t,
                    x: $x,
                    x0: &x0,
                    h,
                    k1: &k1,
                    middle: &mut middle,
                    out: $out,
                    end: $end,
                    rail: R::stage(&mut rail, $n),
                };
                // SAFETY: the callers run in tier `T` (Advance).
                unsafe { T::run(work) }
            }};
        }
        stage!(t + 0.5 * h, &x1, &mut x2, StageEnd::Second, 1);
        stage!(t + 0.5 * h, &x2, &mut x3, StageEnd::Third, 2);
        // The last stage also ends the step (Evaluator::end_of_step) and
        // evaluates the model there, into `now` (the next step's first
        // stage) and `sensed`.
        stage!(t + h, &x3, x, StageEnd::Last(now, sensed), 3);
        R::end_step(rail, t + h);
        self.t = t + h;
        self.refresh_anchors();
    }

    /// The forces and the derivative at the present state, then new anchors
    /// where it has moved away from them. Outside a step, in the build's
    /// baseline tier: at the start, and when a fault or an ideal current
    /// source changes the state.
    fn refresh_forces(&mut self) {
        match self.girder.as_deref_mut() {
            None => self.now = self.ev.evaluate(self.t, &self.x),
            Some(part) => {
                self.now = self.ev.evaluate_on(
                    &part.lanes,
                    self.t,
                    &self.x,
                    &part.g,
                    &mut part.under,
                    &mut part.dg,
                );
            }
        }
        self.refresh_anchors();
    }

    /// After the state changed outside a step (at the start, a coil
    /// opened): its forces, what the sensors see, and the step's bookkeeping.
    fn changed_outside_a_step(&mut self) {
        self.refresh_forces();
        self.sensed = match self.girder.as_deref() {
            None => self.ev.sensed(&self.x, &self.now),
            Some(part) => self
                .ev
                .sensed_on(&part.lanes, &part.under, &self.x, &self.now),
        };
        self.stepped();
    }

    /// The amplifiers' inputs and state for the step about to be taken,
    /// padded to the hot path's lanes. A disabled amplifier's coil
    /// freewheels through its diodes: it sees the bus against the sign its
    /// current has at the start of the step, for the whole step.
    #[inline(always)]
    fn coil_drive(&self) -> CoilDrive {
        let m = &self.ev.model;
        let mut d = CoilDrive::default();
        for i in 0..MAGNETS {
            let current = self.x[CURRENT + i];
            // 1, -1 or 0 (for either zero), by two single selects.
            let sign =
                (if current > 0.0 { 1.0 } else { 0.0 }) - (if current < 0.0 { 1.0 } else { 0.0 });
            d.command_a[i] = self.inputs.current_command_a[i];
            if self.inputs.amplifier_enabled[i] {
                d.gain_v_per_a[i] = m.amplifier_gain_v_per_a;
            } else {
                d.freewheel_v[i] = -m.bus_voltage_v * sign;
                d.freewheels[i] = if self.ev.config.drive == Drive::Amplifier {
                    1.0
                } else {
                    0.0
                };
            }
            d.conducts[i] = if self.coil_open[i] { 0.0 } else { 1.0 };
        }
        d
    }

    /// Takes a new anchor for each magnet whose present state lies too far
    /// from its own (the present evaluation stays valid: its series reach
    /// farther). One test for all magnets; most steps need no new anchor.
    #[inline(always)]
    fn refresh_anchors(&mut self) {
        let f = &self.now.forces;
        if any_lane(&f.anchor_distance, |d| d > ANCHOR_REFRESH) {
            for i in 0..LANES {
                if f.anchor_distance[i] > ANCHOR_REFRESH {
                    let law_gap_m = larger(f.gap_m[i], self.ev.model.force_floor_gap_m);
                    let anchor = self
                        .ev
                        .model
                        .magnet
                        .anchor(law_gap_m, f.lateral_offset_m[i]);
                    self.ev.anchors.set(i, &anchor);
                }
            }
        }
    }

    /// The coordinates (`rates` false) or their rates out of `x`.
    fn coords(x: &StateVec, rates: bool) -> Coords {
        let (v, l) = if rates {
            (VERTICAL_RATE, LATERAL_RATE)
        } else {
            (VERTICAL, LATERAL)
        };
        let mut c = Coords {
            heave: x[v],
            roll: x[v + 1],
            pitch: x[v + 2],
            lateral: x[l],
            yaw: x[l + 1],
            modal: [0.0; MAX_MODES],
        };
        c.modal.copy_from_slice(&x[v + MODE..v + MODE + MAX_MODES]);
        c
    }

    /// After a step (whose last stage worked out what the sensors see) or
    /// a change of state outside one: the old truth is gone, and new rail
    /// contacts are counted.
    #[inline(always)]
    fn stepped(&mut self) {
        self.truth.take();
        for i in 0..MAGNETS {
            let on_rail = self.sensed.gap_m[i] < 0.0;
            if on_rail && !self.on_rail[i] {
                self.contacts.rail_contacts[i] += 1;
                self.contacts.first_rail_contact_s.get_or_insert(self.t);
            }
            self.on_rail[i] = on_rail;
        }
    }

    /// The truth at the present state.
    fn build_truth(&self) -> Truth {
        let (voltage, _) = self.ev.coils(&self.now.forces);
        let accel_m_s2 = self.sensed.accel_m_s2;
        let (f, m, d, t, dx) = (
            &self.now.forces,
            &self.ev.model,
            &self.ev.config.disturbances,
            self.t,
            &self.now.dx,
        );
        Truth {
            time_s: t,
            position: Self::coords(&self.x, false),
            velocity: Self::coords(&self.x, true),
            acceleration: Self::coords(dx, true),
            rail_m: d.rail_m(t).0,
            wind_force_n: d.wind_force_n(t),
            girder: self
                .girder
                .as_deref()
                .map(|part| GirderTruth::new(&part.lanes, t, &part.g, &part.under)),
            magnets: std::array::from_fn(|i| MagnetTruth {
                gap_m: f.gap_m[i],
                gap_rate_m_s: f.gap_rate_m_s[i],
                lateral_offset_m: f.lateral_offset_m[i],
                current_a: f.current_a[i],
                force_z_n: f.lift_n[i],
                force_y_n: f.lateral_n[i],
                flux_density_t: f.flux_density_t[i],
                coil_voltage_v: voltage[i],
                inductance_h: f.inductance_h[i],
                accel_m_s2: accel_m_s2[i],
                on_skid: m.on_skid(f.gap_m[i]),
                on_rail: self.on_rail[i],
            }),
        }
    }
}

/// What one evaluation of the model reads: the plant's fixed data, its
/// anchors and the present step's [`CoilDrive`]. A field of the plant apart
/// from the evaluation it writes, so that the evaluation at the end of a
/// step goes straight into the plant (no copy of a kilobyte each step).
#[derive(Debug, Clone)]
struct Evaluator {
    model: BogieModel,
    config: PlantConfig,
    layout: Layout,
    /// Where each magnet's laws were last evaluated exactly; evaluations in
    /// between expand around it (MagnetModel::points_near), which keeps the
    /// transcendental functions off the hot path.
    anchors: AnchorBank<LANES>,
    /// What each amplifier does over the present step (see [`CoilDrive`]).
    drive: CoilDrive,
    /// One RK4 step: the control period over the substeps (divided once,
    /// not at the head of every step's chain).
    step_s: f64,
    /// 1 / the mass without and with the payload step's mass (divided
    /// once, not in every evaluation).
    inv_mass: [f64; 2],
}

impl Evaluator {
    /// Every magnet's gap, gap rate, offset from its rail (stagger included)
    /// and offset rate in state `x` at time `t` (the rail displaced by the gap
    /// variation): the output matrix of Eq. 4.10 / 4.18 applied to the coordinates.
    #[inline(always)]
    fn stations_at<R: Rail>(&self, t: f64, x: &StateVec, under: &R::Under) -> Stations {
        let l = &self.layout;
        let (rail_m, rail_rate) = self.config.disturbances.rail_m(t);
        let mut s = Stations::default();
        for i in 0..LANES {
            let xi = l.x_m[i];
            s.gap_m[i] = l.vertical(x, VERTICAL, i, R::vertical(under, i, rail_m));
            s.gap_rate_m_s[i] =
                l.vertical(x, VERTICAL_RATE, i, R::vertical_rate(under, i, rail_rate));
            s.lateral_offset_m[i] =
                R::lateral(under, i, x[YAW].mul_add(xi, x[LATERAL] + l.stagger_m[i]));
            s.lateral_rate_m_s[i] =
                R::lateral_rate(under, i, x[YAW_RATE].mul_add(xi, x[LATERAL_RATE]));
        }
        s
    }

    /// Every magnet's forces at state `x` and time `t`: force laws with
    /// saturation, eddy damping, contacts (the coil comes in `derivative`).
    #[inline(always)]
    fn forces(&self, t: f64, x: &StateVec) -> Forces {
        self.laws(x, &self.stations_at::<Rigid>(t, x, &()))
    }

    /// [`Self::forces`] under the rail of a girder.
    #[inline(always)]
    fn forces_on(&self, under: &Under, t: f64, x: &StateVec) -> Forces {
        self.laws(x, &self.stations_at::<GirderLanes>(t, x, under))
    }

    /// The forces of [`Self::forces`] at stations already worked out.
    #[inline(always)]
    fn laws(&self, x: &StateVec, s: &Stations) -> Forces {
        let m = &self.model;
        let mm = &m.magnet;
        let (gap_m, gap_rate_m_s) = (s.gap_m, s.gap_rate_m_s);
        let mut law_gap_m = [0.0; LANES];
        for i in 0..LANES {
            law_gap_m[i] = larger(gap_m[i], m.force_floor_gap_m);
        }
        let points = mm.points_near(&self.anchors, &law_gap_m, &s.lateral_offset_m);
        // Every array is filled lane by lane in straight loops, and the
        // struct is built once at the end (no default to overwrite).
        let mut current_a = [0.0; LANES];
        current_a.copy_from_slice(&x[CURRENT..CURRENT + LANES]);
        let mut unsaturated_b = [0.0; LANES];
        for i in 0..LANES {
            unsaturated_b[i] = mm.flux_density_at(&points.get(i), current_a[i]);
        }
        let saturation = mm.saturation_factors(&unsaturated_b);
        let mut lift_n = [0.0; LANES];
        let mut lateral_n = [0.0; LANES];
        let mut flux_density_t = [0.0; LANES];
        let mut down_force_n = [0.0; LANES];
        let mut skid_friction_n = [0.0; LANES];
        for i in 0..LANES {
            let point = points.get(i);
            let current = current_a[i];
            // Force goes as B^2 (Eq. 2.57): saturation lowers it by the factor squared.
            let force_factor = saturation[i] * saturation[i];
            lift_n[i] = mm.lift_at(&point, current) * force_factor;
            lateral_n[i] = (-m.eddy_lateral_damping_n_s_per_m).mul_add(
                s.lateral_rate_m_s[i],
                mm.lateral_at(&point, current) * force_factor,
            );
            flux_density_t[i] = unsaturated_b[i] * saturation[i];
            // One-sided contacts: the skid pushes up past the resting gap,
            // the rail pushes down past zero; neither ever pulls.
            let (gap, rate) = (gap_m[i], gap_rate_m_s[i]);
            let skid = m
                .skid_stiffness_n_per_m
                .mul_add(gap - m.resting_gap_m, m.skid_damping_n_s_per_m * rate);
            let rail = (-m.rail_stiffness_n_per_m).mul_add(gap, -m.rail_damping_n_s_per_m * rate);
            // Each a single select (a nested one would stop the vectorizer).
            let (skid_pushes_n, rail_pushes_n) = (larger(skid, 0.0), larger(rail, 0.0));
            let skid_up_n = if gap > m.resting_gap_m {
                skid_pushes_n
            } else {
                0.0
            };
            let rail_down_n = if gap < 0.0 { rail_pushes_n } else { 0.0 };
            down_force_n[i] = rail_down_n - skid_up_n - lift_n[i];
            // A bearing skid resists sliding across the rail: regularized
            // Coulomb friction, viscous up to mu N (N its normal force).
            let friction_limit_n = m.skid_friction_coefficient * skid_up_n;
            skid_friction_n[i] = smaller(
                larger(
                    -m.skid_friction_damping_n_s_per_m * s.lateral_rate_m_s[i],
                    -friction_limit_n,
                ),
                friction_limit_n,
            );
        }
        Forces {
            gap_m,
            gap_rate_m_s,
            lateral_offset_m: s.lateral_offset_m,
            inv_law_gap: points.inv_gap,
            current_a,
            lift_n,
            lateral_n,
            skid_friction_n,
            down_force_n,
            flux_density_t,
            inductance_h: points.inductance_h,
            anchor_distance: points.anchor_distance,
            inv_inductance_per_h: points.inv_inductance_per_h,
        }
    }

    /// The voltage each amplifier puts on its coil, and each coil current's
    /// rate, under the present step's [`CoilDrive`] (all lanes, arithmetic
    /// only: one straight vectorized pass).
    #[inline(always)]
    fn coils(&self, f: &Forces) -> ([f64; LANES], [f64; LANES]) {
        let m = &self.model;
        let d = &self.drive;
        let mut voltage = [0.0; LANES];
        let mut rate = [0.0; LANES];
        if self.config.drive == Drive::IdealCurrent {
            return (voltage, rate);
        }
        let bus = m.bus_voltage_v;
        for i in 0..LANES {
            let current = f.current_a[i];
            // Enabled, the amplifier drives (gain 0 and no freewheel
            // voltage otherwise): at most one of the two terms is nonzero.
            let driven = smaller(
                larger(d.gain_v_per_a[i] * (d.command_a[i] - current), -bus),
                bus,
            );
            voltage[i] = driven + d.freewheel_v[i];
            // Eq. 4.22 with the sign of ERRATA.md: L dI/dt = V - R I + L I z'/z.
            let r = (-m.coil_resistance_ohm).mul_add(current, voltage[i])
                * f.inv_inductance_per_h[i]
                + current * (f.gap_rate_m_s[i] * f.inv_law_gap[i]);
            rate[i] = r * d.conducts[i];
        }
        (voltage, rate)
    }

    /// [`Self::sensed`] on a girder: the lasers read the bogie's place
    /// relative to the rails that moved sideways under it.
    #[inline(always)]
    fn sensed_on(
        &self,
        lanes: &GirderLanes,
        under: &Under,
        x: &StateVec,
        e: &Evaluation,
    ) -> SensedState {
        let mut s = self.sensed(x, e);
        (s.lateral_m, s.yaw_rad) = lanes.relative_lateral(under, x[LATERAL], x[YAW]);
        s
    }

    /// What the sensors see in state `x`, evaluated as `e`.
    #[inline(always)]
    fn sensed(&self, x: &StateVec, e: &Evaluation) -> SensedState {
        let f = &e.forces;
        let six = |lanes: &[f64; LANES]| -> [f64; MAGNETS] { std::array::from_fn(|i| lanes[i]) };
        // Each station's vertical acceleration: the output matrix of
        // `stations_at` on the accelerations.
        let accel_m_s2 =
            std::array::from_fn(|i| self.layout.vertical(&e.dx, VERTICAL_RATE, i, 0.0));
        SensedState {
            gap_m: six(&f.gap_m),
            gap_rate_m_s: six(&f.gap_rate_m_s),
            flux_density_t: six(&f.flux_density_t),
            accel_m_s2,
            current_a: six(&f.current_a),
            lateral_m: x[LATERAL],
            yaw_rad: x[YAW],
        }
    }

    /// What the end of a step does to its state `x` at `t` (started from
    /// `x0`) before it is evaluated: a disabled amplifier's diodes stop
    /// conducting when the current reaches zero, so the decay never
    /// overshoots into the other sign; and the holds of [`Self::hold`]. (An
    /// open coil's current stays at the zero `Plant::set_coil_open` gave
    /// it: its rate is multiplied by `CoilDrive::conducts`, and an ideal
    /// current source's command does not reach it, see `Plant::set_inputs`.)
    #[inline(always)]
    fn end_of_step(&self, t: f64, x0: &StateVec, x: &mut StateVec) {
        let d = &self.drive;
        for i in 0..MAGNETS {
            let (before, after) = (x0[CURRENT + i], x[CURRENT + i]);
            // Masks and one select: the loop stays vectorized.
            let crossed = (before == 0.0) | (after.is_sign_negative() != before.is_sign_negative());
            let stopped = (d.freewheels[i] == 1.0) & crossed;
            x[CURRENT + i] = if stopped { 0.0 } else { after };
        }
        self.hold(t, x);
    }

    /// While a lateral release test holds the bogie, its lateral position is
    /// fixed at the offset and its yaw at zero.
    #[inline(always)]
    fn hold(&self, t: f64, x: &mut StateVec) {
        if let Some(offset) = self.config.disturbances.lateral_hold_m(t) {
            x[LATERAL] = offset;
            x[YAW] = 0.0;
            x[LATERAL_RATE] = 0.0;
            x[YAW_RATE] = 0.0;
        }
    }

    /// One evaluation of the model at time `t` and state `x` (anchors as
    /// they are): the magnets' forces and the state derivative, the coils
    /// under the present step's [`CoilDrive`]. Each RK4 step takes four.
    #[inline(always)]
    fn evaluate(&self, t: f64, x: &StateVec) -> Evaluation {
        self.evaluate_on(&Rigid, t, x, &(), &mut (), &mut ())
    }

    /// [`Self::evaluate`] on rail `rail` in its state `g`: also the rail
    /// under the stations and its rates, written into `under` and `dg`.
    #[inline(always)]
    fn evaluate_on<R: Rail>(
        &self,
        rail: &R,
        t: f64,
        x: &StateVec,
        g: &R::State,
        under: &mut R::Under,
        dg: &mut R::State,
    ) -> Evaluation {
        // Built in place in a local (which nothing else can reach, so the
        // loops writing it vectorize), returned straight into the caller's.
        rail.under(t, g, under);
        let under = &*under;
        let forces = self.laws(x, &self.stations_at::<R>(t, x, under));
        let mut dx = StateVec::default();
        self.mechanics::<R>(t, x, &forces, under, &mut dx);
        dx[CURRENT..CURRENT + LANES].copy_from_slice(&self.coils(&forces).1);
        rail.rates(g, under, &forces, dg);
        Evaluation { forces, dx }
    }

    /// The rates and accelerations of the coordinates (the derivative but
    /// for the coil currents) at time `t` given the magnets' forces there,
    /// written into `dx` (its coil part left as it was).
    #[inline(always)]
    fn mechanics<R: Rail>(
        &self,
        t: f64,
        x: &StateVec,
        f: &Forces,
        under: &R::Under,
        dx: &mut StateVec,
    ) {
        let m = &self.model;
        let d = &self.config.disturbances;
        let payload_kg = d.payload_kg(t);
        let mass = m.mass_kg + payload_kg;
        // Generalized forces of the downward forces (heave, roll, pitch, modes),
        // magnet by magnet, all of them at once.
        // Summed as a tree over the magnets (pairs, then the pairs' sums):
        // half the dependency chain of a running sum. Gravity comes in as a
        // vector too (0 but on heave): a special lane would split the loop.
        let (wt, fd) = (&self.layout.down_weights, &f.down_force_n);
        let mut gravity = [0.0; GENERALIZED_DOWN];
        gravity[0] = mass * m.gravity_m_s2;
        let mut down = [0.0; GENERALIZED_DOWN];
        for j in 0..GENERALIZED_DOWN {
            down[j] = (wt[0][j].mul_add(fd[0], wt[1][j] * fd[1])
                + wt[2][j].mul_add(fd[2], wt[3][j] * fd[3]))
                + wt[4][j].mul_add(fd[4], wt[5][j].mul_add(fd[5], gravity[j]));
        }
        // The lateral forces at each station: the magnet's and its skid's.
        let mut fl = [0.0; MAGNETS];
        for (i, total) in fl.iter_mut().enumerate() {
            *total = f.lateral_n[i] + f.skid_friction_n[i];
        }
        let x_m = &m.magnet_x_m;
        let wind_n = R::wind_n(under, d.wind_force_n(t));
        let lateral_f = ((fl[0] + fl[1]) + (fl[2] + fl[3])) + ((fl[4] + fl[5]) + wind_n);
        let yaw_t = (x_m[0].mul_add(fl[0], x_m[1] * fl[1]) + x_m[2].mul_add(fl[2], x_m[3] * fl[3]))
            + x_m[4].mul_add(fl[4], x_m[5] * fl[5]);
        let inv_mass = self.inv_mass[usize::from(payload_kg != 0.0)];
        let r = &self.layout.rates;
        // The vertical group: rates, then accelerations lane by lane (Eq.
        // 4.12-4.14; each lane's coefficients in `Layout::rates`).
        let mut scale = r.force_scale;
        scale[0] = inv_mass;
        for j in 0..GENERALIZED_DOWN {
            let (q, v) = (x[VERTICAL + j], x[VERTICAL_RATE + j]);
            dx[VERTICAL + j] = v;
            // The generalized force last: the stage's chain waits on it alone.
            dx[VERTICAL_RATE + j] =
                down[j].mul_add(scale[j], r.stiffness[j].mul_add(q, r.damping[j] * v));
        }
        if d.lateral_hold_m(t).is_none() {
            dx[LATERAL] = x[LATERAL_RATE];
            dx[YAW] = x[YAW_RATE];
            dx[LATERAL_RATE] = lateral_f * inv_mass;
            dx[YAW_RATE] = yaw_t * self.layout.inv_yaw_inertia;
        } else {
            dx[LATERAL] = 0.0;
            dx[YAW] = 0.0;
            dx[LATERAL_RATE] = 0.0;
            dx[YAW_RATE] = 0.0;
        }
    }
}

/// The rail the stations are measured from: the bench's rigid rail (moved
/// only by the gap variation) or the girder (girder.rs), with its own state
/// integrated in the same RK4 steps. The rigid rail has no state and adds
/// no work: the plant without a girder runs the code it ran before the
/// girder came, to the bit.
trait Rail: Sized {
    /// The rail's own state, and its rate (the girder's modes).
    type State: Copy;
    /// What an evaluation makes of the rail under the stations.
    type Under: Copy + Default;
    /// The plant's part that holds the rail's state (the girder's).
    type Part<'a>;
    /// One step's states of the rail (RK4's stages).
    type Step<'a>;
    /// What one stage reads and writes of them.
    type Stage<'a>;

    fn part(girder: &mut Option<Box<GirderPart>>) -> Self::Part<'_>;
    fn start_step<'a>(part: Self::Part<'a>, h: f64) -> Self::Step<'a>;
    /// Stage `n` (1, 2, 3: the second, third and last) of the step.
    fn stage<'s>(step: &'s mut Self::Step<'_>, n: usize) -> Self::Stage<'s>;
    fn end_step(step: Self::Step<'_>, t: f64);
    /// The model at the stage's time `t` and the bogie's state `x` and the
    /// rail's state of the stage; the rail's rate (k) is kept by the stage.
    fn evaluate_stage(
        stage: &mut Self::Stage<'_>,
        ev: &Evaluator,
        t: f64,
        x: &StateVec,
    ) -> Evaluation;
    /// The second stage's rate `k2`: kept, and the third stage's state written out.
    fn second(stage: Self::Stage<'_>, h: f64);
    /// The third's `k3`: added to `k2`, and the last stage's state written out.
    fn third(stage: Self::Stage<'_>, h: f64);
    /// The last's `k4`: the step's end, its evaluation at the bogie's end
    /// state `end` (returned; the rail's kept) and what the sensors see there.
    fn finish(
        stage: Self::Stage<'_>,
        ev: &Evaluator,
        t: f64,
        h: f64,
        end: &StateVec,
        sensed: &mut SensedState,
    ) -> Evaluation;

    /// The rail under the stations at `t` in state `g`, into `under`.
    fn under(&self, t: f64, g: &Self::State, under: &mut Self::Under);
    /// Station i's rail, down, given the gap variation's `rail_m`.
    fn vertical(under: &Self::Under, i: usize, rail_m: f64) -> f64;
    fn vertical_rate(under: &Self::Under, i: usize, rail_rate_m_s: f64) -> f64;
    /// Station i's offset from its rail's centre line, given it from the rail at rest.
    fn lateral(under: &Self::Under, i: usize, offset_m: f64) -> f64;
    fn lateral_rate(under: &Self::Under, i: usize, rate_m_s: f64) -> f64;
    /// The lateral force on the bogie besides its magnets', given the gust's.
    fn wind_n(under: &Self::Under, gust_n: f64) -> f64;
    /// The rail's rates under the magnets' forces `f`, into `dg`.
    fn rates(&self, g: &Self::State, under: &Self::Under, f: &Forces, dg: &mut Self::State);
}

/// The bench's rail: rigid, still but for the gap variation.
struct Rigid;

impl Rail for Rigid {
    type State = ();
    type Under = ();
    type Part<'a> = ();
    type Step<'a> = ();
    type Stage<'a> = ();

    #[inline(always)]
    fn part(_: &mut Option<Box<GirderPart>>) {}
    #[inline(always)]
    fn start_step<'a>(_: Self::Part<'a>, _: f64) -> Self::Step<'a> {}
    #[inline(always)]
    fn stage(_: &mut (), _: usize) {}
    #[inline(always)]
    fn end_step(_: (), _: f64) {}
    #[inline(always)]
    fn evaluate_stage(_: &mut (), ev: &Evaluator, t: f64, x: &StateVec) -> Evaluation {
        ev.evaluate(t, x)
    }
    #[inline(always)]
    fn second(_: (), _: f64) {}
    #[inline(always)]
    fn third(_: (), _: f64) {}
    #[inline(always)]
    fn finish(
        _: (),
        ev: &Evaluator,
        t: f64,
        _: f64,
        end: &StateVec,
        sensed: &mut SensedState,
    ) -> Evaluation {
        let at_end = ev.evaluate(t, end);
        *sensed = ev.sensed(end, &at_end);
        at_end
    }
    #[inline(always)]
    fn under(&self, _: f64, _: &(), _: &mut ()) {}
    #[inline(always)]
    fn vertical(_: &(), _: usize, rail_m: f64) -> f64 {
        rail_m
    }
    #[inline(always)]
    fn vertical_rate(_: &(), _: usize, rail_rate_m_s: f64) -> f64 {
        rail_rate_m_s
    }
    #[inline(always)]
    fn lateral(_: &(), _: usize, offset_m: f64) -> f64 {
        offset_m
    }
    #[inline(always)]
    fn lateral_rate(_: &(), _: usize, rate_m_s: f64) -> f64 {
        rate_m_s
    }
    #[inline(always)]
    fn wind_n(_: &(), gust_n: f64) -> f64 {
        gust_n
    }
    #[inline(always)]
    fn rates(&self, _: &(), _: &(), _: &Forces, _: &mut ()) {}
}

/// What a girder stage reads and writes: its state (`work`'s g1, g2 or g3
/// for stages 1, 2, 3), the step's start `g` and its rates `dg` (`k1`),
/// which the last stage replaces by the step's end and its rates there.
struct GirderStage<'a> {
    lanes: &'a GirderLanes,
    work: &'a mut GirderWork,
    g: &'a mut GirderVec,
    dg: &'a mut GirderVec,
    under: &'a mut Under,
    n: usize,
}

impl Rail for GirderLanes {
    type State = GirderVec;
    type Under = Under;
    type Part<'a> = &'a mut GirderPart;
    type Step<'a> = &'a mut GirderPart;
    type Stage<'a> = GirderStage<'a>;

    #[inline(always)]
    fn part(girder: &mut Option<Box<GirderPart>>) -> &mut GirderPart {
        girder.as_deref_mut().expect("the girder's plant")
    }
    #[inline(always)]
    fn start_step<'a>(part: Self::Part<'a>, h: f64) -> Self::Step<'a> {
        let GirderPart {
            lanes, g, dg, work, ..
        } = &mut *part;
        lanes.each_live_lane(|j| work.g1[j] = (0.5 * h).mul_add(dg[j], g[j]));
        part
    }
    #[inline(always)]
    fn stage<'s>(step: &'s mut &mut GirderPart, n: usize) -> GirderStage<'s> {
        let GirderPart {
            lanes,
            g,
            dg,
            under,
            work,
            ..
        } = &mut **step;
        GirderStage {
            lanes,
            work,
            g,
            dg,
            under,
            n,
        }
    }
    #[inline(always)]
    fn end_step(part: &mut GirderPart, t: f64) {
        let front = part.lanes.front_beam(t);
        if front != part.front_beam {
            GirderLanes::clear_slot(front, &mut part.g, &mut part.dg);
            part.front_beam = front;
        }
    }
    #[inline(always)]
    fn evaluate_stage(
        stage: &mut GirderStage<'_>,
        ev: &Evaluator,
        t: f64,
        x: &StateVec,
    ) -> Evaluation {
        let GirderWork {
            g1,
            g2,
            g3,
            k,
            under,
            ..
        } = &mut *stage.work;
        let g = [&*g1, &*g2, &*g3][stage.n - 1];
        ev.evaluate_on(stage.lanes, t, x, g, under, k)
    }
    #[inline(always)]
    fn second(stage: GirderStage<'_>, h: f64) {
        let (w, g) = (stage.work, &*stage.g);
        stage.lanes.each_live_lane(|j| {
            w.middle[j] = w.k[j];
            w.g2[j] = (0.5 * h).mul_add(w.k[j], g[j]);
        });
    }
    #[inline(always)]
    fn third(stage: GirderStage<'_>, h: f64) {
        let (w, g) = (stage.work, &*stage.g);
        stage.lanes.each_live_lane(|j| {
            w.middle[j] += w.k[j];
            w.g3[j] = h.mul_add(w.k[j], g[j]);
        });
    }
    #[inline(always)]
    fn finish(
        stage: GirderStage<'_>,
        ev: &Evaluator,
        t: f64,
        h: f64,
        end: &StateVec,
        sensed: &mut SensedState,
    ) -> Evaluation {
        let (g, w, dg) = (stage.g, &*stage.work, &*stage.dg);
        stage.lanes.each_live_lane(|j| {
            g[j] = (h / 6.0).mul_add((dg[j] + w.k[j]) + 2.0 * w.middle[j], g[j]);
        });
        let at_end = ev.evaluate_on(stage.lanes, t, end, g, stage.under, stage.dg);
        *sensed = ev.sensed_on(stage.lanes, stage.under, end, &at_end);
        at_end
    }
    #[inline(always)]
    fn under(&self, t: f64, g: &GirderVec, under: &mut Under) {
        GirderLanes::under(self, t, g, under)
    }
    #[inline(always)]
    fn vertical(under: &Under, i: usize, rail_m: f64) -> f64 {
        rail_m + under.rail_m[i]
    }
    #[inline(always)]
    fn vertical_rate(under: &Under, i: usize, rail_rate_m_s: f64) -> f64 {
        rail_rate_m_s + under.rail_rate_m_s[i]
    }
    #[inline(always)]
    fn lateral(under: &Under, i: usize, offset_m: f64) -> f64 {
        offset_m - under.lateral_m[i]
    }
    #[inline(always)]
    fn lateral_rate(under: &Under, i: usize, rate_m_s: f64) -> f64 {
        rate_m_s - under.lateral_rate_m_s[i]
    }
    #[inline(always)]
    fn wind_n(under: &Under, gust_n: f64) -> f64 {
        gust_n + under.crosswind_n
    }
    #[inline(always)]
    fn rates(&self, g: &GirderVec, under: &Under, f: &Forces, dg: &mut GirderVec) {
        // The magnets' loads on the rail: the reactions of the forces on the bogie.
        let down: [f64; MAGNETS] = std::array::from_fn(|i| -f.down_force_n[i]);
        let side: [f64; MAGNETS] =
            std::array::from_fn(|i| -(f.lateral_n[i] + f.skid_friction_n[i]));
        GirderLanes::rates(self, g, under, &down, &side, dg);
    }
}

/// One control period of the plant on rail `R`, as hot-path work.
struct Advance<'a, R>(&'a mut Plant, std::marker::PhantomData<R>);

impl<R: Rail> HotPath for Advance<'_, R> {
    type Output = ();
    #[inline(always)]
    fn run<T: Tier>(self) {
        self.0.advance_with::<T, R>();
    }
}

/// Which RK4 stage a [`Stage`] evaluates, and so what it makes of its derivative k.
#[derive(Debug)]
enum StageEnd<'a> {
    /// k2: kept, and the third stage's state x0 + h/2 k2 written out.
    Second,
    /// k3: added to k2, and the fourth stage's state x0 + h k3 written out.
    Third,
    /// k4: the step's end, x0 + h/6 (k1 + 2 (k2 + k3) + k4) (as
    /// [`Evaluator::end_of_step`] leaves it), its evaluation (the next
    /// step's first stage) and what the sensors see there.
    Last(&'a mut Evaluation, &'a mut SensedState),
}

/// An RK4 stage after the first as hot-path work: the derivative at `x`,
/// and what the step makes of it, in one out-of-line call. The derivative
/// is written piece by piece (scalars, pairs, fours); used in the same
/// call, its pieces go straight into the sums, where a caller reading it
/// back from a return slot eight lanes at a time would wait for each
/// piece's store to land first (a failed store forwarding). For the same
/// reason the stage writes its state where it goes, and the last one works
/// out what the sensors see from the evaluation it has just made.
struct Stage<'a, R: Rail> {
    ev: &'a Evaluator,
    t: f64,
    x: &'a StateVec,
    /// The state at the step's start, and the step.
    x0: &'a StateVec,
    h: f64,
    k1: &'a StateVec,
    /// k2, then k2 + k3.
    middle: &'a mut StateVec,
    /// The next stage's state, or the step's end: written in place (a
    /// returned state would be read back from its slot by the caller, wider
    /// than its pieces were written).
    out: &'a mut StateVec,
    end: StageEnd<'a>,
    /// The rail's part of the stage (nothing for the rigid rail).
    rail: R::Stage<'a>,
}

impl<R: Rail> HotPath for Stage<'_, R> {
    type Output = ();
    #[inline(always)]
    fn run<T: Tier>(self) {
        let mut rail = self.rail;
        let k = R::evaluate_stage(&mut rail, self.ev, self.t, self.x).dx;
        let (x0, h, middle, out) = (self.x0, self.h, self.middle, self.out);
        match self.end {
            StageEnd::Second => {
                R::second(rail, h);
                *middle = k;
                *out = axpy(x0, 0.5 * h, &k);
            }
            StageEnd::Third => {
                R::third(rail, h);
                // Summed into a local too (see Last).
                let mut sum = StateVec::default();
                for j in 0..NX {
                    sum[j] = middle[j] + k[j];
                }
                *middle = sum;
                *out = axpy(x0, h, &k);
            }
            StageEnd::Last(now, sensed) => {
                // Summed into a local, which nothing else can reach: written
                // through `out` the loop would stay scalar, since the stage's
                // references come in one struct and the compiler cannot prove
                // them apart.
                let mut end = StateVec::default();
                for j in 0..NX {
                    end[j] = (h / 6.0).mul_add((self.k1[j] + k[j]) + 2.0 * middle[j], x0[j]);
                }
                self.ev.end_of_step(self.t, x0, &mut end);
                let at_end = R::finish(rail, self.ev, self.t, h, &end, sensed);
                *out = end;
                *now = at_end;
            }
        }
    }
}

/// What one evaluation of the model gives.
#[derive(Debug, Clone, Copy)]
struct Evaluation {
    forces: Forces,
    dx: StateVec,
}

impl Default for Evaluation {
    fn default() -> Self {
        Self {
            forces: Forces::default(),
            dx: StateVec::default(),
        }
    }
}

/// What each amplifier does over one step, padded to [`LANES`] (the extra
/// lanes carry no current and no command).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct CoilDrive {
    command_a: [f64; LANES],
    /// The amplifier's gain K_A (Eq. 4.21) when it is enabled, else 0.
    gain_v_per_a: [f64; LANES],
    /// The voltage a disabled amplifier's freewheeling coil sees (0 when enabled).
    freewheel_v: [f64; LANES],
    /// 1, or 0 for an open coil circuit (fault injection): no current changes.
    conducts: [f64; LANES],
    /// 1 where a disabled amplifier's coil freewheels through its diodes
    /// (which stop conducting at zero current, see `Evaluator::end_of_step`), else 0.
    freewheels: [f64; LANES],
}

/// Every magnet's place in the state: see [`Evaluator::stations_at`].
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct Stations {
    gap_m: [f64; LANES],
    gap_rate_m_s: [f64; LANES],
    /// Offset from the rail's centre line, stagger included.
    lateral_offset_m: [f64; LANES],
    lateral_rate_m_s: [f64; LANES],
}

#[inline(always)]
fn axpy(x: &StateVec, a: f64, k: &StateVec) -> StateVec {
    let mut out = StateVec::default();
    for j in 0..NX {
        out[j] = a.mul_add(k[j], x[j]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::disturbance::{GapVariation, LateralRelease};
    use crate::isa::TierId;
    use crate::model::StaggerLayout;
    use maglev_calibration::BogieParams;

    /// An ideal current source: a new current set between steps acts from
    /// the next step's first RK4 stage (its forces are those at the new current).
    /// The centred bogie levitated at 10 mm on an ideal current source.
    fn on_an_ideal_current_source(current_a: f64) -> Plant {
        let p = BogieParams::odu_bogie().expect("parameter file");
        Plant::new(
            BogieModel::new(&p, StaggerLayout::Centred).expect("model"),
            PlantConfig {
                drive: Drive::IdealCurrent,
                substeps: 1,
                period_s: 1.0 / p.sensors.sample_rate_hz,
                initial: InitialState::Levitated {
                    gap_m: 0.010,
                    lateral_m: 0.0,
                    current_a: [current_a; MAGNETS],
                },
                disturbances: Disturbances::default(),
            },
        )
    }

    #[test]
    fn an_ideal_current_takes_effect_from_the_next_steps_first_stage() {
        let inputs = PlantInputs {
            current_command_a: [13.0; MAGNETS],
            ..PlantInputs::default()
        };
        let mut switched = on_an_ideal_current_source(12.0);
        switched.set_inputs(&inputs);
        let mut fresh = switched.clone();
        fresh.refresh_forces();
        switched.advance();
        fresh.advance();
        assert_eq!(switched.truth(), fresh.truth());
    }

    /// A staggered bogie under its amplifiers, a moving rail and a lateral
    /// release, with uneven commands: every branch of the hot path in play.
    fn busy_plant() -> Plant {
        let p = BogieParams::odu_bogie().expect("parameter file");
        let model = BogieModel::new(&p, StaggerLayout::Staggered).expect("model");
        let mut plant = Plant::new(
            model,
            PlantConfig {
                drive: Drive::Amplifier,
                substeps: 1,
                period_s: 1.0 / p.sensors.sample_rate_hz,
                initial: InitialState::Levitated {
                    gap_m: 0.010,
                    lateral_m: 0.001,
                    current_a: [12.6; MAGNETS],
                },
                disturbances: Disturbances {
                    gap_variation: Some(GapVariation {
                        amplitude_m: 0.001,
                        freq_hz: 2.0,
                        start_s: 0.0,
                        duration_s: 1.0,
                    }),
                    lateral_release: Some(LateralRelease {
                        offset_m: 0.001,
                        release_s: 0.01,
                    }),
                    ..Disturbances::default()
                },
            },
        );
        plant.set_inputs(&PlantInputs {
            current_command_a: [12.0, 12.8, 12.4, 12.2, 13.0, 11.9],
            amplifier_enabled: [true, true, true, true, true, false],
        });
        plant
    }

    /// A disabled amplifier's coil freewheels against the bus through its
    /// diodes: the current decays to zero and stays there, never reversing.
    /// An open coil carries no current at all.
    #[test]
    fn a_freewheeling_current_stops_at_zero_and_an_open_coil_carries_none() {
        let mut plant = busy_plant();
        plant.set_coil_open(2, true);
        let mut stopped_s = None;
        for _ in 0..2000 {
            plant.advance();
            let (s, t) = (*plant.sensed(), plant.time_s());
            assert_eq!(s.current_a[2], 0.0, "open coil at {t} s");
            // Magnet 6's amplifier is disabled (it starts at 12.6 A).
            let freewheeling_a = s.current_a[5];
            assert!(
                freewheeling_a >= 0.0,
                "reversed at {t} s: {freewheeling_a} A"
            );
            if freewheeling_a == 0.0 {
                stopped_s.get_or_insert(t);
            } else {
                assert!(stopped_s.is_none(), "flowed again at {t} s");
            }
        }
        // L / (bus voltage) per ampere: some 30 ms from 12.6 A.
        let stopped_s = stopped_s.expect("the current stopped");
        assert!((0.005..0.1).contains(&stopped_s), "{stopped_s} s");
    }

    /// An ideal current source drives no current through an open coil: the
    /// coil neither carries it nor pulls, before or after a step.
    #[test]
    fn an_ideal_current_source_drives_nothing_through_an_open_coil() {
        let mut plant = on_an_ideal_current_source(12.3);
        plant.set_coil_open(1, true);
        for _ in 0..3 {
            plant.set_inputs(&PlantInputs {
                current_command_a: [12.6; MAGNETS],
                ..PlantInputs::default()
            });
            // What the next step's first stage starts from.
            let first_stage = &plant.now.forces;
            assert_eq!(
                (first_stage.current_a[1], first_stage.lift_n[1]),
                (0.0, 0.0)
            );
            plant.advance();
            let m = &plant.truth().magnets;
            assert_eq!((m[1].current_a, m[1].force_z_n), (0.0, 0.0));
            assert_eq!(m[0].current_a, 12.6);
        }
    }

    /// What the sensors read each scan and the truth built on request are
    /// one state seen twice: they agree to the bit, step after step.
    #[test]
    fn the_sensed_state_is_the_truths() {
        let mut plant = busy_plant();
        for _ in 0..300 {
            plant.advance();
            let (s, t) = (*plant.sensed(), *plant.truth());
            let m = &t.magnets;
            assert_eq!(s.gap_m, m.map(|m| m.gap_m));
            assert_eq!(s.gap_rate_m_s, m.map(|m| m.gap_rate_m_s));
            assert_eq!(s.flux_density_t, m.map(|m| m.flux_density_t));
            assert_eq!(s.accel_m_s2, m.map(|m| m.accel_m_s2));
            assert_eq!(s.current_a, m.map(|m| m.current_a));
            assert_eq!(
                (s.lateral_m, s.yaw_rad),
                (t.position.lateral, t.position.yaw)
            );
            assert_eq!(t.time_s, plant.time_s());
        }
        // The bogie moved: the comparison was not of a resting state.
        assert!(plant.truth().position.lateral.abs() > 1e-5);
    }

    /// One control period in `tier` (None: the CPU lacks it), and in the
    /// portable build, on the plant's own rail.
    fn step_in(tier: TierId, plant: &mut Plant) -> Option<()> {
        if plant.girder.is_some() {
            tier.run(Advance::<GirderLanes>(plant, std::marker::PhantomData))
        } else {
            tier.run(Advance::<Rigid>(plant, std::marker::PhantomData))
        }
    }

    fn step_portably(plant: &mut Plant) {
        if plant.girder.is_some() {
            plant.advance_with::<crate::isa::Portable, GirderLanes>();
        } else {
            plant.advance_with::<crate::isa::Portable, Rigid>();
        }
    }

    fn every_tier_steps_as_the_portable_build(make: fn() -> Plant) {
        for tier in TierId::ALL {
            let (mut tiered, mut portable) = (make(), make());
            for step in 0..2000 {
                if step_in(tier, &mut tiered).is_none() {
                    eprintln!("this CPU lacks {tier:?}: not compared");
                    break;
                }
                step_portably(&mut portable);
                let (a, b) = (tiered.truth(), portable.truth());
                let bits = |t: &Truth| -> Vec<u64> {
                    let girder = t.girder.map_or(vec![], |g| {
                        g.heave[0]
                            .iter()
                            .chain(&g.side[1])
                            .chain(&g.rail_m)
                            .chain(&g.rail_lateral_m)
                            .copied()
                            .collect()
                    });
                    t.magnets
                        .iter()
                        .flat_map(|m| {
                            [m.gap_m, m.current_a, m.force_z_n, m.force_y_n, m.accel_m_s2]
                        })
                        .chain([t.position.heave, t.position.lateral, t.position.modal[0]])
                        .chain(girder)
                        .map(f64::to_bits)
                        .collect()
                };
                assert_eq!(bits(a), bits(b), "{tier:?} parts at step {step}");
            }
        }
    }

    #[test]
    fn every_tier_steps_as_the_portable_build_bit_for_bit() {
        every_tier_steps_as_the_portable_build(busy_plant);
        let mut dispatched = busy_plant();
        for _ in 0..2000 {
            dispatched.advance();
        }
        // The run did move: the released bogie swings and the coils follow their commands.
        let end = dispatched.truth();
        assert!((end.magnets[0].current_a - 12.6).abs() > 0.1);
        assert!(end.magnets[5].current_a < 12.6);
    }

    /// The busy plant running along the girder with every option of the
    /// track: roll and lateral modes, joints, roughness, crosswind.
    fn busy_plant_on_a_girder() -> Plant {
        let p = BogieParams::odu_bogie().expect("parameter file");
        let mut plant = busy_plant();
        let mut config = plant.config().clone();
        config.disturbances.track = Some(crate::track::TrackConfig {
            speed_m_s: 30.0,
            spans: 2,
            start_m: 0.0,
            start_s: 0.0,
            roll_lateral: true,
            joint_misalignment: true,
            roughness: Some(crate::track::Roughness {
                class: crate::track::Iso8608Class::A,
                scale: 0.01,
            }),
            crosswind: Some(crate::track::Crosswind {
                mean_n: 200.0,
                rms_n: 100.0,
                correlation_length_m: 20.0,
            }),
            seed: 5,
        });
        let inputs = *plant.inputs();
        plant = Plant::new(
            BogieModel::new(&p, StaggerLayout::Staggered).expect("model"),
            config,
        );
        plant.set_inputs(&inputs);
        plant
    }

    #[test]
    fn every_tier_steps_as_the_portable_build_bit_for_bit_on_the_girder() {
        every_tier_steps_as_the_portable_build(busy_plant_on_a_girder);
        let mut plant = busy_plant_on_a_girder();
        for _ in 0..2000 {
            plant.advance();
        }
        // It moved along the track and bent the girder sideways and down.
        let g = plant.truth().girder.expect("on a girder");
        assert!((g.position_m - 6.0).abs() < 1e-9, "{}", g.position_m);
        assert!(
            g.deflection_m[2].abs() > 1e-4 && g.rail_lateral_m[2].abs() > 1e-9,
            "{g:?}"
        );
    }
}
