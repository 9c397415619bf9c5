//! The electromagnet laws of chapter 2, parametrized by [`MagnetParams`]:
//! levitation and lateral force with fringing (Eq. 2.20-2.21), inductance
//! (Eq. 2.9 times Eq. 2.31's lateral factor), flux density (Eq. 4.25), and
//! their linearization (Eq. 2.12-2.13, 4.31-4.33). Both the simulated plant
//! and the controllers use these, so there is one force law in the project
//! (ERRATA.md, Eq. 2.57).
//!
//! Conventions: `gap_m` is z, the distance from the rail's underside down to
//! the pole face; `lateral_m` is y, the magnet's offset from its rail's centre
//! line (any sign, the laws are even or odd in it). Forces are magnitudes of
//! attraction: the lift force pulls the magnet up, towards the rail.

use std::f64::consts::PI;

use crate::params::MagnetParams;

/// Precomputed constants of one magnet type.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagnetModel {
    /// mu0 N^2 L_m W_m / 4: the force coefficient of Eq. 2.20 (N m^2 / A^2).
    force_coeff: f64,
    /// mu0 N^2 L_m / 2: the prefactor of Eq. 2.9 (H m).
    inductance_coeff: f64,
    /// mu0 N / 2: the prefactor of Eq. 4.25 (T m / A).
    flux_coeff: f64,
    /// 2 / (pi W_m): the fringing term 2z/(pi W) of Eq. 2.20-2.21 per metre of gap (1/m).
    fringe_per_gap: f64,
    /// Pole width W_m (m).
    pub pole_width_m: f64,
    /// Pole face area A = L_m W_m (m^2), Eq. 2.56.
    pub pole_area_m2: f64,
    /// The flux density the iron saturates at (T).
    pub saturation_flux_density_t: f64,
    /// Its reciprocal (1/T): the hot path multiplies.
    inv_saturation_flux_density_t: f64,
}

/// How far (relative gap change, and change of w = y/z over the radius
/// sqrt(1 + w^2) of its series) [`MagnetModel::at_near`] expands around an
/// anchor before it evaluates exactly.
pub const ANCHOR_REACH: f64 = 1e-2;
/// How far an anchor may fall behind (a point's [`PointBank::anchor_distance`])
/// before a user should take a new one.
pub const ANCHOR_REFRESH: f64 = 1e-3;

/// `ln(1 + x)` for |x| <= 1e-2 by its series to x^6 (error below 2e-15),
/// `x ((1 - x/2) + x^2 (1/3 - x/4) + x^4 (1/5 - x/6))`: Estrin's grouping,
/// fused multiply-adds and constant coefficients keep the dependency chain
/// four operations deep (the plant's hot path waits on it every stage).
/// `mul_add` rounds once on every machine (an FMA instruction or libm's
/// exact `fma`), so the result is the same bits everywhere.
#[inline(always)]
fn ln1p_small(x: f64) -> f64 {
    let x2 = x * x;
    let x4 = x2 * x2;
    let low = (-0.5f64).mul_add(x, 1.0);
    let mid = (-0.25f64).mul_add(x, 1.0 / 3.0);
    let high = (-1.0f64 / 6.0).mul_add(x, 0.2);
    x * high.mul_add(x4, mid.mul_add(x2, low))
}

/// The order of the series in `w - w0` of `atan w` and `ln(1 + w^2)`.
const LATERAL_ORDER: usize = 7;

/// `c0 + sum a[k-1] x^k` (k = 1..7), given x^2 and x^4: Estrin's grouping,
/// four fused multiply-adds deep, as [`ln1p_small`].
#[inline(always)]
fn series7(c0: f64, a: &[f64; LATERAL_ORDER], x: f64, x2: f64, x4: f64) -> f64 {
    let low = a[3].mul_add(x, a[2]).mul_add(x2, a[1].mul_add(x, a[0]));
    let high = a[6].mul_add(x2, a[5].mul_add(x, a[4]));
    x.mul_add(high.mul_add(x4, low), c0)
}

/// `(1 + x)^(-1/8)` in the operating range (x = (B / B_sat)^8 below 1e-2,
/// B < 0.9 B_sat): the binomial series to x^4, exact to 4e-12, as
/// `(1 - x/8) + x^2 (9/128 - 51 x/1024) + x^4 1275/32768`.
#[inline(always)]
fn saturation_series(r8: f64) -> f64 {
    let r2 = r8 * r8;
    let low = (-0.125f64).mul_add(r8, 1.0);
    let mid = (-51.0f64 / 1024.0).mul_add(r8, 9.0 / 128.0);
    (1275.0 / 32768.0 * r2).mul_add(r2, mid.mul_add(r2, low))
}

/// The larger of two values as one machine max (`f64::max` also weighs
/// NaNs, three instructions a vector lane; a NaN state gives NaN terms
/// whichever way it is then judged). For hot loops that must vectorize.
#[inline(always)]
pub fn larger(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// The smaller of two values as one machine min (see [`larger`]).
#[inline(always)]
pub fn smaller(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// Whether `test` holds for any of `values`, so a loop over magnets tests
/// once whether any needs its exact form. Every lane is tested (no early
/// exit), so the tests are one vector compare and the answer one mask test.
#[inline(always)]
pub fn any_lane<const N: usize>(values: &[f64; N], test: impl Fn(f64) -> bool) -> bool {
    let mut any = false;
    for &v in values {
        any |= test(v);
    }
    any
}

/// `(1 + x)^(-1/8)` by three square roots.
#[inline(always)]
fn saturation_exact(r8: f64) -> f64 {
    1.0 / (1.0 + r8).sqrt().sqrt().sqrt()
}

/// `factor` with the exact form wherever `r8` lies beyond the series'
/// range. Out of line and rarely called, like
/// `MagnetModel::exact_out_of_reach` (square roots and a division round
/// the same in any instruction set).
#[cold]
#[inline(never)]
fn exact_beyond_the_series<const N: usize>(mut factor: [f64; N], r8: &[f64; N]) -> [f64; N] {
    for i in 0..N {
        if r8[i] >= SATURATION_SERIES_BELOW {
            factor[i] = saturation_exact(r8[i]);
        }
    }
    factor
}

/// The transcendental terms of the laws at one (gap, offset).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawTerms {
    pub gap_m: f64,
    pub inv_gap: f64,
    /// w = y / z.
    pub w: f64,
    pub atan_w: f64,
    pub ln1p_w2: f64,
    pub ln_gap: f64,
}

/// An expansion point for [`MagnetModel::at_near`] / [`MagnetModel::terms_near`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagnetAnchor {
    terms: LawTerms,
    /// 1 / sqrt(1 + w0^2): the series in w - w0 converge within sqrt(1 + w0^2),
    /// the distance from w0 to the poles of `atan` and `ln(1 + w^2)` at +-i.
    inv_lateral_radius: f64,
    /// Taylor coefficients of `atan w` and of `ln(1 + w^2)` at w0, of
    /// (w - w0)^1 to (w - w0)^7.
    atan_series: [f64; LATERAL_ORDER],
    ln1p_w2_series: [f64; LATERAL_ORDER],
}

/// `N` magnets' anchors, one array per term, so that [`MagnetModel::points_near`]
/// runs over all of them in straight loops the compiler vectorizes. Aligned
/// to a cache line: with N = 8 each array is one line, and a vector load
/// never splits across two.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub struct AnchorBank<const N: usize> {
    gap_m: [f64; N],
    inv_gap: [f64; N],
    w: [f64; N],
    atan_w: [f64; N],
    ln1p_w2: [f64; N],
    ln_gap: [f64; N],
    inv_lateral_radius: [f64; N],
    /// Coefficient by coefficient across the slots.
    atan_series: [[f64; N]; LATERAL_ORDER],
    ln1p_w2_series: [[f64; N]; LATERAL_ORDER],
}

impl<const N: usize> AnchorBank<N> {
    /// Every slot holding `anchor`.
    pub fn filled(anchor: &MagnetAnchor) -> Self {
        let mut bank = Self {
            gap_m: [0.0; N],
            inv_gap: [0.0; N],
            w: [0.0; N],
            atan_w: [0.0; N],
            ln1p_w2: [0.0; N],
            ln_gap: [0.0; N],
            inv_lateral_radius: [0.0; N],
            atan_series: [[0.0; N]; LATERAL_ORDER],
            ln1p_w2_series: [[0.0; N]; LATERAL_ORDER],
        };
        for i in 0..N {
            bank.set(i, anchor);
        }
        bank
    }

    /// Slot `i`'s anchor.
    #[inline(always)]
    pub fn get(&self, i: usize) -> MagnetAnchor {
        MagnetAnchor {
            terms: LawTerms {
                gap_m: self.gap_m[i],
                inv_gap: self.inv_gap[i],
                w: self.w[i],
                atan_w: self.atan_w[i],
                ln1p_w2: self.ln1p_w2[i],
                ln_gap: self.ln_gap[i],
            },
            inv_lateral_radius: self.inv_lateral_radius[i],
            atan_series: std::array::from_fn(|k| self.atan_series[k][i]),
            ln1p_w2_series: std::array::from_fn(|k| self.ln1p_w2_series[k][i]),
        }
    }

    /// Puts `anchor` into slot `i`.
    #[inline(always)]
    pub fn set(&mut self, i: usize, anchor: &MagnetAnchor) {
        let t = &anchor.terms;
        self.gap_m[i] = t.gap_m;
        self.inv_gap[i] = t.inv_gap;
        self.w[i] = t.w;
        self.atan_w[i] = t.atan_w;
        self.ln1p_w2[i] = t.ln1p_w2;
        self.ln_gap[i] = t.ln_gap;
        self.inv_lateral_radius[i] = anchor.inv_lateral_radius;
        for k in 0..LATERAL_ORDER {
            self.atan_series[k][i] = anchor.atan_series[k];
            self.ln1p_w2_series[k][i] = anchor.ln1p_w2_series[k];
        }
    }
}

/// The laws' factors at `N` points, one array per factor (the fields of
/// [`MagnetPoint`], plus 1 / z); aligned like [`AnchorBank`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub struct PointBank<const N: usize> {
    pub inv_gap: [f64; N],
    pub inv_gap2: [f64; N],
    pub rho: [f64; N],
    pub epsilon: [f64; N],
    pub bracket_over_gap: [f64; N],
    pub inductance_h: [f64; N],
    pub inv_inductance_per_h: [f64; N],
    /// How far each point lies from its anchor: the larger of the relative
    /// gap change and |w - w0| / sqrt(1 + w0^2) (beyond [`ANCHOR_REACH`] the
    /// point was evaluated exactly).
    pub anchor_distance: [f64; N],
}

impl<const N: usize> PointBank<N> {
    /// Point `i`.
    #[inline(always)]
    pub fn get(&self, i: usize) -> MagnetPoint {
        MagnetPoint {
            inv_gap2: self.inv_gap2[i],
            rho: self.rho[i],
            epsilon: self.epsilon[i],
            bracket_over_gap: self.bracket_over_gap[i],
            inductance_h: self.inductance_h[i],
            inv_inductance_per_h: self.inv_inductance_per_h[i],
        }
    }

    /// Takes `exact`'s lanes wherever a point lies out of its anchor's
    /// reach (one select a lane and factor: the bank stays in registers).
    #[inline(always)]
    fn take_out_of_reach(&mut self, exact: &Self) {
        let d = self.anchor_distance;
        let pick = |mine: &mut [f64; N], theirs: &[f64; N]| {
            for i in 0..N {
                mine[i] = if d[i] > ANCHOR_REACH {
                    theirs[i]
                } else {
                    mine[i]
                };
            }
        };
        pick(&mut self.inv_gap, &exact.inv_gap);
        pick(&mut self.inv_gap2, &exact.inv_gap2);
        pick(&mut self.rho, &exact.rho);
        pick(&mut self.epsilon, &exact.epsilon);
        pick(&mut self.bracket_over_gap, &exact.bracket_over_gap);
        pick(&mut self.inductance_h, &exact.inductance_h);
        pick(&mut self.inv_inductance_per_h, &exact.inv_inductance_per_h);
    }

    #[inline(always)]
    fn set(&mut self, i: usize, terms: &LawTerms, point: &MagnetPoint) {
        self.inv_gap[i] = terms.inv_gap;
        self.inv_gap2[i] = point.inv_gap2;
        self.rho[i] = point.rho;
        self.epsilon[i] = point.epsilon;
        self.bracket_over_gap[i] = point.bracket_over_gap;
        self.inductance_h[i] = point.inductance_h;
        self.inv_inductance_per_h[i] = point.inv_inductance_per_h;
    }
}

/// Below this `(B / B_sat)^8` [`MagnetModel::saturation_factor`] takes its series.
const SATURATION_SERIES_BELOW: f64 = 1e-2;

/// The terms of the laws at one (gap, offset), from [`MagnetModel::at`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagnetPoint {
    /// 1 / z^2.
    pub inv_gap2: f64,
    /// rho(y, z) of Eq. 2.20.
    pub rho: f64,
    /// epsilon(y, z) of Eq. 2.21.
    pub epsilon: f64,
    /// The bracket of Eq. 4.25 over z (1/m).
    pub bracket_over_gap: f64,
    /// L(z, y) (H).
    pub inductance_h: f64,
    /// 1 / L(z, y) (1/H), by a division of its own, not of L: a coil's
    /// current rate waits on one division, not two, and where L itself is
    /// not read its division is not done.
    pub inv_inductance_per_h: f64,
}

impl MagnetModel {
    pub fn new(p: &MagnetParams) -> Self {
        let mu_n2 = p.mu0 * p.turns * p.turns;
        Self {
            force_coeff: mu_n2 * p.pole_length_m * p.pole_width_m / 4.0,
            inductance_coeff: mu_n2 * p.pole_length_m / 2.0,
            flux_coeff: p.mu0 * p.turns / 2.0,
            fringe_per_gap: 2.0 / (PI * p.pole_width_m),
            pole_width_m: p.pole_width_m,
            pole_area_m2: p.pole_length_m * p.pole_width_m,
            saturation_flux_density_t: p.saturation_flux_density_t,
            inv_saturation_flux_density_t: 1.0 / p.saturation_flux_density_t,
        }
    }

    /// The gap- and offset-dependent terms of every law at (z, y), with each
    /// transcendental function evaluated once: one atan and two logs.
    pub fn at(&self, gap_m: f64, lateral_m: f64) -> MagnetPoint {
        self.point(&self.terms(gap_m, lateral_m))
    }

    /// The transcendental terms at (z, y), evaluated exactly.
    #[inline(always)]
    pub fn terms(&self, gap_m: f64, lateral_m: f64) -> LawTerms {
        let inv_gap = 1.0 / gap_m;
        let w = lateral_m * inv_gap;
        LawTerms {
            gap_m,
            inv_gap,
            w,
            atan_w: w.atan(),
            ln1p_w2: (w * w).ln_1p(),
            ln_gap: gap_m.ln(),
        }
    }

    /// An expansion point at (z, y) for [`Self::at_near`] and [`Self::terms_near`].
    pub fn anchor(&self, gap_m: f64, lateral_m: f64) -> MagnetAnchor {
        let terms = self.terms(gap_m, lateral_m);
        let w0 = terms.w;
        let q0 = w0.mul_add(w0, 1.0);
        // 1 / (1 + w^2) = sum c_j (w - w0)^j, from
        // (q0 + 2 w0 (w - w0) + (w - w0)^2) sum c_j (w - w0)^j = 1.
        let mut c = [0.0; LATERAL_ORDER];
        c[0] = 1.0 / q0;
        for j in 1..LATERAL_ORDER {
            let before = if j >= 2 { c[j - 2] } else { 0.0 };
            c[j] = -(2.0 * w0).mul_add(c[j - 1], before) / q0;
        }
        // d atan w / dw = 1 / (1 + w^2) and d ln(1 + w^2) / dw = 2 w / (1 + w^2),
        // integrated term by term.
        let mut atan_series = [0.0; LATERAL_ORDER];
        let mut ln1p_w2_series = [0.0; LATERAL_ORDER];
        for k in 1..=LATERAL_ORDER {
            let before = if k >= 2 { c[k - 2] } else { 0.0 };
            atan_series[k - 1] = c[k - 1] / k as f64;
            ln1p_w2_series[k - 1] = 2.0 * w0.mul_add(c[k - 1], before) / k as f64;
        }
        MagnetAnchor {
            terms,
            inv_lateral_radius: 1.0 / q0.sqrt(),
            atan_series,
            ln1p_w2_series,
        }
    }

    /// The terms at (z, y) near `anchor`, from series in the distance to it
    /// (no transcendental calls): `ln z = ln z0 + ln(1 + r)` with
    /// r = (z - z0) / z0, and `atan w`, `ln(1 + w^2)` by their Taylor series
    /// in w - w0, each taken far enough to agree with [`Self::terms`] to about
    /// 1e-14. The flag is false when (z, y) lies farther than
    /// [`ANCHOR_REACH`]: the terms are then not to be used.
    #[inline(always)]
    pub fn terms_near(&self, a: &MagnetAnchor, gap_m: f64, lateral_m: f64) -> (LawTerms, bool) {
        let (terms, distance) = self.series_near(a, gap_m, lateral_m);
        (terms, distance <= ANCHOR_REACH)
    }

    /// [`Self::terms_near`]'s series, with the distance to compare with
    /// [`ANCHOR_REACH`]: the larger of |r| and |w - w0| / sqrt(1 + w0^2) (the
    /// series' remainders are below 1e-16 within it). Branch-free, so a loop
    /// over magnets is vectorized; no division but 1/z, so the lateral terms
    /// wait on it alone.
    #[inline(always)]
    fn series_near(&self, a: &MagnetAnchor, gap_m: f64, lateral_m: f64) -> (LawTerms, f64) {
        let t0 = &a.terms;
        let r = (gap_m - t0.gap_m) * t0.inv_gap;
        let inv_gap = 1.0 / gap_m;
        let w = lateral_m * inv_gap;
        let dw = w - t0.w;
        let (dw2, distance) = (dw * dw, larger(r.abs(), dw.abs() * a.inv_lateral_radius));
        let dw4 = dw2 * dw2;
        let terms = LawTerms {
            gap_m,
            inv_gap,
            w,
            atan_w: series7(t0.atan_w, &a.atan_series, dw, dw2, dw4),
            ln1p_w2: series7(t0.ln1p_w2, &a.ln1p_w2_series, dw, dw2, dw4),
            ln_gap: t0.ln_gap + ln1p_small(r),
        };
        (terms, distance)
    }

    /// The terms at (z, y) near `anchor` by [`Self::terms_near`], or exactly
    /// when it is out of reach.
    pub fn at_near(&self, a: &MagnetAnchor, gap_m: f64, lateral_m: f64) -> MagnetPoint {
        match self.terms_near(a, gap_m, lateral_m) {
            (terms, true) => self.point(&terms),
            (_, false) => self.at(gap_m, lateral_m),
        }
    }

    /// [`Self::at_near`] at `N` points, point i near anchor i: the series for
    /// all of them in one branch-free (vectorizable) pass, then the exact laws
    /// for any point out of its anchor's reach (one test of all the points,
    /// not a branch per point). Point by point the same numbers as
    /// [`Self::at_near`].
    #[inline(always)]
    pub fn points_near<const N: usize>(
        &self,
        anchors: &AnchorBank<N>,
        gap_m: &[f64; N],
        lateral_m: &[f64; N],
    ) -> PointBank<N> {
        // Each factor filled lane by lane in a straight loop into a local,
        // and the bank built once from them (no zeros stored to overwrite).
        let (mut inv_gap, mut inv_gap2, mut rho, mut epsilon) =
            ([0.0; N], [0.0; N], [0.0; N], [0.0; N]);
        let (mut bracket_over_gap, mut inductance_h, mut inv_inductance_per_h, mut distance) =
            ([0.0; N], [0.0; N], [0.0; N], [0.0; N]);
        for i in 0..N {
            let (terms, d) = self.series_near(&anchors.get(i), gap_m[i], lateral_m[i]);
            let point = self.point(&terms);
            inv_gap[i] = terms.inv_gap;
            inv_gap2[i] = point.inv_gap2;
            rho[i] = point.rho;
            epsilon[i] = point.epsilon;
            bracket_over_gap[i] = point.bracket_over_gap;
            inductance_h[i] = point.inductance_h;
            inv_inductance_per_h[i] = point.inv_inductance_per_h;
            distance[i] = d;
        }
        let mut bank = PointBank {
            inv_gap,
            inv_gap2,
            rho,
            epsilon,
            bracket_over_gap,
            inductance_h,
            inv_inductance_per_h,
            anchor_distance: distance,
        };
        if any_lane(&distance, |d| d > ANCHOR_REACH) {
            let exact = self.exact_out_of_reach(gap_m, lateral_m, distance);
            bank.take_out_of_reach(&exact);
        }
        bank
    }

    /// The exact laws at the points out of their anchors' reach (the other
    /// lanes are left 0). Out of line and rarely called, so that the common
    /// path keeps its bank in registers; the same bits in any instruction
    /// set (libm's atan and ln, mul_add rounding once).
    #[cold]
    #[inline(never)]
    fn exact_out_of_reach<const N: usize>(
        &self,
        gap_m: &[f64; N],
        lateral_m: &[f64; N],
        distance: [f64; N],
    ) -> PointBank<N> {
        let mut bank = PointBank {
            inv_gap: [0.0; N],
            inv_gap2: [0.0; N],
            rho: [0.0; N],
            epsilon: [0.0; N],
            bracket_over_gap: [0.0; N],
            inductance_h: [0.0; N],
            inv_inductance_per_h: [0.0; N],
            anchor_distance: distance,
        };
        for i in 0..N {
            if distance[i] > ANCHOR_REACH {
                let terms = self.terms(gap_m[i], lateral_m[i]);
                bank.set(i, &terms, &self.point(&terms));
            }
        }
        bank
    }

    /// Every law's gap- and offset-dependent factor from the terms.
    #[inline(always)]
    pub fn point(&self, t: &LawTerms) -> MagnetPoint {
        let fringe = self.fringe_per_gap * t.gap_m;
        // The bracket of Eq. 2.31 / 4.25: 1 + 2z/(pi W) [1 + ln(1 + w^2)/2 - w atan w].
        let w_atan_w = t.w * t.atan_w;
        let bracket = fringe.mul_add(0.5f64.mul_add(t.ln1p_w2, 1.0) - w_atan_w, 1.0);
        let bracket_centred = 1.0 + fringe;
        // Eq. 2.9, as printed: ln(1/z) with z in metres.
        let eq2_9 =
            self.inductance_coeff * self.pole_width_m.mul_add(t.inv_gap, -2.0 / PI * t.ln_gap);
        MagnetPoint {
            inv_gap2: t.inv_gap * t.inv_gap,
            // rho of Eq. 2.20: 1 + 2z/(pi W) (1 - w atan w).
            rho: fringe.mul_add(1.0 - w_atan_w, 1.0),
            // epsilon of Eq. 2.21: 2z/(pi W) atan w.
            epsilon: fringe * t.atan_w,
            bracket_over_gap: bracket * t.inv_gap,
            // Eq. 2.9 times Eq. 2.31's lateral factor L231(z, y) / L231(z, 0).
            inductance_h: eq2_9 / bracket_centred * bracket,
            inv_inductance_per_h: bracket_centred / (eq2_9 * bracket),
        }
    }

    /// rho(y, z) of Eq. 2.20: the fringing factor of the lift force.
    pub fn rho(&self, gap_m: f64, lateral_m: f64) -> f64 {
        self.at(gap_m, lateral_m).rho
    }

    /// epsilon(y, z) of Eq. 2.21: the fringing factor of the lateral force.
    pub fn epsilon(&self, gap_m: f64, lateral_m: f64) -> f64 {
        self.at(gap_m, lateral_m).epsilon
    }

    /// mu0 N^2 I^2 L_m W_m / (4 z^2), the common factor of Eq. 2.20-2.21 (N).
    fn force_scale(&self, current_a: f64, gap_m: f64) -> f64 {
        self.force_coeff * current_a * current_a / (gap_m * gap_m)
    }

    /// Lift force, Eq. 2.20 (N, towards the rail).
    pub fn lift_force_n(&self, current_a: f64, gap_m: f64, lateral_m: f64) -> f64 {
        self.lift_at(&self.at(gap_m, lateral_m), current_a)
    }

    /// Lift force at a point already evaluated.
    #[inline(always)]
    pub fn lift_at(&self, point: &MagnetPoint, current_a: f64) -> f64 {
        current_a * current_a * (self.force_coeff * point.inv_gap2 * point.rho)
    }

    /// Lateral force on the magnet, Eq. 2.21 (N, in +y). It pulls the magnet
    /// back towards its rail's centre line: negative for a positive offset.
    pub fn lateral_force_n(&self, current_a: f64, gap_m: f64, lateral_m: f64) -> f64 {
        self.lateral_at(&self.at(gap_m, lateral_m), current_a)
    }

    /// Lateral force at a point already evaluated.
    #[inline(always)]
    pub fn lateral_at(&self, point: &MagnetPoint, current_a: f64) -> f64 {
        -(current_a * current_a) * (self.force_coeff * point.inv_gap2 * point.epsilon)
    }

    /// The current that makes the lift force `force_n` at this gap and
    /// offset: the exact inversion of Eq. 2.20 (A). Zero for no force.
    pub fn current_for_lift_a(&self, force_n: f64, gap_m: f64, lateral_m: f64) -> f64 {
        let point = self.at(gap_m, lateral_m);
        (force_n.max(0.0) / (self.force_coeff * point.inv_gap2 * point.rho)).sqrt()
    }

    /// Inductance (H): Eq. 2.9 for the gap, times Eq. 2.31's lateral factor
    /// `L231(z, y) / L231(z, 0)` (the model odu-bogie.toml names).
    pub fn inductance_h(&self, gap_m: f64, lateral_m: f64) -> f64 {
        self.at(gap_m, lateral_m).inductance_h
    }

    /// Flux density at the pole face, Eq. 4.25 (T).
    pub fn flux_density_t(&self, current_a: f64, gap_m: f64, lateral_m: f64) -> f64 {
        self.flux_density_at(&self.at(gap_m, lateral_m), current_a)
    }

    /// Flux density at a point already evaluated.
    #[inline(always)]
    pub fn flux_density_at(&self, point: &MagnetPoint, current_a: f64) -> f64 {
        current_a * (self.flux_coeff * point.bracket_over_gap)
    }

    /// The factor by which saturation lowers the flux density of Eq. 4.25:
    /// `B_sat / B` for B far above `B_sat`, 1 far below,
    /// `(1 + (B / B_sat)^8)^(-1/8)` in between. Chapter 2's laws leave
    /// saturation out; the simulated plant multiplies B by this factor and the
    /// force (which goes as B^2, Eq. 2.57) by its square.
    #[inline(always)]
    pub fn saturation_factor(&self, flux_density_t: f64) -> f64 {
        let r8 = self.saturation_ratio8(flux_density_t);
        if r8 < SATURATION_SERIES_BELOW {
            saturation_series(r8)
        } else {
            saturation_exact(r8)
        }
    }

    /// [`Self::saturation_factor`] of `N` flux densities: the series for all
    /// in one vectorizable pass, the exact form for any beyond its range.
    #[inline(always)]
    pub fn saturation_factors<const N: usize>(&self, flux_density_t: &[f64; N]) -> [f64; N] {
        let mut r8 = [0.0; N];
        let mut factor = [0.0; N];
        for i in 0..N {
            r8[i] = self.saturation_ratio8(flux_density_t[i]);
            factor[i] = saturation_series(r8[i]);
        }
        if any_lane(&r8, |r| r >= SATURATION_SERIES_BELOW) {
            factor = exact_beyond_the_series(factor, &r8);
        }
        factor
    }

    /// (B / B_sat)^8.
    #[inline(always)]
    fn saturation_ratio8(&self, flux_density_t: f64) -> f64 {
        let r = flux_density_t * self.inv_saturation_flux_density_t;
        let r2 = r * r;
        let r4 = r2 * r2;
        r4 * r4
    }

    /// Flux through the pole face, Phi = B A (Eq. 2.56 with Eq. 4.25), Wb.
    pub fn flux_wb(&self, flux_density_t: f64) -> f64 {
        flux_density_t * self.pole_area_m2
    }

    /// The gap implied by a flux density and a current at y = 0, inverting
    /// Eq. 2.55: `B = mu0 N I / (2 z) + mu0 N I / (pi W)`. `None` when the
    /// reading cannot come from a positive gap (B at or below the fringing term).
    pub fn gap_from_flux_m(&self, flux_density_t: f64, current_a: f64) -> Option<f64> {
        let fringe = 2.0 * self.flux_coeff * current_a / (PI * self.pole_width_m);
        let core = flux_density_t - fringe;
        let gap = self.flux_coeff * current_a / core;
        (core.abs() > f64::EPSILON && gap > 0.0 && gap.is_finite()).then_some(gap)
    }

    /// The current at which one magnet carries `force_n` at `gap_m`, y = 0.
    pub fn equilibrium_current_a(&self, force_n: f64, gap_m: f64) -> f64 {
        self.current_for_lift_a(force_n, gap_m, 0.0)
    }

    /// Linearization of the lift force at (I0, z0, y0): the partial
    /// derivatives of Eq. 2.20. At y0 = 0 they are Eq. 2.12 (`k_z`, here with
    /// the sign of dF/dz, i.e. negative) and Eq. 2.13 (`k_i`); `k_y` is the
    /// derivative in y derived from Eq. 2.20 (Eq. 4.32 as printed carries an
    /// extra W_m, ERRATA.md).
    pub fn lift_gradients(&self, current_a: f64, gap_m: f64, lateral_m: f64) -> ForceGradients {
        let z = gap_m;
        let y = lateral_m;
        let s = self.force_scale(current_a, z);
        let rho = self.rho(z, y);
        let w = self.pole_width_m;
        // rho = 1 + (2/(pi W)) (z - y atan(y/z))
        // d rho/dz = (2/(pi W)) (1 + y^2 / (z^2 + y^2))
        // d rho/dy = -(2/(pi W)) (atan(y/z) + y z / (z^2 + y^2))
        let r2 = z * z + y * y;
        let drho_dz = 2.0 / (PI * w) * (1.0 + y * y / r2);
        let drho_dy = -2.0 / (PI * w) * ((y / z).atan() + y * z / r2);
        ForceGradients {
            dforce_dgap_n_per_m: -2.0 * s / z * rho + s * drho_dz,
            // 2 F / I, written without dividing by I so it is 0, not NaN, at I = 0.
            dforce_dcurrent_n_per_a: 2.0 * self.force_coeff * current_a / (z * z) * rho,
            dforce_dlateral_n_per_m: s * drho_dy,
        }
    }
}

/// Partial derivatives of the lift force (N/m, N/A, N/m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceGradients {
    /// dF/dz: negative, the negative spring of Eq. 2.12.
    pub dforce_dgap_n_per_m: f64,
    /// dF/dI: Eq. 2.13.
    pub dforce_dcurrent_n_per_a: f64,
    /// dF/dy.
    pub dforce_dlateral_n_per_m: f64,
}
