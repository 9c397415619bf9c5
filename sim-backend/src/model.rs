//! The bogie as the plant sees it: masses, where the magnets are, how each
//! generalized coordinate moves each magnet (the rows of the output matrix
//! of Eq. 4.10 / 4.18), the flexible modes (Eq. 4.14) and the magnets' stagger
//! (Sec. 4.7.1). Built once from the parameter file.
//!
//! Generalized coordinates (frame x forward, y left, z down):
//! - heave `z` (m): the gap every magnet would have with no rotation or bending;
//! - roll `phi` (rad): magnet i's gap grows by `phi * y_i`;
//! - pitch `theta` (rad): magnet i's gap grows by `-theta * x_i` (nose up closes the front gaps);
//! - lateral `y` (m): left positive;
//! - yaw `psi` (rad): the lateral position at station x is `y + psi * x`;
//! - flexible `q_k` (sqrt(kg) m, mass-normalized): gap i grows by `shape_k[i] * q_k`.
//!
//! A downward force `f_i` at magnet i does the virtual work `f_i * d gap_i`, so
//! its generalized forces are the same coefficients: `f_i` on heave,
//! `y_i f_i` on roll, `-x_i f_i` on pitch, `shape_k[i] f_i` on mode k.
//! Magnet forces act in the plane of the centre of gravity (the dissertation's
//! model has no roll-lateral coupling through the magnets' height).

use maglev_calibration::params::Girder;
use maglev_calibration::{BogieParams, MagnetModel};

/// Number of magnets the plant has.
pub const MAGNETS: usize = 6;
/// The most flexible modes the plant carries: the four of sec. 4.3.1. A fixed
/// count keeps every loop of the hot path at a constant length (unused slots
/// have zero shape and stay at rest).
pub const MAX_MODES: usize = 4;

/// Whether the magnets sit staggered against their rails (Sec. 4.7.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StaggerLayout {
    /// Every magnet centred under its rail, as decentralized control wants (Sec. 3.3.1).
    Centred,
    /// Magnets 1, 2, 5, 6 outwards by `delta`, 3 and 4 inwards by `2 delta`,
    /// with `delta = delta_over_nominal_gap * nominal gap`, as centralized control wants.
    Staggered,
}

/// The plant's fixed data.
#[derive(Debug, Clone)]
pub struct BogieModel {
    pub mass_kg: f64,
    pub inertia_roll_kg_m2: f64,
    pub inertia_pitch_kg_m2: f64,
    pub inertia_yaw_kg_m2: f64,
    pub gravity_m_s2: f64,
    pub magnet_x_m: [f64; MAGNETS],
    pub magnet_y_m: [f64; MAGNETS],
    /// Each magnet's offset from its rail's centre line in global y (m).
    pub stagger_m: [f64; MAGNETS],
    pub modes: usize,
    pub mode_shape: [[f64; MAGNETS]; MAX_MODES],
    pub mode_omega_rad_s: [f64; MAX_MODES],
    pub mode_damping_ratio: f64,
    pub magnet: MagnetModel,
    pub coil_resistance_ohm: f64,
    pub eddy_lateral_damping_n_s_per_m: f64,
    pub amplifier_gain_v_per_a: f64,
    pub bus_voltage_v: f64,
    pub resting_gap_m: f64,
    pub skid_stiffness_n_per_m: f64,
    pub skid_damping_n_s_per_m: f64,
    pub rail_stiffness_n_per_m: f64,
    pub rail_damping_n_s_per_m: f64,
    pub force_floor_gap_m: f64,
    pub skid_friction_coefficient: f64,
    pub skid_friction_damping_n_s_per_m: f64,
    /// The girder a track runs over (chapter 5), and the magnets' pole length along it.
    pub girder: Girder,
    pub pole_length_m: f64,
}

/// Errors in building the model from a (validated) parameter set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("the simulated bogie has exactly {MAGNETS} magnets; the parameter file has {0}")]
    MagnetCount(usize),
    #[error("the simulated bogie carries at most {MAX_MODES} flexible modes; the parameter file has {0}")]
    TooManyModes(usize),
}

impl BogieModel {
    pub fn new(p: &BogieParams, stagger: StaggerLayout) -> Result<Self, ModelError> {
        if p.magnet.count != MAGNETS || p.layout.magnets.len() != MAGNETS {
            return Err(ModelError::MagnetCount(p.layout.magnets.len()));
        }
        if p.flexible_modes.modes.len() > MAX_MODES {
            return Err(ModelError::TooManyModes(p.flexible_modes.modes.len()));
        }
        let mut magnet_x_m = [0.0; MAGNETS];
        let mut magnet_y_m = [0.0; MAGNETS];
        for place in &p.layout.magnets {
            magnet_x_m[place.id - 1] = place.x;
            magnet_y_m[place.id - 1] = place.y;
        }
        let delta = p.stagger.delta_over_nominal_gap * p.gap.nominal_m;
        let mut stagger_m = [0.0; MAGNETS];
        if stagger == StaggerLayout::Staggered {
            for i in 0..MAGNETS {
                let outward = magnet_y_m[i].signum();
                // The middle magnets (x = 0 here, 3 and 4) go inwards by 2 delta.
                let middle = magnet_x_m[i].abs() < 0.5 * p.layout.half_base_m;
                stagger_m[i] = if middle {
                    -2.0 * delta * outward
                } else {
                    delta * outward
                };
            }
        }
        let mut mode_shape = [[0.0; MAGNETS]; MAX_MODES];
        let mut mode_omega_rad_s = [0.0; MAX_MODES];
        for (k, mode) in p.flexible_modes.modes.iter().enumerate() {
            mode_shape[k].copy_from_slice(&mode.shape);
            mode_omega_rad_s[k] = 2.0 * std::f64::consts::PI * mode.freq_hz;
        }
        Ok(Self {
            mass_kg: p.vehicle.mass_kg,
            inertia_roll_kg_m2: p.vehicle.inertia_kg_m2.xx,
            inertia_pitch_kg_m2: p.vehicle.inertia_kg_m2.yy,
            inertia_yaw_kg_m2: p.vehicle.inertia_kg_m2.zz,
            gravity_m_s2: p.vehicle.gravity_m_s2,
            magnet_x_m,
            magnet_y_m,
            stagger_m,
            modes: p.flexible_modes.modes.len(),
            mode_shape,
            mode_omega_rad_s,
            mode_damping_ratio: p.flexible_modes.damping_ratio,
            magnet: MagnetModel::new(&p.magnet),
            coil_resistance_ohm: p.magnet.coil_resistance_ohm,
            eddy_lateral_damping_n_s_per_m: p.magnet.eddy_lateral_damping_n_s_per_m,
            amplifier_gain_v_per_a: p.amplifier.gain_v_per_a,
            bus_voltage_v: p.amplifier.bus_voltage_v,
            resting_gap_m: p.gap.resting_m,
            skid_stiffness_n_per_m: p.contact.skid_stiffness_n_per_m,
            skid_damping_n_s_per_m: p.contact.skid_damping_n_s_per_m,
            rail_stiffness_n_per_m: p.contact.rail_stiffness_n_per_m,
            rail_damping_n_s_per_m: p.contact.rail_damping_n_s_per_m,
            force_floor_gap_m: p.contact.force_floor_gap_m,
            skid_friction_coefficient: p.contact.skid_friction_coefficient,
            skid_friction_damping_n_s_per_m: p.contact.skid_friction_damping_n_s_per_m,
            girder: p.girder,
            pole_length_m: p.magnet.pole_length_m,
        })
    }

    /// The static compression of one skid under the bogie's weight.
    pub fn skid_static_compression_m(&self) -> f64 {
        self.mass_kg * self.gravity_m_s2 / MAGNETS as f64 / self.skid_stiffness_n_per_m
    }

    /// Whether a station at `gap_m` bears on its landing skid (past the resting gap).
    pub fn on_skid(&self, gap_m: f64) -> bool {
        gap_m > self.resting_gap_m
    }
}

/// Values of the generalized coordinates (or of their rates, or accelerations).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Coords {
    pub heave: f64,
    pub roll: f64,
    pub pitch: f64,
    pub lateral: f64,
    pub yaw: f64,
    pub modal: [f64; MAX_MODES],
}
