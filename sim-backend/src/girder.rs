//! The flexible girder of chapter 5: identical spans, each a simply
//! supported beam (Eq. 5.1-5.2) between rigid parts over the columns
//! (Fig. 5.3), in its modal coordinates (Eq. 5.4-5.6), with Sec. 6.2's
//! extension to the span's lateral bending and its twist (roll).
//!
//! Mode shapes: Eq. 5.5 with the normalization of ERRATA.md,
//! `phi_n(u) = sqrt(2 / L) sin(n pi u / L)` on the flexible part `0 <= u <= L`
//! (`u` from its start), so that `int phi_n^2 du = 1`, the modal mass is the
//! mass per length, and Eq. 5.6 reads
//! `q_n'' + 2 zeta w_n q_n' + w_n^2 q_n = (1 / m_b) sum_i int phi_n F_i du`,
//! `w_n = (n pi / L)^2 sqrt(EI / m_b)`. A lateral mode is the same beam in
//! y (its own EI); a roll mode is the span's twist,
//! `w_n = (n pi / L) sqrt(GJ / I_p)`, modal inertia `I_p` per length, the
//! rails at `y = +-half_track` moving down by `theta y` (the bogie's sign
//! for roll, model.rs).
//!
//! A magnet's force is spread over its pole face (Sec. 5.2.2: "uniformly
//! distributed over the magnet length L_m"), so its generalized force on
//! mode n is `F_i Phi_n,i` with `Phi_n,i` the mean of `phi_n` over the pole
//! face (zero over the rigid parts). The rail deflection a magnet's gap sees
//! is the same mean of the deflection: the coupling is symmetric, so the
//! magnets and the girder exchange energy and do not make it. (The
//! dissertation takes the deflection at the magnet's middle; the two differ
//! by `(n pi L_m / L)^2 / 24`, 0.2 % for the fifth mode.) The gap's rate then
//! carries the moving load's convective term `v dPhi/ds q`.
//!
//! The bogie lies on at most two beams (parameter file's validation), so the
//! plant integrates two beams' modes: even beams in one slot, odd beams in
//! the other. A beam's slot is cleared (at rest) when the front magnets reach
//! it; the beam that used the slot before was left a span ago.

use std::f64::consts::PI;

use maglev_calibration::params::Girder;
use maglev_calibration::BogieParams;

use crate::aligned::CacheAligned;
use crate::model::MAGNETS;
use crate::noise::{COS_SERIES, SIN_SERIES};
use crate::track::{CrosswindProfile, RailProfile, TrackConfig};

pub use maglev_calibration::params::{MAX_GIRDER_HEAVE_MODES, MAX_GIRDER_SIDE_MODES};

/// What a girder mode moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModeKind {
    /// Vertical bending (Eq. 5.1): both rails down by `Phi q`.
    Heave,
    /// Lateral bending: both rails towards +y by `Phi q`.
    Lateral,
    /// Twist: the rail at `y` down by `y Phi q`.
    Roll,
}

/// One mode of a span.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GirderMode {
    pub kind: ModeKind,
    /// The half-waves along the span.
    pub n: usize,
    pub omega_rad_s: f64,
    pub damping_ratio: f64,
    /// Modal mass: the mass per length (kg/m), or the polar inertia per
    /// length for a roll mode (kg m^2/m), since `int phi^2 du = 1`.
    pub modal_mass: f64,
}

/// The girder's geometry and modes, as the design tools use them
/// ([`GirderModel::coupling_at`] gives the LPV model's matrices of Eq.
/// 5.17-5.18 at a vehicle position).
#[derive(Debug, Clone, PartialEq)]
pub struct GirderModel {
    /// L: the flexible part of a span (m).
    pub span_m: f64,
    /// L_s: the rigid part over a column (m).
    pub rigid_m: f64,
    /// One span and one column, joint to joint (m).
    pub period_m: f64,
    pub pole_length_m: f64,
    /// Heave modes 1..N, then (Sec. 6.2) lateral and roll modes.
    pub modes: Vec<GirderMode>,
}

/// Where a point of the track lies: its beam (joint `beam` to joint
/// `beam + 1`) and its place on the beam's flexible part (m from its start;
/// outside `[0, L]` over the columns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamPlace {
    pub beam: i64,
    pub u_m: f64,
}

/// The girder's couplings to the six magnets at one vehicle position: the
/// matrices of the LPV model (Eq. 5.17-5.18) that vary with it. Magnet i
/// couples to the modes of its own beam (`beam[i]`) only:
/// - the girder's equations, per beam b and mode m:
///   `q'' + 2 zeta w q' + w^2 q = (1 / modal_mass) sum_{i on b} (vertical[m][i] P_i + lateral[m][i] H_i)`,
///   `P_i` the downward load at magnet i (its lift), `H_i` the load towards +y
///   (minus the lateral force on the magnet);
/// - what each magnet's gap sees: the rail down by `sum_m vertical[m][i] q_{beam(i), m}`,
///   and towards +y by `sum_m lateral[m][i] q`; moving at speed v the rates
///   add `v sum_m vertical_slope[m][i] q` (and the lateral one).
#[derive(Debug, Clone, PartialEq)]
pub struct Coupling {
    pub beam: [i64; MAGNETS],
    pub vertical: Vec<[f64; MAGNETS]>,
    pub lateral: Vec<[f64; MAGNETS]>,
    pub vertical_slope: Vec<[f64; MAGNETS]>,
    pub lateral_slope: Vec<[f64; MAGNETS]>,
}

impl GirderModel {
    /// The girder of the parameter file: its heave modes, and with
    /// `roll_lateral` its lateral and roll modes (Sec. 6.2).
    pub fn of(p: &BogieParams, roll_lateral: bool) -> Self {
        Self::new(&p.girder, p.magnet.pole_length_m, roll_lateral)
    }

    /// The girder of `g` under magnets `pole_length_m` long.
    pub fn new(g: &Girder, pole_length_m: f64, roll_lateral: bool) -> Self {
        let l = g.span_m;
        let beam = |kind, n: usize, rigidity: f64, mass: f64| GirderMode {
            kind,
            n,
            omega_rad_s: (n as f64 * PI / l).powi(2) * (rigidity / mass).sqrt(),
            damping_ratio: g.damping_ratio,
            modal_mass: mass,
        };
        let mut modes: Vec<GirderMode> = (1..=g.modes)
            .map(|n| {
                beam(
                    ModeKind::Heave,
                    n,
                    g.flexural_rigidity_n_m2,
                    g.mass_per_length_kg_m,
                )
            })
            .collect();
        if roll_lateral {
            modes.extend((1..=g.lateral_modes).map(|n| {
                beam(
                    ModeKind::Lateral,
                    n,
                    g.lateral_flexural_rigidity_n_m2,
                    g.mass_per_length_kg_m,
                )
            }));
            modes.extend((1..=g.roll_modes).map(|n| GirderMode {
                kind: ModeKind::Roll,
                n,
                omega_rad_s: n as f64 * PI / l
                    * (g.torsional_rigidity_n_m2 / g.polar_inertia_kg_m2_per_m).sqrt(),
                damping_ratio: g.damping_ratio,
                modal_mass: g.polar_inertia_kg_m2_per_m,
            }));
        }
        Self {
            span_m: l,
            rigid_m: g.column_rigid_length_m,
            period_m: l + g.column_rigid_length_m,
            pole_length_m,
            modes,
        }
    }

    /// How many modes of `kind` the girder has.
    pub fn count(&self, kind: ModeKind) -> usize {
        self.modes.iter().filter(|m| m.kind == kind).count()
    }

    /// The beam under track position `s` and the place on its flexible part.
    pub fn place(&self, s_m: f64) -> BeamPlace {
        let beam = (s_m / self.period_m).floor();
        BeamPlace {
            beam: beam as i64,
            u_m: s_m - beam * self.period_m - 0.5 * self.rigid_m,
        }
    }

    /// Eq. 5.5 as ERRATA.md corrects it: mode n's shape at `u` on the
    /// flexible part, zero over the columns.
    pub fn shape(&self, n: usize, u_m: f64) -> f64 {
        if !(0.0..=self.span_m).contains(&u_m) {
            return 0.0;
        }
        (2.0 / self.span_m).sqrt() * (n as f64 * PI * u_m / self.span_m).sin()
    }

    /// The mean of mode n's shape over a pole face centred at `s`, and its
    /// derivative along the track: `Phi` and `dPhi/ds`.
    pub fn pole_face_shape(&self, n: usize, s_m: f64) -> (f64, f64) {
        let BeamPlace { u_m, .. } = self.place(s_m);
        let (l, half) = (self.span_m, 0.5 * self.pole_length_m);
        let (a, b) = ((u_m - half).clamp(0.0, l), (u_m + half).clamp(0.0, l));
        let k = n as f64 * PI / l;
        let root = (2.0 / l).sqrt() / self.pole_length_m;
        let inside = |v: f64| if v > 0.0 && v < l { 1.0 } else { 0.0 };
        (
            root / k * ((k * a).cos() - (k * b).cos()),
            root * ((k * b).sin() * inside(u_m + half) - (k * a).sin() * inside(u_m - half)),
        )
    }

    /// The couplings at the vehicle's position `s_cg` for magnets at
    /// `x_m`, `y_m` (the bogie's frame): see [`Coupling`].
    pub fn coupling_at(&self, s_cg_m: f64, x_m: &[f64; MAGNETS], y_m: &[f64; MAGNETS]) -> Coupling {
        let mut c = Coupling {
            beam: std::array::from_fn(|i| self.place(s_cg_m + x_m[i]).beam),
            vertical: Vec::new(),
            lateral: Vec::new(),
            vertical_slope: Vec::new(),
            lateral_slope: Vec::new(),
        };
        for mode in &self.modes {
            let (mut v, mut l, mut vs, mut ls) = (
                [0.0; MAGNETS],
                [0.0; MAGNETS],
                [0.0; MAGNETS],
                [0.0; MAGNETS],
            );
            for i in 0..MAGNETS {
                let (phi, slope) = self.pole_face_shape(mode.n, s_cg_m + x_m[i]);
                match mode.kind {
                    ModeKind::Heave => (v[i], vs[i]) = (phi, slope),
                    ModeKind::Roll => (v[i], vs[i]) = (y_m[i] * phi, y_m[i] * slope),
                    ModeKind::Lateral => (l[i], ls[i]) = (phi, slope),
                }
            }
            c.vertical.push(v);
            c.lateral.push(l);
            c.vertical_slope.push(vs);
            c.lateral_slope.push(ls);
        }
        c
    }
}

/// The girder's part of the plant's state: two beam slots (even and odd
/// beams), each with its heave modes in one group of eight lanes and its
/// lateral (lanes 0-3) and roll (lanes 4-7) modes in another; their
/// positions, then their rates.
pub(crate) type GirderVec = CacheAligned<[f64; GIRDER_NX]>;
pub(crate) const GIRDER_NX: usize = 64;
/// Where the groups start: heave of the even slot, of the odd slot, side
/// modes of each; the rates `RATE` later.
pub(crate) const HEAVE: [usize; 2] = [0, 8];
pub(crate) const SIDE: [usize; 2] = [16, 24];
pub(crate) const RATE: usize = 32;
const LANES: usize = 8;
const _: () = assert!(MAX_GIRDER_HEAVE_MODES == LANES && 2 * MAX_GIRDER_SIDE_MODES == LANES);

/// The girder as the hot path uses it: the run's motion, per-lane constants
/// and the mode lanes' coefficients, and the rail's profiles.
#[derive(Debug, Clone)]
#[repr(C, align(64))]
pub(crate) struct GirderLanes {
    /// Each lane's offset along the track from the centre of gravity (m):
    /// the magnets' x, then two stations at the centre of gravity.
    x_m: [f64; LANES],
    y_m: [f64; LANES],
    /// `K_n = sqrt(2 / L) L / (n pi L_m)`: a pole face's mean shape is
    /// `K_n (cos n theta_a - cos n theta_b)`.
    mean_scale: [f64; LANES],
    /// The coefficients of each lane of a heave group and a side group:
    /// `q'' = stiffness q + damping q' + force_scale Q`.
    heave_rates: ModeRates,
    side_rates: ModeRates,
    period_m: f64,
    span_m: f64,
    half_rigid_m: f64,
    half_pole_m: f64,
    /// `sqrt(2 / L) / L_m`: the slope's scale.
    slope_scale: f64,
    inv_pole_m: f64,
    /// `cos` and `sin` of `pi L_m / L`: the pole face's length as an angle.
    pole_cos: f64,
    pole_sin: f64,
    /// Where the girder's state groups in use start (positions; the rates
    /// `RATE` later): the heave groups, and the side groups with Sec. 6.2's modes.
    live: &'static [usize],
    side_modes: bool,
    /// How many modes of each kind the girder has (loops run over these only),
    /// and how many shapes they need.
    heave_count: usize,
    lateral_count: usize,
    roll_count: usize,
    shape_count: usize,
    /// The lanes of the front and the rear magnets (largest and smallest x).
    front_lane: usize,
    rear_lane: usize,
    track: TrackConfig,
    run_s: f64,
    profile: Option<RailProfile>,
    crosswind: Option<CrosswindProfile>,
}

#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct ModeRates {
    stiffness: [f64; LANES],
    damping: [f64; LANES],
    force_scale: [f64; LANES],
}

/// The rail under each station at one instant, and what the girder's rates
/// need from it.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(crate) struct Under {
    /// The rail's downward displacement under each station (girder and profile, m) and its rate.
    pub rail_m: [f64; LANES],
    pub rail_rate_m_s: [f64; LANES],
    /// The girder's deflection alone (m, down).
    pub deflection_m: [f64; LANES],
    /// The rail's displacement towards +y (m) and its rate.
    pub lateral_m: [f64; LANES],
    pub lateral_rate_m_s: [f64; LANES],
    /// `Phi[n - 1][lane]`: the pole face's mean of mode n's shape.
    shape: [[f64; LANES]; LANES],
    /// `v dPhi/ds`: its rate as the bogie moves along.
    slope_v: [[f64; LANES]; LANES],
    /// 1 where the station is on an even beam, else 0.
    even: [f64; LANES],
    /// The profile's mean under each station, and its rate.
    profile_m: [f64; LANES],
    profile_rate_m_s: [f64; LANES],
    /// The crosswind's force on the bogie (N, +y).
    pub crosswind_n: f64,
    pub s_cg_m: f64,
    /// The time the placement (shapes, profile, crosswind: functions of the
    /// bogie's place alone) was worked out at; RK4's second and third
    /// stages share theirs. NaN: none yet.
    placed_at_s: f64,
}

impl Default for Under {
    fn default() -> Self {
        Self {
            rail_m: [0.0; LANES],
            rail_rate_m_s: [0.0; LANES],
            deflection_m: [0.0; LANES],
            lateral_m: [0.0; LANES],
            lateral_rate_m_s: [0.0; LANES],
            shape: [[0.0; LANES]; LANES],
            slope_v: [[0.0; LANES]; LANES],
            even: [0.0; LANES],
            profile_m: [0.0; LANES],
            profile_rate_m_s: [0.0; LANES],
            crosswind_n: 0.0,
            s_cg_m: 0.0,
            placed_at_s: f64::NAN,
        }
    }
}

/// `cos theta` and `sin theta` for `0 <= theta <= pi`, as series in
/// `t = theta - pi / 2` (straight arithmetic, the same bits on every tier):
/// `cos theta = -sin t`, `sin theta = cos t`, Taylor to `t^23`, within
/// 1e-16 on `|t| <= pi / 2`.
#[inline(always)]
fn cos_sin_0_pi(theta: f64) -> (f64, f64) {
    let t = theta - std::f64::consts::FRAC_PI_2;
    let u = t * t;
    let (mut sin, mut cos) = (SIN_SERIES[11], COS_SERIES[11]);
    for k in (0..11).rev() {
        sin = sin.mul_add(u, SIN_SERIES[k]);
        cos = cos.mul_add(u, COS_SERIES[k]);
    }
    (-t * sin, cos)
}

/// One mode's pole-face means `Phi` and their rates `v dPhi/ds` at each
/// lane, from the lanes' cosines and sines of `n theta` at the pole faces'
/// ends (and whether each end is on the span).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn mode_lanes(
    scale: f64,
    slope_v: f64,
    ca: &[f64; LANES],
    cb: &[f64; LANES],
    sa: &[f64; LANES],
    sb: &[f64; LANES],
    in_a: &[f64; LANES],
    in_b: &[f64; LANES],
) -> ([f64; LANES], [f64; LANES]) {
    let (mut phi, mut rate) = ([0.0; LANES], [0.0; LANES]);
    for i in 0..LANES {
        phi[i] = scale * (ca[i] - cb[i]);
        rate[i] = slope_v * (sb[i] * in_b[i] - sa[i] * in_a[i]);
    }
    (phi, rate)
}

/// One step of Chebyshev's recurrence, lane by lane: `f_n` to `f_(n+1) =
/// 2 cos theta f_n - f_(n-1)` (`now`), `f_n` to `before`.
#[inline(always)]
fn chebyshev(now: &mut [f64; LANES], before: &mut [f64; LANES], twice_cos: &[f64; LANES]) {
    for i in 0..LANES {
        let next = twice_cos[i].mul_add(now[i], -before[i]);
        before[i] = now[i];
        now[i] = next;
    }
}

/// The sums over `count` modes from `first` of one group (heave, or a side
/// half) at each lane: `sum Phi q` and its rate `sum Phi q' + v dPhi/ds q`,
/// the modes in order, each lane taking its own slot's coordinates by a select.
#[inline(always)]
fn modal_sums(
    g: &GirderVec,
    group: usize,
    first: usize,
    count: usize,
    under: &Under,
) -> ([f64; LANES], [f64; LANES]) {
    let (mut w, mut rate) = ([0.0; LANES], [0.0; LANES]);
    for n in 0..count {
        let m = group + first + n;
        let (qe, qo, ve, vo) = (g[m], g[m + LANES], g[RATE + m], g[RATE + m + LANES]);
        accumulate(
            &mut w,
            &mut rate,
            &under.shape[n],
            &under.slope_v[n],
            &under.even,
            [qe, qo, ve, vo],
        );
    }
    (w, rate)
}

/// One mode's share of [`modal_sums`]: `q = [q_even, q_odd, rate_even, rate_odd]`.
#[inline(always)]
fn accumulate(
    w: &mut [f64; LANES],
    rate: &mut [f64; LANES],
    phi: &[f64; LANES],
    slope_v: &[f64; LANES],
    even: &[f64; LANES],
    q: [f64; 4],
) {
    for i in 0..LANES {
        let e = even[i] == 1.0;
        let (qi, q_rate) = (if e { q[0] } else { q[1] }, if e { q[2] } else { q[3] });
        w[i] = phi[i].mul_add(qi, w[i]);
        rate[i] = phi[i].mul_add(q_rate, slope_v[i].mul_add(qi, rate[i]));
    }
}

/// A group's accelerations, `q'' = stiffness q + damping q' + force_scale Q`
/// (Eq. 5.6), lane by lane.
#[inline(always)]
fn group_rates(g: &GirderVec, at: usize, r: &ModeRates, force: &[f64; LANES], dg: &mut GirderVec) {
    for n in 0..LANES {
        let (q, v) = (g[at + n], g[RATE + at + n]);
        dg[RATE + at + n] = force[n].mul_add(
            r.force_scale[n],
            r.stiffness[n].mul_add(q, r.damping[n] * v),
        );
    }
}

/// `sum_i Phi_n,i load_i` over the six magnets, as a tree.
#[inline(always)]
fn generalized(shape: &[f64; LANES], load: &[f64; LANES]) -> f64 {
    (shape[0].mul_add(load[0], shape[1] * load[1]) + shape[2].mul_add(load[2], shape[3] * load[3]))
        + shape[4].mul_add(load[4], shape[5] * load[5])
}

impl GirderLanes {
    pub(crate) fn new(
        g: &Girder,
        model: &GirderModel,
        track: &TrackConfig,
        x_m: &[f64; MAGNETS],
        y_m: &[f64; MAGNETS],
    ) -> Self {
        let l = model.span_m;
        let mut lanes = Self {
            x_m: [0.0; LANES],
            y_m: [0.0; LANES],
            mean_scale: [0.0; LANES],
            heave_rates: ModeRates::default(),
            side_rates: ModeRates::default(),
            period_m: model.period_m,
            span_m: l,
            half_rigid_m: 0.5 * model.rigid_m,
            half_pole_m: 0.5 * model.pole_length_m,
            slope_scale: (2.0 / l).sqrt() / model.pole_length_m,
            inv_pole_m: 1.0 / model.pole_length_m,
            pole_cos: (PI * model.pole_length_m / l).cos(),
            pole_sin: (PI * model.pole_length_m / l).sin(),
            live: if track.roll_lateral {
                &[HEAVE[0], HEAVE[1], SIDE[0], SIDE[1]]
            } else {
                &[HEAVE[0], HEAVE[1]]
            },
            side_modes: track.roll_lateral,
            heave_count: model.count(ModeKind::Heave),
            lateral_count: model.count(ModeKind::Lateral),
            roll_count: model.count(ModeKind::Roll),
            shape_count: [ModeKind::Heave, ModeKind::Lateral, ModeKind::Roll]
                .map(|k| model.count(k))
                .into_iter()
                .max()
                .unwrap_or(0),
            front_lane: (0..MAGNETS).fold(0, |b, i| if x_m[i] > x_m[b] { i } else { b }),
            rear_lane: (0..MAGNETS).fold(0, |b, i| if x_m[i] < x_m[b] { i } else { b }),
            track: *track,
            run_s: track.run_s(g),
            profile: RailProfile::new(g, track),
            crosswind: CrosswindProfile::new(g, track),
        };
        lanes.x_m[..MAGNETS].copy_from_slice(x_m);
        lanes.y_m[..MAGNETS].copy_from_slice(y_m);
        for n in 1..=LANES {
            lanes.mean_scale[n - 1] = (2.0 / l).sqrt() * l / (n as f64 * PI * model.pole_length_m);
        }
        for mode in &model.modes {
            let (rates, lane) = match mode.kind {
                ModeKind::Heave => (&mut lanes.heave_rates, mode.n - 1),
                ModeKind::Lateral => (&mut lanes.side_rates, mode.n - 1),
                ModeKind::Roll => (&mut lanes.side_rates, MAX_GIRDER_SIDE_MODES + mode.n - 1),
            };
            rates.stiffness[lane] = -mode.omega_rad_s * mode.omega_rad_s;
            rates.damping[lane] = -2.0 * mode.damping_ratio * mode.omega_rad_s;
            rates.force_scale[lane] = 1.0 / mode.modal_mass;
        }
        lanes
    }

    /// The state lanes in use, position groups and rate groups (`f(j)` for each).
    #[inline(always)]
    pub(crate) fn each_live_lane(&self, mut f: impl FnMut(usize)) {
        for &at in self.live {
            for j in at..at + LANES {
                f(j);
                f(RATE + j);
            }
        }
    }

    /// The centre of gravity's place along the track and its speed at `t`.
    #[inline(always)]
    pub(crate) fn position(&self, t: f64) -> (f64, f64) {
        self.track.position(self.run_s, t)
    }

    /// The bogie's lateral place and yaw (`lateral_m`, `yaw_rad`) relative
    /// to the line through the rails' lateral places under the front and the
    /// rear magnets: what the lasers at those stations read.
    #[inline(always)]
    pub(crate) fn relative_lateral(
        &self,
        under: &Under,
        lateral_m: f64,
        yaw_rad: f64,
    ) -> (f64, f64) {
        let (f, r) = (self.front_lane, self.rear_lane);
        let yaw = (under.lateral_m[f] - under.lateral_m[r]) / (self.x_m[f] - self.x_m[r]);
        let at_cg = (-yaw).mul_add(self.x_m[f], under.lateral_m[f]);
        (lateral_m - at_cg, yaw_rad - yaw)
    }

    /// The beam under the front magnets' stations at `t` (see the module's slots).
    pub(crate) fn front_beam(&self, t: f64) -> i64 {
        let front = self.x_m.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        ((self.position(t).0 + front) / self.period_m).floor() as i64
    }

    /// The rail under every station at time `t` with the girder's state `g`.
    #[inline(always)]
    pub(crate) fn under(&self, t: f64, g: &GirderVec, under: &mut Under) {
        if under.placed_at_s != t {
            self.place(t, under);
        }
        (under.deflection_m, under.rail_rate_m_s) =
            modal_sums(g, HEAVE[0], 0, self.heave_count, under);
        if self.side_modes {
            let sides = MAX_GIRDER_SIDE_MODES;
            let (lat, lat_rate) = modal_sums(g, SIDE[0], 0, self.lateral_count, under);
            let (roll, roll_rate) = modal_sums(g, SIDE[0], sides, self.roll_count, under);
            under.lateral_m = lat;
            under.lateral_rate_m_s = lat_rate;
            for i in 0..LANES {
                under.deflection_m[i] = self.y_m[i].mul_add(roll[i], under.deflection_m[i]);
                under.rail_rate_m_s[i] = self.y_m[i].mul_add(roll_rate[i], under.rail_rate_m_s[i]);
            }
        }
        for i in 0..LANES {
            under.rail_m[i] = under.deflection_m[i] + under.profile_m[i];
            under.rail_rate_m_s[i] += under.profile_rate_m_s[i];
        }
    }

    /// What of [`Self::under`] depends on the bogie's place alone (at `t`):
    /// the stations' beams, the modes' pole-face means and their rates, the
    /// profile and the crosswind.
    #[inline(always)]
    fn place(&self, t: f64, under: &mut Under) {
        let (s_cg, v) = self.position(t);
        under.placed_at_s = t;
        let (period, l) = (self.period_m, self.span_m);
        let k = PI / l;
        // Every field is written below (the struct is the caller's, kept
        // between evaluations: neither cleared nor copied a kilobyte each time).
        under.s_cg_m = s_cg;
        let (mut ca, mut sa, mut cb, mut sb) =
            ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
        let (mut in_a, mut in_b) = ([0.0; LANES], [0.0; LANES]);
        // Straight arithmetic and single selects a lane (see plant.rs: a
        // `bool` per lane or a branch would make the loop scalar).
        for i in 0..LANES {
            let s = s_cg + self.x_m[i];
            // Place in a pair of beams, even then odd.
            let r = s - 2.0 * period * (s / (2.0 * period)).floor();
            let odd = r >= period;
            under.even[i] = if odd { 0.0 } else { 1.0 };
            let u = r - (if odd { period } else { 0.0 }) - self.half_rigid_m;
            let (ua, ub) = (u - self.half_pole_m, u + self.half_pole_m);
            in_a[i] = if (ua > 0.0) & (ua < l) { 1.0 } else { 0.0 };
            in_b[i] = if (ub > 0.0) & (ub < l) { 1.0 } else { 0.0 };
            // One series a lane: the far end is the near end turned through
            // the pole length; an end off the span is at 0 or pi exactly.
            // (Where the far end is on the span the near one lies within a
            // pole length of it, where the series holds to 1e-16.)
            let (c, s) = cos_sin_0_pi(k * ua);
            let (cr, sr) = (
                c.mul_add(self.pole_cos, -s * self.pole_sin),
                s.mul_add(self.pole_cos, c * self.pole_sin),
            );
            let end = |on: f64, u: f64, c: f64, s: f64| {
                let off = if u <= 0.0 { 1.0 } else { -1.0 };
                (
                    if on == 1.0 { c } else { off },
                    if on == 1.0 { s } else { 0.0 },
                )
            };
            (ca[i], sa[i]) = end(in_a[i], ua, c, s);
            (cb[i], sb[i]) = end(in_b[i], ub, cr, sr);
        }
        // cos n theta, sin n theta by Chebyshev's recurrence
        // (`cos (n + 1) t = 2 cos t cos n t - cos (n - 1) t`, the sine alike);
        // each mode's pole-face mean and slope, and what the slots'
        // coordinates make of them.
        let (twice_ca, twice_cb) = (ca.map(|c| 2.0 * c), cb.map(|c| 2.0 * c));
        let (mut ca0, mut sa0, mut cb0, mut sb0) =
            ([1.0; LANES], [0.0; LANES], [1.0; LANES], [0.0; LANES]);
        let slope_v = self.slope_scale * v;
        for n in 0..self.shape_count {
            (under.shape[n], under.slope_v[n]) = mode_lanes(
                self.mean_scale[n],
                slope_v,
                &ca,
                &cb,
                &sa,
                &sb,
                &in_a,
                &in_b,
            );
            chebyshev(&mut ca, &mut ca0, &twice_ca);
            chebyshev(&mut sa, &mut sa0, &twice_ca);
            chebyshev(&mut cb, &mut cb0, &twice_cb);
            chebyshev(&mut sb, &mut sb0, &twice_cb);
        }
        if let Some(profile) = &self.profile {
            for i in 0..LANES {
                (under.profile_m[i], under.profile_rate_m_s[i]) =
                    profile.patch_mean(s_cg + self.x_m[i], self.half_pole_m, self.inv_pole_m, v);
            }
        }
        if let Some(wind) = &self.crosswind {
            under.crosswind_n = wind.force_n(s_cg);
        }
    }

    /// The girder's rates in state `g` under the loads of the six magnets:
    /// `down_load_n` on the rail (down +) and `side_load_n` (+y), with the
    /// rail `under` them (Eq. 5.6 per slot and mode).
    #[inline(always)]
    pub(crate) fn rates(
        &self,
        g: &GirderVec,
        under: &Under,
        down_load_n: &[f64; MAGNETS],
        side_load_n: &[f64; MAGNETS],
        dg: &mut GirderVec,
    ) {
        for &at in self.live {
            for j in at..at + LANES {
                dg[j] = g[RATE + j];
            }
        }
        self.slot_rates::<0>(g, under, down_load_n, side_load_n, dg);
        self.slot_rates::<1>(g, under, down_load_n, side_load_n, dg);
    }

    /// [`Self::rates`] of slot `S` (0 even, 1 odd): its modes' generalized
    /// forces (Eq. 5.6) from the magnets on its beam, then each group's
    /// rates as one pass over its eight lanes (the unused modes' forces 0).
    #[inline(always)]
    fn slot_rates<const S: usize>(
        &self,
        g: &GirderVec,
        under: &Under,
        down_load_n: &[f64; MAGNETS],
        side_load_n: &[f64; MAGNETS],
        dg: &mut GirderVec,
    ) {
        let sh = &under.shape;
        // Each magnet's load on this slot's beam (zero on the other's).
        let mut down = [0.0; LANES];
        for i in 0..MAGNETS {
            let mine = (under.even[i] == 1.0) == (S == 0);
            down[i] = if mine { down_load_n[i] } else { 0.0 };
        }
        // Most of the time the whole bogie is on one beam: the other slot's
        // beam carries nothing, its generalized forces are zero.
        let loaded = (0..MAGNETS).any(|i| (under.even[i] == 1.0) == (S == 0));
        let mut force = [0.0; LANES];
        if loaded {
            for n in 0..self.heave_count {
                force[n] = generalized(&sh[n], &down);
            }
        }
        group_rates(g, HEAVE[S], &self.heave_rates, &force, dg);
        if self.side_modes {
            let (mut side, mut roll) = ([0.0; LANES], [0.0; LANES]);
            for i in 0..MAGNETS {
                let mine = (under.even[i] == 1.0) == (S == 0);
                side[i] = if mine { side_load_n[i] } else { 0.0 };
                roll[i] = down[i] * self.y_m[i];
            }
            let mut force = [0.0; LANES];
            if loaded {
                for n in 0..self.lateral_count {
                    force[n] = generalized(&sh[n], &side);
                }
                for n in 0..self.roll_count {
                    force[MAX_GIRDER_SIDE_MODES + n] = generalized(&sh[n], &roll);
                }
            }
            group_rates(g, SIDE[S], &self.side_rates, &force, dg);
        }
    }

    /// Sets the slot of `beam` at rest (its state and its rates in `dg`).
    pub(crate) fn clear_slot(beam: i64, g: &mut GirderVec, dg: &mut GirderVec) {
        let s = beam.rem_euclid(2) as usize;
        for base in [HEAVE[s], SIDE[s], RATE + HEAVE[s], RATE + SIDE[s]] {
            g[base..base + LANES].fill(0.0);
            dg[base..base + LANES].fill(0.0);
        }
    }

    /// The girder's static deflection under downward loads and side loads
    /// (`w^2 q = Q`), written into the positions of `g` (the rates zero).
    pub(crate) fn settle(
        &self,
        under: &Under,
        down_load_n: &[f64; MAGNETS],
        side_load_n: &[f64; MAGNETS],
        g: &mut GirderVec,
    ) {
        let rest = GirderVec::ZERO;
        let mut dg = GirderVec::ZERO;
        self.rates(&rest, under, down_load_n, side_load_n, &mut dg);
        for (group, rates) in [(HEAVE, &self.heave_rates), (SIDE, &self.side_rates)] {
            for s in group {
                for n in 0..LANES {
                    g[s + n] = if rates.stiffness[n] == 0.0 {
                        0.0
                    } else {
                        -dg[RATE + s + n] / rates.stiffness[n]
                    };
                    g[RATE + s + n] = 0.0;
                }
            }
        }
    }
}

/// The girder's state as the truth reports it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GirderTruth {
    /// The centre of gravity's place along the track (m) and its speed (m/s).
    pub position_m: f64,
    pub speed_m_s: f64,
    /// The beam under the centre of gravity.
    pub beam: i64,
    /// Modal coordinates of the even and the odd beam's slot: heave modes
    /// 1..8, and lateral 1..4 then roll 1..4 (m sqrt(m); roll rad sqrt(m)).
    pub heave: [[f64; LANES]; 2],
    pub side: [[f64; LANES]; 2],
    /// The girder's deflection under each magnet (pole-face mean, m, down).
    pub deflection_m: [f64; MAGNETS],
    /// The rail's displacement under each magnet: deflection and profile (m, down).
    pub rail_m: [f64; MAGNETS],
    /// The rail's displacement towards +y under each magnet (m).
    pub rail_lateral_m: [f64; MAGNETS],
    /// The crosswind's force on the bogie (N, +y).
    pub crosswind_n: f64,
}

impl GirderTruth {
    pub(crate) fn new(lanes: &GirderLanes, t: f64, g: &GirderVec, under: &Under) -> Self {
        let (position_m, speed_m_s) = lanes.position(t);
        let six = |a: &[f64; LANES]| -> [f64; MAGNETS] { std::array::from_fn(|i| a[i]) };
        let group = |at: usize| -> [f64; LANES] { std::array::from_fn(|n| g[at + n]) };
        Self {
            position_m,
            speed_m_s,
            beam: (position_m / lanes.period_m).floor() as i64,
            heave: [group(HEAVE[0]), group(HEAVE[1])],
            side: [group(SIDE[0]), group(SIDE[1])],
            deflection_m: six(&under.deflection_m),
            rail_m: six(&under.rail_m),
            rail_lateral_m: six(&under.lateral_m),
            crosswind_n: under.crosswind_n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The design tools' matrices at a vehicle position: each magnet on its
    /// own beam, the modes' pole-face means (the roll modes' times the
    /// magnet's y), nothing over a column.
    #[test]
    fn the_coupling_at_a_position_is_each_magnets_pole_face_shape_on_its_beam() {
        let p = BogieParams::odu_bogie().unwrap();
        let g = GirderModel::of(&p, true);
        let x: [f64; MAGNETS] = std::array::from_fn(|i| p.layout.magnets[i].x);
        let y: [f64; MAGNETS] = std::array::from_fn(|i| p.layout.magnets[i].y);
        // Over joint 1: the front and middle magnets on beam 1 (the middle
        // ones over its column), the rear ones on beam 0.
        let c = g.coupling_at(g.period_m, &x, &y);
        assert_eq!(c.beam, [1, 1, 1, 1, 0, 0]);
        for (m, mode) in g.modes.iter().enumerate() {
            for i in 0..MAGNETS {
                let (phi, slope) = g.pole_face_shape(mode.n, g.period_m + x[i]);
                let (v, l) = (c.vertical[m][i], c.lateral[m][i]);
                match mode.kind {
                    ModeKind::Heave => {
                        assert_eq!((v, l, c.vertical_slope[m][i]), (phi, 0.0, slope))
                    }
                    ModeKind::Roll => assert_eq!((v, l), (y[i] * phi, 0.0)),
                    ModeKind::Lateral => {
                        assert_eq!((v, l, c.lateral_slope[m][i]), (0.0, phi, slope))
                    }
                }
            }
            // Magnets 3 and 4 stand over the column: no coupling.
            assert_eq!((c.vertical[m][2], c.lateral[m][3]), (0.0, 0.0));
        }
        assert_eq!(g.modes.len(), 5 + 3 + 3);
    }

    #[test]
    fn the_series_cosine_and_sine_are_std_to_a_few_ulp() {
        for k in 0..=1000 {
            let theta = PI * k as f64 / 1000.0;
            let (c, s) = cos_sin_0_pi(theta);
            assert!((c - theta.cos()).abs() < 4e-16, "{theta}");
            assert!((s - theta.sin()).abs() < 4e-16, "{theta}");
        }
    }

    /// The pole-face mean is the shape's mean by quadrature, and the slope
    /// its derivative along the track, on the span, at its ends and over a column.
    #[test]
    fn the_pole_face_shape_is_the_mean_of_eq_5_5_and_its_slope_the_derivative() {
        let p = BogieParams::odu_bogie().unwrap();
        let g = GirderModel::of(&p, false);
        for &s in &[1.05, 1.2, 3.0, 13.5, 25.9, 26.1, 27.0, 40.0] {
            for n in 1..=5 {
                let (phi, slope) = g.pole_face_shape(n, s);
                let m = 2000;
                let mean = (0..m)
                    .map(|j| {
                        let x = s - 0.5 * g.pole_length_m
                            + g.pole_length_m * (j as f64 + 0.5) / m as f64;
                        let place = g.place(x);
                        g.shape(n, place.u_m)
                    })
                    .sum::<f64>()
                    / m as f64;
                assert!((phi - mean).abs() < 1e-6, "s {s} n {n}: {phi} vs {mean}");
                let h = 1e-6;
                let fd =
                    (g.pole_face_shape(n, s + h).0 - g.pole_face_shape(n, s - h).0) / (2.0 * h);
                assert!((slope - fd).abs() < 1e-6, "s {s} n {n}: {slope} vs {fd}");
            }
        }
    }
}
