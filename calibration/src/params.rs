//! The bogie's parameter file (`calibration/bogie/odu-bogie.toml`): typed,
//! and validated on load. Values marked `seed` in the file come from the
//! dissertation (Table 4.1 and the sections named there), `assumed` ones are
//! the project's own consistent choices.

use std::collections::BTreeSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Checker;
use crate::load::{parse_toml, read_toml, Loaded};
use crate::FileError;

/// The whole parameter set of the bogie.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BogieParams {
    pub vehicle: Vehicle,
    pub magnet: MagnetParams,
    pub gap: GapLimits,
    pub layout: Layout,
    pub stagger: Stagger,
    pub amplifier: Amplifier,
    pub flexible_modes: FlexibleModes,
    pub girder: Girder,
    pub sensors: Sensors,
    pub disturbances: Disturbances,
    pub ride_quality: RideQuality,
    pub contact: Contact,
}

/// Table 4.1: the rigid body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub mass_kg: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub height_m: f64,
    pub inertia_kg_m2: Inertia,
    pub gravity_m_s2: f64,
}

/// Principal moments of inertia about roll (x), pitch (y) and yaw (z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inertia {
    pub xx: f64,
    pub yy: f64,
    pub zz: f64,
}

/// Which inductance law the plant uses (see odu-bogie.toml and ERRATA.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum InductanceModel {
    /// Eq. 2.9 for the gap dependence times Eq. 2.31's lateral factor
    /// `L231(z, y) / L231(z, 0)`.
    #[serde(rename = "eq2_9_times_eq2_31_lateral_factor")]
    Eq2_9TimesEq2_31LateralFactor,
}

/// One electromagnet (all six are alike).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagnetParams {
    pub count: usize,
    pub turns: f64,
    pub coil_resistance_ohm: f64,
    pub coil_inductance_h: f64,
    pub inductance_model: InductanceModel,
    pub eddy_lateral_damping_n_s_per_m: f64,
    pub pole_length_m: f64,
    pub pole_width_m: f64,
    pub mu0: f64,
    pub wire_gauge_awg: u32,
    pub max_continuous_current_a: f64,
    pub max_peak_current_a: f64,
    pub saturation_flux_density_t: f64,
}

/// Gap set points and safety limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GapLimits {
    pub nominal_m: f64,
    pub resting_m: f64,
    pub min_safe_m: f64,
    pub max_safe_m: f64,
}

/// Where the magnets are, seen from above (x forward, y left).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    pub half_base_m: f64,
    pub half_track_m: f64,
    pub magnets: Vec<MagnetPlace>,
    pub four_magnet_set: Vec<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagnetPlace {
    pub id: usize,
    pub x: f64,
    pub y: f64,
}

/// Sec. 4.7.1: stagger of the magnets against their rails.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stagger {
    pub delta_over_nominal_gap: f64,
}

/// The PWM current amplifier of Eq. 2.6 / 4.21.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Amplifier {
    pub gain_v_per_a: f64,
    pub bus_voltage_v: f64,
    pub command_full_scale_a: f64,
    pub monitor_full_scale_a: f64,
}

/// The bogie's flexible modes (Eq. 4.14).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlexibleModes {
    pub damping_ratio: f64,
    pub modes: Vec<FlexibleMode>,
    pub track_bending_hz: f64,
}

/// One mass-normalized mode: its shape is the displacement at each magnet
/// per unit modal coordinate (m per sqrt(kg) m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlexibleMode {
    pub name: String,
    pub freq_hz: f64,
    pub shape: Vec<f64>,
}

/// The guideway girder of chapter 5 (Eq. 5.1-5.6): identical spans, each a
/// simply supported beam of `span_m` between rigid parts of
/// `column_rigid_length_m` over the columns, with the joints in their middle;
/// and Sec. 6.2's extension to the girder's lateral and roll modes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Girder {
    pub span_m: f64,
    pub column_rigid_length_m: f64,
    pub mass_per_length_kg_m: f64,
    pub flexural_rigidity_n_m2: f64,
    pub damping_ratio: f64,
    /// Heave (vertical bending) modes per span (Sec. 5.8: five).
    pub modes: usize,
    /// The rms of the rail's step at a joint (m).
    pub joint_step_rms_m: f64,
    /// The rms of the rail's kink (change of slope) at a joint (rad).
    pub joint_kink_rms_rad: f64,
    /// EI about the vertical axis: the span's lateral bending (N m^2).
    pub lateral_flexural_rigidity_n_m2: f64,
    /// GJ: the span's twist (N m^2).
    pub torsional_rigidity_n_m2: f64,
    /// The span's mass moment of inertia about its axis per length (kg m^2 / m).
    pub polar_inertia_kg_m2_per_m: f64,
    pub lateral_modes: usize,
    pub roll_modes: usize,
}

/// The most modes of each kind a girder span carries (heave; lateral and roll).
pub const MAX_GIRDER_HEAVE_MODES: usize = 8;
pub const MAX_GIRDER_SIDE_MODES: usize = 4;

/// The sensors and the DAQ's analog input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensors {
    pub sample_rate_hz: f64,
    pub anti_alias: String,
    pub adc_bits: u32,
    pub adc_range_v: [f64; 2],
    pub gap_sensor: GapSensorParams,
    pub lateral_sensor: LateralSensorParams,
    pub hall_sensor: HallSensorParams,
    pub accelerometer: AccelerometerParams,
    pub anti_alias_filter: AntiAliasFilter,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GapSensorParams {
    pub kind: String,
    pub range_m: [f64; 2],
    pub output_v: [f64; 2],
    pub noise_rms_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LateralSensorParams {
    pub kind: String,
    pub count: usize,
    pub x_m: Vec<f64>,
    pub range_m: [f64; 2],
    pub output_v: [f64; 2],
    pub noise_rms_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HallSensorParams {
    pub range_t: [f64; 2],
    pub output_v: [f64; 2],
    pub noise_rms_t: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelerometerParams {
    pub range_m_s2: [f64; 2],
    pub output_v: [f64; 2],
    pub noise_rms_m_s2: f64,
}

/// The analog anti-aliasing low-pass in front of the ADC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AntiAliasFilter {
    pub cutoff_hz: f64,
    pub order: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    pub wind_gust: WindGust,
    pub lateral_release: LateralRelease,
    pub gap_variation: GapVariation,
    pub girder_speeds_m_s: Vec<f64>,
}

/// Sec. 3.5.3: the 1-cosine lateral gust.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindGust {
    pub amplitude_n: f64,
    pub start_s: f64,
    pub end_s: f64,
    pub shape: GustShape,
    /// Duration of the 1-cosine rise (and fall) of the gust.
    pub rise_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GustShape {
    #[serde(rename = "1-cosine")]
    OneMinusCosine,
}

/// Cases 2-a / 2-b: a lateral offset held and released.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LateralRelease {
    pub offset_m: f64,
    pub release_s: f64,
    pub end_s: f64,
}

/// Case 4: a sinusoidal variation of the rail's height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GapVariation {
    pub amplitude_m: f64,
    pub freq_hz: f64,
    pub duration_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RideQuality {
    pub comfortable_below_m_s2: f64,
}

/// The landing skids and the rail face as stiff one-sided contacts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    pub skid_stiffness_n_per_m: f64,
    pub skid_damping_n_s_per_m: f64,
    pub rail_stiffness_n_per_m: f64,
    pub rail_damping_n_s_per_m: f64,
    pub force_floor_gap_m: f64,
    /// Coulomb coefficient of a skid sliding on the rail (lateral and yaw).
    pub skid_friction_coefficient: f64,
    /// The regularization's viscous slope below the Coulomb limit (N s/m per skid).
    pub skid_friction_damping_n_s_per_m: f64,
}

/// How far (m) a magnet may sit from the station `half_base_m` / `half_track_m` name.
pub const LAYOUT_TOLERANCE_M: f64 = 1e-6;

/// The parameter file shipped in this crate's `bogie/` folder.
pub fn default_params_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bogie/odu-bogie.toml")
}

impl BogieParams {
    /// Reads and validates a parameter file.
    pub fn load(path: &Path) -> Result<Loaded<Self>, FileError> {
        let loaded: Loaded<Self> = read_toml(path)?;
        loaded.value.validate(path)?;
        Ok(loaded)
    }

    /// Parses and validates parameter text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, FileError> {
        let params: Self = parse_toml(text, origin)?;
        params.validate(origin)?;
        Ok(params)
    }

    /// The shipped parameter set (`calibration/bogie/odu-bogie.toml`).
    pub fn odu_bogie() -> Result<Self, FileError> {
        Self::load(&default_params_path()).map(|l| l.value)
    }

    /// Index (0-based) of the magnet with `id`.
    pub fn magnet_index(&self, id: usize) -> Option<usize> {
        self.layout.magnets.iter().position(|m| m.id == id)
    }

    /// Checks every physical constraint; the first violation names its field.
    pub fn validate(&self, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let v = &self.vehicle;
        c.positive("vehicle.mass_kg", v.mass_kg);
        c.positive("vehicle.length_m", v.length_m);
        c.positive("vehicle.width_m", v.width_m);
        c.positive("vehicle.height_m", v.height_m);
        c.positive("vehicle.inertia_kg_m2.xx", v.inertia_kg_m2.xx);
        c.positive("vehicle.inertia_kg_m2.yy", v.inertia_kg_m2.yy);
        c.positive("vehicle.inertia_kg_m2.zz", v.inertia_kg_m2.zz);
        c.positive("vehicle.gravity_m_s2", v.gravity_m_s2);
        let i = v.inertia_kg_m2;
        c.require(
            i.xx + i.yy >= i.zz && i.yy + i.zz >= i.xx && i.zz + i.xx >= i.yy,
            "vehicle.inertia_kg_m2",
            format!("{{ xx = {}, yy = {}, zz = {} }}", i.xx, i.yy, i.zz),
            "principal moments of a rigid body must satisfy the triangle inequality \
             (each at most the sum of the other two)",
        );

        let m = &self.magnet;
        c.require(m.count > 0, "magnet.count", m.count, "must be at least 1");
        c.positive("magnet.turns", m.turns);
        c.positive("magnet.coil_resistance_ohm", m.coil_resistance_ohm);
        c.positive("magnet.coil_inductance_h", m.coil_inductance_h);
        c.non_negative(
            "magnet.eddy_lateral_damping_n_s_per_m",
            m.eddy_lateral_damping_n_s_per_m,
        );
        c.positive("magnet.pole_length_m", m.pole_length_m);
        c.positive("magnet.pole_width_m", m.pole_width_m);
        c.positive("magnet.mu0", m.mu0);
        c.positive(
            "magnet.max_continuous_current_a",
            m.max_continuous_current_a,
        );
        c.positive("magnet.max_peak_current_a", m.max_peak_current_a);
        c.positive(
            "magnet.saturation_flux_density_t",
            m.saturation_flux_density_t,
        );
        c.require(
            m.max_peak_current_a >= m.max_continuous_current_a,
            "magnet.max_peak_current_a",
            m.max_peak_current_a,
            "must not be below magnet.max_continuous_current_a",
        );

        let g = &self.gap;
        c.positive("gap.min_safe_m", g.min_safe_m);
        c.require(
            g.min_safe_m < g.nominal_m,
            "gap.nominal_m",
            g.nominal_m,
            "must be greater than gap.min_safe_m",
        );
        c.require(
            g.nominal_m < g.resting_m,
            "gap.resting_m",
            g.resting_m,
            "must be greater than gap.nominal_m",
        );
        c.require(
            g.resting_m < g.max_safe_m,
            "gap.max_safe_m",
            g.max_safe_m,
            "must be greater than gap.resting_m",
        );

        self.validate_layout(&mut c);
        c.non_negative(
            "stagger.delta_over_nominal_gap",
            self.stagger.delta_over_nominal_gap,
        );

        let a = &self.amplifier;
        c.positive("amplifier.gain_v_per_a", a.gain_v_per_a);
        c.positive("amplifier.bus_voltage_v", a.bus_voltage_v);
        c.positive("amplifier.command_full_scale_a", a.command_full_scale_a);
        c.positive("amplifier.monitor_full_scale_a", a.monitor_full_scale_a);
        c.require(
            a.command_full_scale_a >= m.max_peak_current_a,
            "amplifier.command_full_scale_a",
            a.command_full_scale_a,
            "must reach magnet.max_peak_current_a, or the peak current cannot be commanded",
        );
        c.require(
            a.monitor_full_scale_a >= m.max_peak_current_a,
            "amplifier.monitor_full_scale_a",
            a.monitor_full_scale_a,
            "must reach magnet.max_peak_current_a, or the monitor saturates below the peak",
        );

        self.validate_modes(&mut c);
        self.validate_sensors(&mut c);

        let gi = &self.girder;
        c.positive("girder.span_m", gi.span_m);
        c.non_negative("girder.column_rigid_length_m", gi.column_rigid_length_m);
        c.positive("girder.mass_per_length_kg_m", gi.mass_per_length_kg_m);
        c.positive("girder.flexural_rigidity_n_m2", gi.flexural_rigidity_n_m2);
        c.non_negative("girder.damping_ratio", gi.damping_ratio);
        c.require(
            (1..=MAX_GIRDER_HEAVE_MODES).contains(&gi.modes),
            "girder.modes",
            gi.modes,
            &format!("must be from 1 to {MAX_GIRDER_HEAVE_MODES}"),
        );
        self.validate_girder(&mut c);

        let d = &self.disturbances;
        for (i, speed) in d.girder_speeds_m_s.iter().enumerate() {
            c.positive(&format!("disturbances.girder_speeds_m_s[{i}]"), *speed);
        }
        c.require(
            d.wind_gust.amplitude_n.is_finite(),
            "disturbances.wind_gust.amplitude_n",
            d.wind_gust.amplitude_n,
            "must be a finite number",
        );
        c.non_negative("disturbances.wind_gust.start_s", d.wind_gust.start_s);
        c.require(
            d.wind_gust.end_s > d.wind_gust.start_s,
            "disturbances.wind_gust.end_s",
            d.wind_gust.end_s,
            "must be after disturbances.wind_gust.start_s",
        );
        c.positive("disturbances.wind_gust.rise_s", d.wind_gust.rise_s);
        c.require(
            2.0 * d.wind_gust.rise_s <= d.wind_gust.end_s - d.wind_gust.start_s,
            "disturbances.wind_gust.rise_s",
            d.wind_gust.rise_s,
            "the rise and the fall must fit between start_s and end_s",
        );
        c.non_negative(
            "disturbances.lateral_release.release_s",
            d.lateral_release.release_s,
        );
        c.require(
            d.lateral_release.end_s > d.lateral_release.release_s,
            "disturbances.lateral_release.end_s",
            d.lateral_release.end_s,
            "must be after disturbances.lateral_release.release_s",
        );
        c.non_negative(
            "disturbances.gap_variation.amplitude_m",
            d.gap_variation.amplitude_m,
        );
        c.positive(
            "disturbances.gap_variation.freq_hz",
            d.gap_variation.freq_hz,
        );
        c.positive(
            "disturbances.gap_variation.duration_s",
            d.gap_variation.duration_s,
        );
        c.positive(
            "ride_quality.comfortable_below_m_s2",
            self.ride_quality.comfortable_below_m_s2,
        );

        let k = &self.contact;
        c.positive("contact.skid_stiffness_n_per_m", k.skid_stiffness_n_per_m);
        c.non_negative("contact.skid_damping_n_s_per_m", k.skid_damping_n_s_per_m);
        c.positive("contact.rail_stiffness_n_per_m", k.rail_stiffness_n_per_m);
        c.non_negative("contact.rail_damping_n_s_per_m", k.rail_damping_n_s_per_m);
        c.positive("contact.force_floor_gap_m", k.force_floor_gap_m);
        c.non_negative(
            "contact.skid_friction_coefficient",
            k.skid_friction_coefficient,
        );
        c.positive(
            "contact.skid_friction_damping_n_s_per_m",
            k.skid_friction_damping_n_s_per_m,
        );
        c.require(
            k.force_floor_gap_m < g.min_safe_m,
            "contact.force_floor_gap_m",
            k.force_floor_gap_m,
            "must be below gap.min_safe_m",
        );
        c.finish()
    }

    /// The girder's extension and joints, and its fit to the bogie: a magnet
    /// lies on one span at a time (the rigid part over a column is at least a
    /// pole long), and the bogie on at most two.
    fn validate_girder(&self, c: &mut Checker) {
        let gi = &self.girder;
        c.require(
            gi.damping_ratio < 1.0,
            "girder.damping_ratio",
            gi.damping_ratio,
            "must be below 1 (an underdamped beam)",
        );
        c.non_negative("girder.joint_step_rms_m", gi.joint_step_rms_m);
        c.require(
            gi.joint_step_rms_m < self.gap.nominal_m - self.gap.min_safe_m,
            "girder.joint_step_rms_m",
            gi.joint_step_rms_m,
            "must be well below the margin gap.nominal_m - gap.min_safe_m (a step in mm typed as m?)",
        );
        c.non_negative("girder.joint_kink_rms_rad", gi.joint_kink_rms_rad);
        c.require(
            gi.joint_kink_rms_rad < 0.01,
            "girder.joint_kink_rms_rad",
            gi.joint_kink_rms_rad,
            "must be below 0.01 rad (a kink in mrad typed as rad?)",
        );
        c.positive(
            "girder.lateral_flexural_rigidity_n_m2",
            gi.lateral_flexural_rigidity_n_m2,
        );
        c.positive("girder.torsional_rigidity_n_m2", gi.torsional_rigidity_n_m2);
        c.positive(
            "girder.polar_inertia_kg_m2_per_m",
            gi.polar_inertia_kg_m2_per_m,
        );
        for (field, n) in [
            ("girder.lateral_modes", gi.lateral_modes),
            ("girder.roll_modes", gi.roll_modes),
        ] {
            c.require(
                n <= MAX_GIRDER_SIDE_MODES,
                field,
                n,
                &format!("must be from 0 to {MAX_GIRDER_SIDE_MODES}"),
            );
        }
        c.require(
            gi.column_rigid_length_m >= self.magnet.pole_length_m,
            "girder.column_rigid_length_m",
            gi.column_rigid_length_m,
            "must be at least magnet.pole_length_m, so that a magnet lies on one span at a time",
        );
        let bogie_m = 2.0 * self.layout.half_base_m + self.magnet.pole_length_m;
        c.require(
            gi.span_m + gi.column_rigid_length_m > bogie_m,
            "girder.span_m",
            gi.span_m,
            &format!(
                "with girder.column_rigid_length_m must be longer than the bogie's magnets ({bogie_m} m), \
                 so that the bogie lies on at most two spans"
            ),
        );
    }

    fn validate_layout(&self, c: &mut Checker) {
        let l = &self.layout;
        c.positive("layout.half_base_m", l.half_base_m);
        c.positive("layout.half_track_m", l.half_track_m);
        c.require(
            l.magnets.len() == self.magnet.count,
            "layout.magnets",
            format!("{} entries", l.magnets.len()),
            "must list exactly magnet.count magnets",
        );
        let mut ids = BTreeSet::new();
        for (i, m) in l.magnets.iter().enumerate() {
            c.require(
                ids.insert(m.id),
                &format!("layout.magnets[{i}].id"),
                m.id,
                "is used by another magnet",
            );
            c.require(
                m.id >= 1 && m.id <= l.magnets.len(),
                &format!("layout.magnets[{i}].id"),
                m.id,
                "magnet ids must run from 1 to the number of magnets",
            );
            c.require(
                m.x.is_finite() && m.y.is_finite() && m.y != 0.0,
                &format!("layout.magnets[{i}]"),
                format!("x = {}, y = {}", m.x, m.y),
                "must be finite and on one rail (y not zero)",
            );
            c.require(
                (m.y.abs() - l.half_track_m).abs() <= LAYOUT_TOLERANCE_M,
                &format!("layout.magnets[{i}].y"),
                m.y,
                "must be +layout.half_track_m (left rail) or -layout.half_track_m (right rail)",
            );
            c.require(
                m.x.abs() <= l.half_base_m + LAYOUT_TOLERANCE_M,
                &format!("layout.magnets[{i}].x"),
                m.x,
                "must lie within +-layout.half_base_m",
            );
            c.require(
                l.magnets[..i].iter().all(|o| {
                    (o.x - m.x).abs() > LAYOUT_TOLERANCE_M || (o.y - m.y).abs() > LAYOUT_TOLERANCE_M
                }),
                &format!("layout.magnets[{i}]"),
                format!("x = {}, y = {}", m.x, m.y),
                "is the place of another magnet",
            );
        }
        let reach = l.magnets.iter().map(|m| m.x.abs()).fold(0.0, f64::max);
        c.require(
            l.magnets.is_empty() || (reach - l.half_base_m).abs() <= LAYOUT_TOLERANCE_M,
            "layout.half_base_m",
            l.half_base_m,
            "must be the largest |x| of layout.magnets (the outermost magnets' station)",
        );
        c.require(
            l.magnets.iter().any(|m| m.y > 0.0) && l.magnets.iter().any(|m| m.y < 0.0),
            "layout.magnets",
            format!("{} entries", l.magnets.len()),
            "both rails need magnets (some with y > 0, some with y < 0)",
        );
        let mut set = BTreeSet::new();
        c.require(
            l.four_magnet_set.len() == 4,
            "layout.four_magnet_set",
            format!("{:?}", l.four_magnet_set),
            "must name exactly four magnets",
        );
        for (i, id) in l.four_magnet_set.iter().enumerate() {
            let field = format!("layout.four_magnet_set[{i}]");
            c.require(
                ids.contains(id),
                &field,
                id,
                "is not a magnet of layout.magnets",
            );
            c.require(set.insert(*id), &field, id, "is named twice");
        }
        let places: Vec<MagnetPlace> = l
            .magnets
            .iter()
            .filter(|m| set.contains(&m.id))
            .copied()
            .collect();
        let both_rails = places.iter().any(|m| m.y > 0.0) && places.iter().any(|m| m.y < 0.0);
        let two_stations = places
            .iter()
            .any(|m| (m.x - places[0].x).abs() > LAYOUT_TOLERANCE_M);
        c.require(
            places.len() < 4 || (both_rails && two_stations),
            "layout.four_magnet_set",
            format!("{:?}", l.four_magnet_set),
            "must span both rails and two x stations, or roll or pitch cannot be held",
        );
    }

    fn validate_modes(&self, c: &mut Checker) {
        let f = &self.flexible_modes;
        c.require(
            f.damping_ratio.is_finite() && (0.0..1.0).contains(&f.damping_ratio),
            "flexible_modes.damping_ratio",
            f.damping_ratio,
            "must be in [0, 1)",
        );
        c.positive("flexible_modes.track_bending_hz", f.track_bending_hz);
        let mut names = BTreeSet::new();
        for (i, mode) in f.modes.iter().enumerate() {
            c.positive(&format!("flexible_modes.modes[{i}].freq_hz"), mode.freq_hz);
            c.require(
                names.insert(mode.name.clone()),
                &format!("flexible_modes.modes[{i}].name"),
                &mode.name,
                "is used by another mode",
            );
            c.require(
                mode.shape.len() == self.magnet.count,
                &format!("flexible_modes.modes[{i}].shape"),
                format!("{} values", mode.shape.len()),
                "must have one value per magnet (magnet.count)",
            );
            c.require(
                mode.shape.iter().all(|v| v.is_finite()),
                &format!("flexible_modes.modes[{i}].shape"),
                format!("{:?}", mode.shape),
                "must be finite",
            );
        }
    }

    fn validate_sensors(&self, c: &mut Checker) {
        let s = &self.sensors;
        c.positive("sensors.sample_rate_hz", s.sample_rate_hz);
        c.require(
            (2..=24).contains(&s.adc_bits),
            "sensors.adc_bits",
            s.adc_bits,
            "must be between 2 and 24",
        );
        c.interval("sensors.adc_range_v", s.adc_range_v);
        c.require(
            s.adc_range_v[0] <= 0.0 && s.adc_range_v[1] >= 0.0,
            "sensors.adc_range_v",
            format!("{:?}", s.adc_range_v),
            "must include 0 V (a DAQ's input ranges do)",
        );
        c.interval("sensors.gap_sensor.range_m", s.gap_sensor.range_m);
        c.interval("sensors.gap_sensor.output_v", s.gap_sensor.output_v);
        c.non_negative("sensors.gap_sensor.noise_rms_m", s.gap_sensor.noise_rms_m);
        c.require(
            s.gap_sensor.range_m[1] > self.gap.max_safe_m,
            "sensors.gap_sensor.range_m",
            format!("{:?}", s.gap_sensor.range_m),
            "must reach beyond gap.max_safe_m",
        );
        c.require(
            s.gap_sensor.range_m[0] < self.gap.min_safe_m,
            "sensors.gap_sensor.range_m",
            format!("{:?}", s.gap_sensor.range_m),
            "must reach below gap.min_safe_m",
        );
        let l = &s.lateral_sensor;
        c.require(
            l.x_m.len() == l.count,
            "sensors.lateral_sensor.x_m",
            format!("{:?}", l.x_m),
            "must have one position per lateral sensor (count)",
        );
        c.require(
            l.count == 2,
            "sensors.lateral_sensor.count",
            l.count,
            "two lateral sensors at different x are needed to see lateral and yaw",
        );
        for (i, x) in l.x_m.iter().enumerate() {
            let field = format!("sensors.lateral_sensor.x_m[{i}]");
            c.require(x.is_finite(), &field, x, "must be a finite number");
            c.require(
                x.abs() <= self.vehicle.length_m / 2.0,
                &field,
                x,
                "must lie on the bogie (within +-vehicle.length_m / 2)",
            );
            c.require(
                l.x_m[..i].iter().all(|other| other != x),
                &field,
                x,
                "is the position of another lateral sensor: yaw cannot be seen",
            );
        }
        c.interval("sensors.lateral_sensor.range_m", l.range_m);
        c.interval("sensors.lateral_sensor.output_v", l.output_v);
        c.non_negative("sensors.lateral_sensor.noise_rms_m", l.noise_rms_m);
        c.interval("sensors.hall_sensor.range_t", s.hall_sensor.range_t);
        c.interval("sensors.hall_sensor.output_v", s.hall_sensor.output_v);
        c.non_negative("sensors.hall_sensor.noise_rms_t", s.hall_sensor.noise_rms_t);
        c.interval(
            "sensors.accelerometer.range_m_s2",
            s.accelerometer.range_m_s2,
        );
        c.interval("sensors.accelerometer.output_v", s.accelerometer.output_v);
        c.non_negative(
            "sensors.accelerometer.noise_rms_m_s2",
            s.accelerometer.noise_rms_m_s2,
        );
        let aa = &s.anti_alias_filter;
        c.positive("sensors.anti_alias_filter.cutoff_hz", aa.cutoff_hz);
        c.require(
            aa.cutoff_hz < s.sample_rate_hz / 2.0,
            "sensors.anti_alias_filter.cutoff_hz",
            aa.cutoff_hz,
            "must be below half of sensors.sample_rate_hz (Nyquist)",
        );
        c.require(
            aa.order >= 2 && aa.order.is_multiple_of(2) && aa.order <= 12,
            "sensors.anti_alias_filter.order",
            aa.order,
            "must be an even number from 2 to 12",
        );
    }
}
