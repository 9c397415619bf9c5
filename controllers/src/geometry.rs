//! The bogie's geometry as the controllers see it, all derived from the
//! parameter file: which magnets are active, where they sit, their stagger,
//! the mass each carries (Sec. 4.6.4), and the transformations of the
//! centralized scheme: T1, measurements -> modes (Eq. 4.26-4.27), and T2,
//! magnet lift forces -> modal forces and torques (Eq. 4.28-4.29), both by
//! least squares / pseudo-inverse so any set of magnets works with the
//! modes it can see and move.
//!
//! Coordinates (the simulator's): heave z (m, down +); roll phi with
//! `gap_i += phi y_i`; pitch theta with `gap_i += -theta x_i`; twist, the
//! flexible mode named "twist" (Eq. 4.14, mass-normalized, `gap_i +=
//! shape_i q`); lateral y (m, left +); yaw psi with the lateral position at
//! station x being `y + psi x`.

use maglev_calibration::{BogieParams, MagnetModel};
use nalgebra::DMatrix;

use crate::types::{LATERALS, MAGNETS};

/// A mode the centralized scheme can control.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Mode {
    Heave,
    Roll,
    Pitch,
    Twist,
    Lateral,
    Yaw,
}

impl Mode {
    pub const ALL: [Mode; 6] = [
        Mode::Heave,
        Mode::Roll,
        Mode::Pitch,
        Mode::Twist,
        Mode::Lateral,
        Mode::Yaw,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Heave => "heave",
            Mode::Roll => "roll",
            Mode::Pitch => "pitch",
            Mode::Twist => "twist",
            Mode::Lateral => "lateral",
            Mode::Yaw => "yaw",
        }
    }

    /// Heave, roll, pitch and twist are seen by the gaps and moved by the
    /// lift forces: the magnets' negative spring acts on them, and their
    /// modal force is a lift (it reduces the coordinate). Lateral and yaw
    /// are seen by the lasers and moved by the (stable) lateral forces
    /// (Sec. 3.4.4, 4.7.1).
    pub fn is_lift_mode(self) -> bool {
        !matches!(self, Mode::Lateral | Mode::Yaw)
    }

    /// Heave, roll and pitch: the lift modes of the rigid body, the ones
    /// the magnets must command to carry it (twist is a flexible mode with
    /// a stiffness of its own).
    pub fn is_rigid_lift_mode(self) -> bool {
        matches!(self, Mode::Heave | Mode::Roll | Mode::Pitch)
    }
}

/// The least share of the weight (as a fraction of an even share) each
/// magnet left after a loss must carry for the others to land the bogie
/// level ([`Geometry::shares_the_weight_without`]).
pub const MIN_SHARE_OF_EVEN: f64 = 0.25;

/// Where the magnets are and what they carry.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    pub active: [bool; MAGNETS],
    pub x_m: [f64; MAGNETS],
    pub y_m: [f64; MAGNETS],
    /// Stagger of each magnet against its rail's centre, in global y (m).
    pub stagger_m: [f64; MAGNETS],
    pub laser_x_m: [f64; LATERALS],
    /// Twist's gap shape at each magnet (m per unit modal coordinate).
    pub twist_shape: [f64; MAGNETS],
    /// The static share of the bogie's mass each active magnet carries (kg).
    pub mass_share_kg: [f64; MAGNETS],
    pub mass_kg: f64,
    pub gravity_m_s2: f64,
    /// Heave, roll, pitch, twist, lateral, yaw inertia (kg, kg m^2, 1 for
    /// the mass-normalized twist).
    inertia: [f64; 6],
}

/// The stagger offsets of Sec. 4.7.1 in global y: the end magnets (1, 2, 5,
/// 6) outward by `delta = delta_over_nominal_gap * nominal gap`, the middle
/// magnets (3, 4, at x = 0) inward by `2 delta`; zero when not staggered.
pub fn stagger_offsets_m(params: &BogieParams, staggered: bool) -> [f64; MAGNETS] {
    let mut s = [0.0; MAGNETS];
    if !staggered {
        return s;
    }
    let delta = params.stagger.delta_over_nominal_gap * params.gap.nominal_m;
    for (i, m) in params.layout.magnets.iter().enumerate().take(MAGNETS) {
        let outward = m.y.signum();
        s[i] = if m.x.abs() < 1e-9 {
            -2.0 * delta * outward
        } else {
            delta * outward
        };
    }
    s
}

impl Geometry {
    /// The geometry for the magnets `active_ids` (1-based ids of the
    /// parameter file). Fails with a message when the parameter file lacks
    /// what the controllers need.
    pub fn new(
        params: &BogieParams,
        active_ids: &[usize],
        staggered: bool,
    ) -> Result<Self, String> {
        if params.layout.magnets.len() != MAGNETS {
            return Err(format!(
                "the controllers are built for {MAGNETS} magnets, the parameter file has {}",
                params.layout.magnets.len()
            ));
        }
        let mut active = [false; MAGNETS];
        for &id in active_ids {
            let i = params
                .magnet_index(id)
                .ok_or_else(|| format!("magnet {id} is not in layout.magnets"))?;
            active[i] = true;
        }
        let mut x_m = [0.0; MAGNETS];
        let mut y_m = [0.0; MAGNETS];
        for (i, m) in params.layout.magnets.iter().enumerate() {
            x_m[i] = m.x;
            y_m[i] = m.y;
        }
        let twist = params
            .flexible_modes
            .modes
            .iter()
            .find(|m| m.name == "twist")
            .ok_or("flexible_modes.modes has no mode named \"twist\"")?;
        let mut twist_shape = [0.0; MAGNETS];
        twist_shape.copy_from_slice(&twist.shape[..MAGNETS]);
        let laser = &params.sensors.lateral_sensor.x_m;
        let v = &params.vehicle;
        let mut g = Self {
            active,
            x_m,
            y_m,
            stagger_m: stagger_offsets_m(params, staggered),
            laser_x_m: [laser[0], laser[1]],
            twist_shape,
            mass_share_kg: [0.0; MAGNETS],
            mass_kg: v.mass_kg,
            gravity_m_s2: v.gravity_m_s2,
            inertia: [
                v.mass_kg,
                v.inertia_kg_m2.xx,
                v.inertia_kg_m2.yy,
                1.0,
                v.mass_kg,
                v.inertia_kg_m2.zz,
            ],
        };
        g.mass_share_kg = g.static_shares_kg(0)?;
        if let Some(i) = (0..MAGNETS).find(|&i| g.active[i] && g.mass_share_kg[i] <= 0.0) {
            return Err(format!("magnet {} would have to push, not pull", i + 1));
        }
        Ok(g)
    }

    /// Static equilibrium of the rigid body (Sec. 4.6.4) on the active
    /// magnets but those of `lost` (bit i: magnet i): the least-norm lift
    /// forces with sum f = m g and no roll or pitch torque, as the mass
    /// each magnet carries (kg; zero for the others).
    pub fn static_shares_kg(&self, lost: u8) -> Result<[f64; MAGNETS], String> {
        let idx: Vec<usize> = self
            .active_indices()
            .filter(|&i| lost & (1 << i) == 0)
            .collect();
        if idx.len() < 3 {
            return Err(format!(
                "{} magnets cannot carry a rigid body in heave, roll and pitch",
                idx.len()
            ));
        }
        let rigid = [Mode::Heave, Mode::Roll, Mode::Pitch];
        let rows = DMatrix::from_fn(3, idx.len(), |r, c| self.gap_sensitivity(rigid[r], idx[c]));
        let weight_n = self.mass_kg * self.gravity_m_s2;
        let rhs = DMatrix::from_column_slice(3, 1, &[weight_n, 0.0, 0.0]);
        let f = rows
            .clone()
            .pseudo_inverse(1e-12)
            .map_err(|e| e.to_string())?
            * &rhs;
        if (&rows * &f - &rhs).norm() > 1e-6 * rhs.norm() {
            return Err("the magnets cannot carry the bogie without roll or pitch torque".into());
        }
        let mut shares = [0.0; MAGNETS];
        for (k, &i) in idx.iter().enumerate() {
            shares[i] = f[k] / self.gravity_m_s2;
        }
        Ok(shares)
    }

    /// Of the active magnets but those of `lost`, the one with the
    /// smallest static share of the weight ([`Geometry::static_shares_kg`])
    /// and that share as a fraction of an even one; a share of 0 where
    /// they cannot balance the bogie at all.
    pub fn smallest_share_without(&self, lost: u8) -> (usize, f64) {
        let left: Vec<usize> = self
            .active_indices()
            .filter(|&i| lost & (1 << i) == 0)
            .collect();
        let Ok(shares) = self.static_shares_kg(lost) else {
            return (left.first().copied().unwrap_or(0), 0.0);
        };
        let even_kg = self.mass_kg / left.len().max(1) as f64;
        left.iter()
            .map(|&i| (i, shares[i] / even_kg))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((0, 0.0))
    }

    /// Whether the active magnets but those of `lost` can carry the bogie
    /// level, each pulling at least [`MIN_SHARE_OF_EVEN`] of an even share
    /// of the weight. A magnet can only pull: one whose share is near nil
    /// cannot hold its corner down, and the bogie pivots about the others
    /// and lifts that corner towards the rail (three of the four corners:
    /// the centre of mass lies on the diagonal of the two beside the lost
    /// one, and the far corner's share is nil).
    pub fn shares_the_weight_without(&self, lost: u8) -> bool {
        self.smallest_share_without(lost).1 >= MIN_SHARE_OF_EVEN
    }

    pub fn active_indices(&self) -> impl Iterator<Item = usize> + '_ {
        (0..MAGNETS).filter(|&i| self.active[i])
    }

    pub fn active_count(&self) -> usize {
        self.active.iter().filter(|a| **a).count()
    }

    pub fn inertia(&self, mode: Mode) -> f64 {
        self.inertia[mode as usize]
    }

    /// d gap_i / d mode for the lift modes; zero for lateral and yaw.
    pub fn gap_sensitivity(&self, mode: Mode, i: usize) -> f64 {
        match mode {
            Mode::Heave => 1.0,
            Mode::Roll => self.y_m[i],
            Mode::Pitch => -self.x_m[i],
            Mode::Twist => self.twist_shape[i],
            Mode::Lateral | Mode::Yaw => 0.0,
        }
    }

    /// d(laser reading l) / d mode for lateral and yaw; zero for lift modes.
    pub fn laser_sensitivity(&self, mode: Mode, l: usize) -> f64 {
        match mode {
            Mode::Lateral => 1.0,
            Mode::Yaw => self.laser_x_m[l],
            _ => 0.0,
        }
    }

    /// Lateral force per unit lift force of magnet i at its operating point,
    /// `-epsilon / rho` from Eq. 2.20-2.21 at offset `stagger_m[i]`.
    pub fn lateral_per_lift(&self, magnet: &MagnetModel, gap_m: f64, i: usize) -> f64 {
        let s = self.stagger_m[i];
        -magnet.epsilon(gap_m, s) / magnet.rho(gap_m, s)
    }

    /// T2 (Eq. 4.28-4.29) over the active magnets: row `m` maps the lift
    /// forces to mode m's modal force. Lift modes: `sum_i (d gap_i/d mode)
    /// f_i` (the virtual work of the lifts, a force that reduces the
    /// coordinate); lateral: `sum_i r_i f_i`; yaw: `sum_i x_i r_i f_i`, with
    /// `r_i` the lateral force per lift force at the stagger offset.
    pub fn t2(&self, modes: &[Mode], magnet: &MagnetModel, gap_m: f64) -> DMatrix<f64> {
        let idx: Vec<usize> = self.active_indices().collect();
        DMatrix::from_fn(modes.len(), idx.len(), |r, c| {
            let i = idx[c];
            match modes[r] {
                Mode::Lateral => self.lateral_per_lift(magnet, gap_m, i),
                Mode::Yaw => self.x_m[i] * self.lateral_per_lift(magnet, gap_m, i),
                m => self.gap_sensitivity(m, i),
            }
        })
    }

    /// The measurement matrix whose least-squares inverse is T1: row k of
    /// the result is measurement k (gaps of the active magnets, then the two
    /// lasers), column m its sensitivity to mode m.
    pub fn observation(&self, modes: &[Mode]) -> DMatrix<f64> {
        let idx: Vec<usize> = self.active_indices().collect();
        let n = idx.len();
        DMatrix::from_fn(n + LATERALS, modes.len(), |r, c| {
            if r < n {
                self.gap_sensitivity(modes[c], idx[r])
            } else {
                self.laser_sensitivity(modes[c], r - n)
            }
        })
    }
}

/// The first mode of `modes` (in order) that the rows of `rows_of(modes)`
/// cannot tell from the ones before it: the rank of the row-normalized
/// matrix stops growing. `None` when every mode is independent.
pub fn first_dependent_mode(
    modes: &[Mode],
    rows_of: &dyn Fn(&[Mode]) -> DMatrix<f64>,
) -> Option<Mode> {
    (1..=modes.len()).find_map(|k| {
        let mut m = rows_of(&modes[..k]);
        if m.nrows() > m.ncols() {
            return Some(modes[k - 1]);
        }
        for mut row in m.row_iter_mut() {
            let n = row.norm();
            if n > 0.0 {
                row /= n;
            }
        }
        let sv = m.singular_values();
        let smallest = sv.iter().cloned().fold(f64::INFINITY, f64::min);
        (smallest < 1e-6).then_some(modes[k - 1])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> BogieParams {
        BogieParams::odu_bogie().unwrap()
    }

    #[test]
    fn six_magnets_share_the_weight_equally_and_four_carry_a_quarter_each() {
        let p = params();
        let six = Geometry::new(&p, &[1, 2, 3, 4, 5, 6], false).unwrap();
        for i in 0..6 {
            assert!((six.mass_share_kg[i] - p.vehicle.mass_kg / 6.0).abs() < 1e-9);
        }
        let four = Geometry::new(&p, &[1, 2, 5, 6], false).unwrap();
        assert_eq!(four.mass_share_kg[2], 0.0);
        assert!((four.mass_share_kg[0] - p.vehicle.mass_kg / 4.0).abs() < 1e-9);
    }

    #[test]
    fn five_of_six_magnets_share_the_weight_and_three_of_four_corners_cannot() {
        let p = params();
        let six = Geometry::new(&p, &[1, 2, 3, 4, 5, 6], false).unwrap();
        for lost in 0..6 {
            let (_, share) = six.smallest_share_without(1 << lost);
            assert!(
                share >= MIN_SHARE_OF_EVEN,
                "magnet {} lost: {share}",
                lost + 1
            );
            assert!(six.shares_the_weight_without(1 << lost));
        }
        // Losing corner 1 puts the centre of mass on the 2-5 diagonal: the
        // far corner, 6, carries nothing.
        let four = Geometry::new(&p, &[1, 2, 5, 6], false).unwrap();
        let (far, share) = four.smallest_share_without(1);
        assert_eq!(far, 5);
        assert!(share.abs() < 1e-9, "{share}");
        for lost in [0, 1, 4, 5] {
            assert!(!four.shares_the_weight_without(1 << lost));
        }
        // Fewer than three magnets carry nothing, and say so rather than panic.
        assert!(six.static_shares_kg(0b11_1101).is_err());
        assert_eq!(six.smallest_share_without(0b11_1111).1, 0.0);
    }

    #[test]
    fn stagger_moves_end_magnets_outward_and_middle_ones_inward_twice_as_far() {
        let p = params();
        let s = stagger_offsets_m(&p, true);
        let d = 0.0075;
        let expect = [d, -d, -2.0 * d, 2.0 * d, d, -d];
        for i in 0..6 {
            assert!(
                (s[i] - expect[i]).abs() < 1e-12,
                "magnet {}: {}",
                i + 1,
                s[i]
            );
        }
        // Each rail's stagger sums to zero, so the lateral forces cancel at rest.
        assert!((s[0] + s[2] + s[4]).abs() < 1e-12);
    }

    #[test]
    fn staggered_t2_has_the_stagger_pattern_and_cannot_tell_yaw_from_twist() {
        let p = params();
        let magnet = MagnetModel::new(&p.magnet);
        let g = Geometry::new(&p, &[1, 2, 3, 4, 5, 6], true).unwrap();
        // The yaw torque of the staggered end magnets has the twist's lift
        // pattern (1 and 6 against 2 and 5): rows 4 and 6 of Eq. 4.29 are
        // proportional, so six modes cannot all be commanded.
        assert_eq!(
            first_dependent_mode(&Mode::ALL, &|m| g.t2(m, &magnet, 0.01)),
            Some(Mode::Yaw)
        );
        let five = [
            Mode::Heave,
            Mode::Roll,
            Mode::Pitch,
            Mode::Twist,
            Mode::Lateral,
        ];
        assert_eq!(
            first_dependent_mode(&five, &|m| g.t2(m, &magnet, 0.01)),
            None
        );
        // Eq. 4.29's lateral row: ends one way, middles the other, and larger.
        let t2 = g.t2(&five, &magnet, 0.01);
        let lat = t2.row(4);
        assert!(lat[0] < 0.0 && lat[1] > 0.0 && lat[2] > 0.0 && lat[3] < 0.0);
        assert!(lat[2].abs() > lat[0].abs());
        // Its pseudo-inverse realizes any five modal forces exactly.
        let pinv = t2.clone().pseudo_inverse(1e-12).unwrap();
        let id = &t2 * &pinv;
        assert!((id - DMatrix::<f64>::identity(5, 5)).amax() < 1e-9);
    }

    #[test]
    fn four_magnets_cannot_control_lateral_independently_of_roll() {
        let p = params();
        let magnet = MagnetModel::new(&p.magnet);
        let g = Geometry::new(&p, &[1, 2, 5, 6], true).unwrap();
        let modes = [
            Mode::Heave,
            Mode::Roll,
            Mode::Pitch,
            Mode::Twist,
            Mode::Lateral,
        ];
        assert_eq!(
            first_dependent_mode(&modes, &|m| g.t2(m, &magnet, 0.01)),
            Some(Mode::Lateral)
        );
        assert_eq!(
            first_dependent_mode(&modes[..4], &|m| g.t2(m, &magnet, 0.01)),
            None
        );
    }

    #[test]
    fn unstaggered_magnets_give_no_lateral_authority() {
        let p = params();
        let magnet = MagnetModel::new(&p.magnet);
        let g = Geometry::new(&p, &[1, 2, 3, 4, 5, 6], false).unwrap();
        assert_eq!(
            first_dependent_mode(&Mode::ALL, &|m| g.t2(m, &magnet, 0.01)),
            Some(Mode::Lateral)
        );
    }
}
