//! Seeded Gaussian noise for many sensor channels at once.
//!
//! `W` xoshiro256++ streams (Blackman and Vigna 2019, seeded by SplitMix64
//! from the chain's seed, one stream after the other) each give one 64-bit
//! word a draw, and each word makes two independent standard normals by the
//! Box-Muller transform (Box and Muller 1958): a radius `sqrt(-2 ln u)` and a
//! direction uniform on the circle, whose cosine and sine are the two draws.
//!
//! - The radius: u = 1 - k 2^-38 from the word's high 38 bits k, so u lies in
//!   [2^-38, 1] and the radius below 7.26 (the tail beyond it, of probability
//!   2^-38, is left out). `ln u` by its exponent and `2 atanh((m - 1) / (m + 1))`
//!   of its mantissa m in [1/sqrt 2, sqrt 2], a series to s^17.
//! - The direction: an angle uniform in (0, pi/4) from the low 23 bits, its
//!   cosine and sine by their Taylor series (to phi^16 and phi^15), then one
//!   of the eight symmetries of the square from the next 3 bits (swap the two,
//!   negate either): the images of the first octant under them tile the circle.
//!
//! No tables and no rejection: every lane takes the same straight
//! (vectorized) pass of IEEE operations, fused multiply-adds rounding once,
//! so the draws are the same bits on every tier. They are standard normals
//! to within about 1e-15 relative, on a grain of 2^-38 in u and pi/4 2^-23
//! in the angle; bit-for-bit repeatable for a seed.

/// The word's bits that make u (its high 38) and the angle (its low 26: the
/// symmetry in the top 3, the angle within the octant in the low 23).
const RADIUS_BITS: u32 = 38;
const OCTANT_BITS: u32 = 23;
const OCTANT_MASK: u64 = (1 << OCTANT_BITS) - 1;

/// `2^52` as a double's bits: `from_bits(EXACT | n) - 2^52` is n exactly for n < 2^52.
const EXACT: u64 = 0x4330_0000_0000_0000;
const TWO_52: f64 = (1u64 << 52) as f64;

/// ln 2 in two parts (fdlibm's): `LN2_HI` ends in 21 zero bits, so
/// `e LN2_HI` is exact for the exponents here.
const LN2_HI: f64 = 0.693_147_180_369_123_8;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// 1 / (2j + 1), j = 0..=8: `atanh s = s sum t^j / (2j + 1)` with t = s^2.
const ATANH: [f64; 9] = [
    1.0,
    1.0 / 3.0,
    1.0 / 5.0,
    1.0 / 7.0,
    1.0 / 9.0,
    1.0 / 11.0,
    1.0 / 13.0,
    1.0 / 15.0,
    1.0 / 17.0,
];

/// `(-1)^j / (2j + 1)!`, j = 0..=11: `sin phi = phi sum SIN_SERIES[j] t^j`, t = phi^2
/// (the octant here takes the first 8 terms; the girder's half turn all 12).
pub(crate) const SIN_SERIES: [f64; 12] = [
    1.0,
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5040.0,
    1.0 / 362_880.0,
    -1.0 / 39_916_800.0,
    1.0 / 6_227_020_800.0,
    -1.0 / 1_307_674_368_000.0,
    1.0 / 355_687_428_096_000.0,
    -1.0 / 121_645_100_408_832_000.0,
    1.0 / 51_090_942_171_709_440_000.0,
    -1.0 / 25_852_016_738_884_976_640_000.0,
];

/// `(-1)^j / (2j)!`, j = 0..=11: `cos phi = sum COS_SERIES[j] t^j`, t = phi^2
/// (the octant takes the first 9 terms).
pub(crate) const COS_SERIES: [f64; 12] = [
    1.0,
    -1.0 / 2.0,
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40_320.0,
    -1.0 / 3_628_800.0,
    1.0 / 479_001_600.0,
    -1.0 / 87_178_291_200.0,
    1.0 / 20_922_789_888_000.0,
    -1.0 / 6_402_373_705_728_000.0,
    1.0 / 2_432_902_008_176_640_000.0,
    -1.0 / 1_124_000_727_777_607_680_000.0,
];

/// The first `N` terms of a series.
const fn first<const N: usize>(series: &[f64; 12]) -> [f64; N] {
    let mut out = [0.0; N];
    let mut j = 0;
    while j < N {
        out[j] = series[j];
        j += 1;
    }
    out
}

const SIN: [f64; 8] = first(&SIN_SERIES);
const COS: [f64; 9] = first(&COS_SERIES);

/// `sum c[j] t^j` (j = 0..7) given t^2 and t^4: Estrin's grouping, three
/// fused multiply-adds deep.
#[inline(always)]
fn poly7(c: &[f64; 8], t: f64, t2: f64, t4: f64) -> f64 {
    let low = c[3].mul_add(t, c[2]).mul_add(t2, c[1].mul_add(t, c[0]));
    let high = c[7].mul_add(t, c[6]).mul_add(t2, c[5].mul_add(t, c[4]));
    high.mul_add(t4, low)
}

/// `sum c[j] t^j` (j = 0..8) given t^2, t^4 and t^8: [`poly7`] and the last term.
#[inline(always)]
fn poly8(c: &[f64; 9], t: f64, t2: f64, t4: f64, t8: f64) -> f64 {
    c[8].mul_add(t8, poly7(&std::array::from_fn(|j| c[j]), t, t2, t4))
}

/// `-2 ln u` for u in (0, 1], u = 2^e m with m in [1/sqrt 2, sqrt 2]:
/// `-2 (e ln 2 + 2 atanh s)`, s = (m - 1) / (m + 1), |s| < 0.172 (the
/// series' first term left out is below 1e-15 of its sum). Bit operations,
/// IEEE arithmetic and selects only, so a loop over lanes vectorizes.
#[inline(always)]
fn minus_two_ln(u: f64) -> f64 {
    let bits = u.to_bits();
    // The biased exponent (u is positive and normal) as a double, exactly.
    let biased = f64::from_bits(EXACT | (bits >> 52)) - TWO_52;
    let mantissa = f64::from_bits((bits & ((1 << 52) - 1)) | 1f64.to_bits());
    let high = mantissa > std::f64::consts::SQRT_2;
    let m = if high { 0.5 * mantissa } else { mantissa };
    let e = if high {
        biased - 1022.0
    } else {
        biased - 1023.0
    };
    // m - 1 is exact (Sterbenz).
    let s = (m - 1.0) / (m + 1.0);
    let t = s * s;
    let (t2, t4) = (t * t, t * t * (t * t));
    let ln_m = 2.0 * s * poly8(&ATANH, t, t2, t4, t4 * t4);
    -2.0 * e.mul_add(LN2_HI, e.mul_add(LN2_LO, ln_m))
}

/// u in [2^-38, 1] from the word's high 38 bits k: `2 - (1 + k 2^-38)`, exact.
#[inline(always)]
fn radius_uniform(word: u64) -> f64 {
    2.0 - f64::from_bits(1f64.to_bits() | (word >> (64 - RADIUS_BITS)) << (52 - RADIUS_BITS))
}

/// The angle in (0, pi/4) from the word's low 23 bits j: `(j + 1/2) pi/4 2^-23`.
#[inline(always)]
fn octant_angle(word: u64) -> f64 {
    let j = f64::from_bits(EXACT | (word & OCTANT_MASK)) - TWO_52;
    (j + 0.5) * (std::f64::consts::FRAC_PI_4 / (1u64 << OCTANT_BITS) as f64)
}

/// The radius `sqrt(-2 ln u)` of one word.
#[inline(always)]
fn radius(word: u64) -> f64 {
    minus_two_ln(radius_uniform(word)).sqrt()
}

/// The cosine and sine of an angle in (0, pi/4), by their Taylor series.
#[inline(always)]
fn octant_cos_sin(phi: f64) -> (f64, f64) {
    let t = phi * phi;
    let (t2, t4) = (t * t, t * t * (t * t));
    (
        poly8(&COS, t, t2, t4, t4 * t4),
        phi * poly7(&SIN, t, t2, t4),
    )
}

/// The two standard normals of one word (see the module's documentation).
#[inline(always)]
fn box_muller(word: u64) -> (f64, f64) {
    let radius = radius(word);
    let (cos, sin) = octant_cos_sin(octant_angle(word));
    // The symmetry of the square from bits 23-25: swap, then the signs.
    let swap = (word >> OCTANT_BITS) & 1 == 1;
    let (a, b) = if swap { (sin, cos) } else { (cos, sin) };
    let sign = |bit: u32| ((word >> bit) & 1) << 63;
    (
        f64::from_bits((radius * a).to_bits() ^ sign(OCTANT_BITS + 1)),
        f64::from_bits((radius * b).to_bits() ^ sign(OCTANT_BITS + 2)),
    )
}

/// SplitMix64 (Steele, Lea and Flood 2014): the seeding xoshiro's authors give.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `2 W` lanes of standard normal draws from `W` streams, one per lane per
/// [`GaussianLanes::draw`].
#[derive(Debug, Clone)]
#[repr(C, align(64))]
pub struct GaussianLanes<const W: usize> {
    /// The streams' xoshiro256++ states, word by word (so a pass over the
    /// streams is a straight loop), cache-line aligned (`aligned.rs`).
    s: [[u64; W]; 4],
}

impl<const W: usize> GaussianLanes<W> {
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let mut s = [[0u64; W]; 4];
        for stream in 0..W {
            for word in &mut s {
                word[stream] = splitmix64(&mut sm);
            }
        }
        Self { s }
    }

    /// One standard normal draw on every lane: stream k's word gives lanes
    /// `[0][k]` (the cosine's) and `[1][k]` (the sine's).
    #[inline(always)]
    pub fn draw(&mut self) -> [[f64; W]; 2] {
        let mut words = [0u64; W];
        let [s0, s1, s2, s3] = &mut self.s;
        for k in 0..W {
            words[k] = s0[k]
                .wrapping_add(s3[k])
                .rotate_left(23)
                .wrapping_add(s0[k]);
            let t = s1[k] << 17;
            s2[k] ^= s0[k];
            s3[k] ^= s1[k];
            s1[k] ^= s2[k];
            s0[k] ^= s3[k];
            s2[k] ^= t;
            s3[k] = s3[k].rotate_left(45);
        }
        let mut out = [[0.0; W]; 2];
        for k in 0..W {
            (out[0][k], out[1][k]) = box_muller(words[k]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Words spread over every bit pattern: SplitMix64's, and the ends of
    /// both fields (k = 0 and k = 2^38 - 1; j = 0 and j = 2^23 - 1).
    fn sample_words() -> impl Iterator<Item = u64> {
        let mut state = 3;
        let ends = [
            0,
            u64::MAX,
            OCTANT_MASK,
            !OCTANT_MASK,
            1 << 26,
            (1 << 26) - 1,
        ];
        ends.into_iter()
            .chain((0..200_000).map(move |_| splitmix64(&mut state)))
    }

    #[test]
    fn the_radius_and_the_angle_are_the_exact_functions_to_a_few_ulp() {
        let (mut radius_err, mut angle_err) = (0.0f64, 0.0f64);
        let (mut smallest_u, mut largest_radius) = (1.0f64, 0.0f64);
        for word in sample_words() {
            let u = radius_uniform(word);
            assert!(u > 0.0 && u <= 1.0, "u {u}");
            smallest_u = smallest_u.min(u);
            // The radius against std's ln (correctly rounded to within an ulp).
            let exact = (-2.0 * u.ln()).sqrt();
            let ours = radius(word);
            largest_radius = largest_radius.max(ours);
            radius_err = radius_err.max((ours - exact).abs() / exact.max(f64::MIN_POSITIVE));
            // The angle's cosine and sine against std's.
            let phi = octant_angle(word);
            assert!(phi > 0.0 && phi < std::f64::consts::FRAC_PI_4);
            let (cos, sin) = octant_cos_sin(phi);
            angle_err = angle_err
                .max((cos - phi.cos()).abs())
                .max((sin - phi.sin()).abs());
        }
        assert_eq!(smallest_u, (-38f64).exp2(), "the word's 38 bits span u");
        assert!((largest_radius - (76.0 * std::f64::consts::LN_2).sqrt()).abs() < 1e-14);
        assert!(radius_err < 1e-15, "radius relative error {radius_err:e}");
        assert!(angle_err < 4e-16, "cos/sin error {angle_err:e}");
    }

    #[test]
    fn a_word_makes_a_point_of_the_plane_uniform_in_direction() {
        // The two draws of a word are r (cos, sin) of one angle: r is their
        // norm, and the eight symmetries put the angle in each octant alike.
        let mut octants = [0u32; 8];
        let n = 200_006.0f64;
        for word in sample_words() {
            let (a, b) = box_muller(word);
            let r = radius(word);
            assert!(
                (a.hypot(b) - r).abs() <= 4e-16 * r.max(1.0),
                "word {word:#x}"
            );
            let angle = b.atan2(a).rem_euclid(std::f64::consts::TAU);
            octants[(angle / std::f64::consts::FRAC_PI_4) as usize % 8] += 1;
        }
        for (o, &count) in octants.iter().enumerate() {
            let p = 1.0 / 8.0;
            let sigma = (n * p * (1.0 - p)).sqrt();
            assert!(
                (f64::from(count) - n * p).abs() < 5.0 * sigma,
                "octant {o}: {count}"
            );
        }
    }

    /// The fraction of draws beyond `k` standard deviations.
    fn beyond(draws: &[f64], k: f64) -> f64 {
        draws.iter().filter(|d| d.abs() > k).count() as f64 / draws.len() as f64
    }

    #[test]
    fn draws_are_standard_normal() {
        let mut lanes = GaussianLanes::<16>::new(7);
        let draws: Vec<f64> = (0..40_000)
            .flat_map(|_| lanes.draw().into_iter().flatten())
            .collect();
        let n = draws.len() as f64;
        let mean = draws.iter().sum::<f64>() / n;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n;
        let kurtosis = draws.iter().map(|d| (d - mean).powi(4)).sum::<f64>() / n / var.powi(2);
        assert!(mean.abs() < 0.003, "mean {mean}");
        assert!((var - 1.0).abs() < 0.005, "variance {var}");
        assert!((kurtosis - 3.0).abs() < 0.03, "kurtosis {kurtosis}");
        // Two-sided normal tail probabilities at 1, 2, 3 and 4 sigma.
        for (k, p) in [
            (1.0, 0.317_310_5),
            (2.0, 0.045_500_3),
            (3.0, 0.002_699_8),
            (4.0, 6.334e-5),
        ] {
            let seen = beyond(&draws, k);
            let sigma = (p * (1.0 - p) / n).sqrt();
            assert!((seen - p).abs() < 5.0 * sigma, "beyond {k}: {seen} vs {p}");
        }
    }

    #[test]
    fn lanes_are_independent_and_a_seed_repeats() {
        let mut a = GaussianLanes::<2>::new(1);
        let mut b = GaussianLanes::<2>::new(1);
        let mut c = GaussianLanes::<2>::new(2);
        let (mut same_seed_equal, mut other_seed_equal) = (true, 0);
        // Lanes [0][0] and [1][0] share a word, [0][0] and [0][1] do not.
        let (mut pair, mut streams) = (0.0, 0.0);
        for _ in 0..10_000 {
            let (x, y, z) = (a.draw(), b.draw(), c.draw());
            same_seed_equal &= x == y;
            other_seed_equal += usize::from(x == z);
            pair += x[0][0] * x[1][0];
            streams += x[0][0] * x[0][1];
        }
        assert!(same_seed_equal);
        assert_eq!(other_seed_equal, 0);
        for (which, sum) in [("a word's two draws", pair), ("two streams", streams)] {
            assert!((sum / 10_000.0).abs() < 0.05, "{which} correlate: {sum}");
        }
    }
}
