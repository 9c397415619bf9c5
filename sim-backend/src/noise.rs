//! Seeded Gaussian noise for many sensor channels at once.
//!
//! `W` xoshiro256++ streams (Blackman and Vigna 2019, seeded by SplitMix64
//! from the chain's seed, one stream after the other) each give one 64-bit
//! word a draw, and each 32-bit half of a word makes one lane's standard
//! normal by the ziggurat (Marsaglia and Tsang 2000) of 1024 layers, built
//! by the recursion of Doornik's ZIGNOR (which at 256 layers gives ZIGNOR's
//! and rand_distr's tables) and used with ZIGNOR's symmetric uniform and
//! rectangle test: the half's low 10 bits pick the layer i, its high 22 bits
//! a uniform u in (-1, 1) (`(2j + 1) / 2^22` for the signed 22-bit j:
//! symmetric about 0, never 0), and the sample `u x_i` is taken when it lies
//! inside the layer's rectangle, `|u| < x_(i+1) / x_i`, 99.57 % of the time.
//! That fast path runs for all lanes in one straight (vectorized) pass, as a
//! test of the half against a per-layer bound. A lane outside its rectangle
//! (about one 32-lane draw in eight has one) finishes the ziggurat's wedge or
//! tail test, and after a rejection draws anew from a scalar xoshiro256++
//! stream of its own, whose 64-bit words give the layer (low 10 bits) and a
//! uniform in [-1, 1) (high 52 bits). The draws are exact standard normals
//! up to the uniforms' grain (the fast path's samples are multiples of
//! 2^-22 x_i), bit-for-bit repeatable for a seed.

/// The bits of a fast-path half word that pick its layer, and the layer count.
const LAYER_BITS: u32 = 10;
const LAYERS: usize = 1 << LAYER_BITS;
const LAYER_MASK: u32 = (1 << LAYER_BITS) - 1;
/// The base layer's right edge, `r`, and the layers' common area, `v`, for
/// 1024 layers: v = r f(r) + the tail's area beyond r, and the top layer
/// closes at f(0) = 1 (solved to 60 digits).
const R: f64 = 4.038_849_846_109_504;
const V: f64 = 0.001_226_324_646_353_088;
/// A fast-path word with its layer bits cleared is `2^31 u`.
const WORD_SCALE: f64 = 1.0 / (1u64 << 31) as f64;

/// The right edges `x_0..=x_layers` of a ziggurat of `layers` layers of area
/// `v` with its base layer's edge at `r`, as ZIGNOR builds them: x_0 = v / f(r)
/// for the base strip and its tail, x_1 = r, x_layers = 0.
fn edges(layers: usize, r: f64, v: f64) -> Vec<f64> {
    let mut x = vec![0.0; layers + 1];
    x[0] = v / density(r);
    x[1] = r;
    for i in 2..layers {
        // Each layer has area v: x_(i-1) (f(x_i) - f(x_(i-1))) = v.
        x[i] = (-2.0 * (v / x[i - 1] + density(x[i - 1])).ln()).sqrt();
    }
    x
}

/// The layers' right edges `x_i` and the density `f(x_i) = exp(-x_i^2 / 2)`;
/// for the fast path, each layer's edge in word units, `x_i / 2^31`, and its
/// rectangle's bound on a word's magnitude, `2^31 x_(i+1) / x_i` rounded up.
#[derive(Debug, Clone)]
struct Ziggurat {
    x: [f64; LAYERS + 1],
    f: [f64; LAYERS + 1],
    edge: [f64; LAYERS],
    bound: [i32; LAYERS],
}

fn density(x: f64) -> f64 {
    (-0.5 * x * x).exp()
}

impl Ziggurat {
    fn new() -> Self {
        let mut x = [0.0; LAYERS + 1];
        x.copy_from_slice(&edges(LAYERS, R, V));
        let f = x.map(density);
        let edge = std::array::from_fn(|i| x[i] * WORD_SCALE);
        // A word m is inside when |m| < 2^31 x_(i+1) / x_i, that is when
        // |m| is below the bound (a whole number, under 2^31).
        let bound = std::array::from_fn(|i| (x[i + 1] / x[i] / WORD_SCALE).ceil() as i32);
        Self { x, f, edge, bound }
    }
}

/// SplitMix64 (Steele, Lea and Flood 2014): the seeding xoshiro's authors give.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A fast-path half word as the signed word `2^31 u`: its layer bits replaced
/// by the midpoint of their span, `2^10 j + 2^9` (so never `i32::MIN`).
#[inline(always)]
fn signed_word(half: u32) -> i32 {
    ((half & !LAYER_MASK) | (LAYER_MASK + 1) >> 1) as i32
}

/// A uniform in [-1, 1) from a word's high 52 bits: the float in [2, 4)
/// they make with exponent 1, less 3.
fn symmetric_uniform(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 0x4000_0000_0000_0000) - 3.0
}

/// A uniform in (0, 1) from a word's high 52 bits (never 0: a logarithm takes it).
fn open_uniform(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 0x3ff0_0000_0000_0000) - (1.0 - f64::EPSILON / 2.0)
}

/// One scalar xoshiro256++ stream, for the draws off the fast path.
#[derive(Debug, Clone)]
struct Stream([u64; 4]);

impl Stream {
    fn next(&mut self) -> u64 {
        let s = &mut self.0;
        let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }
}

/// `2 W` lanes of standard normal draws from `W` streams, one per lane per
/// [`GaussianLanes::draw`].
#[derive(Debug, Clone)]
pub struct GaussianLanes<const W: usize> {
    /// The streams' xoshiro256++ states, word by word (so a pass over the
    /// streams is a straight loop).
    s: [[u64; W]; 4],
    slow: Stream,
    table: Ziggurat,
}

impl<const W: usize> GaussianLanes<W> {
    pub fn new(seed: u64) -> Self {
        const { assert!(W <= 16, "a draw marks its lanes in one 32-bit word") };
        let mut sm = seed;
        let mut s = [[0u64; W]; 4];
        for stream in 0..W {
            for word in &mut s {
                word[stream] = splitmix64(&mut sm);
            }
        }
        let slow = Stream([
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ]);
        Self {
            s,
            slow,
            table: Ziggurat::new(),
        }
    }

    /// One standard normal draw on every lane: stream k's word gives lanes
    /// `[k][0]` (its low half) and `[k][1]` (its high half).
    #[inline(always)]
    pub fn draw(&mut self) -> [[f64; 2]; W] {
        let mut halves = [[0u32; 2]; W];
        let [s0, s1, s2, s3] = &mut self.s;
        for k in 0..W {
            let word = s0[k]
                .wrapping_add(s3[k])
                .rotate_left(23)
                .wrapping_add(s0[k]);
            halves[k] = [word as u32, (word >> 32) as u32];
            let t = s1[k] << 17;
            s2[k] ^= s0[k];
            s3[k] ^= s1[k];
            s1[k] ^= s2[k];
            s0[k] ^= s3[k];
            s2[k] ^= t;
            s3[k] = s3[k].rotate_left(45);
        }
        let Ziggurat { edge, bound, .. } = &self.table;
        let (halves, mut out, mut outside) = (halves.as_flattened(), [[0.0; 2]; W], 0u32);
        let lanes = out.as_flattened_mut();
        for l in 0..2 * W {
            let (i, m) = ((halves[l] & LAYER_MASK) as usize, signed_word(halves[l]));
            lanes[l] = f64::from(m) * edge[i];
            outside |= u32::from(m.abs() >= bound[i]) << l;
        }
        if outside != 0 {
            self.finish_outside(outside, halves, lanes);
        }
        out
    }

    /// Finishes the lanes whose draw lies outside its layer's rectangle
    /// (the set bits of `outside`).
    #[cold]
    fn finish_outside(&mut self, mut outside: u32, halves: &[u32], out: &mut [f64]) {
        while outside != 0 {
            let l = outside.trailing_zeros() as usize;
            out[l] = self.finish((halves[l] & LAYER_MASK) as usize, out[l]);
            outside &= outside - 1;
        }
    }

    /// The ziggurat's slow path for a draw `x` of layer `i` outside its
    /// rectangle: the tail beyond r for the base layer, the wedge test
    /// under the density for the others, and whole new draws after a rejection.
    fn finish(&mut self, mut i: usize, mut x: f64) -> f64 {
        let Ziggurat { x: xt, f, .. } = &self.table;
        loop {
            if i == 0 {
                // Marsaglia's tail method: x = r + E1 / r (E exponential),
                // kept when 2 E2 >= (E1 / r)^2.
                loop {
                    let a = open_uniform(self.slow.next()).ln() / R;
                    let b = open_uniform(self.slow.next()).ln();
                    if -2.0 * b >= a * a {
                        return if x < 0.0 { a - R } else { R - a };
                    }
                }
            }
            let u = open_uniform(self.slow.next());
            if f[i + 1] + (f[i] - f[i + 1]) * u < density(x) {
                return x;
            }
            let bits = self.slow.next();
            i = (bits & u64::from(LAYER_MASK)) as usize;
            x = symmetric_uniform(bits) * xt[i];
            if x.abs() < xt[i + 1] {
                return x;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tables_are_doorniks() {
        // ZIGNOR's construction with its constants for 256 layers gives its
        // (and rand_distr's) first edges and the last one.
        let x = edges(256, 3.654_152_885_361_009, 0.004_928_673_233_99);
        assert!((x[0] - 3.910_757_959_537_09).abs() < 1e-12);
        assert!((x[2] - 3.449_278_298_560_964).abs() < 1e-12);
        assert!((x[255] - 0.215_241_895_913_273_8).abs() < 1e-12);
        // The same construction for 1024 layers: each layer has area v, the
        // top one (up to f(0) = 1) too ...
        let z = Ziggurat::new();
        assert_eq!(z.f[LAYERS], 1.0);
        for i in 2..=LAYERS {
            let area = z.x[i - 1] * (z.f[i] - z.f[i - 1]);
            assert!((area - V).abs() < 1e-11 * V, "layer {i}: {area}");
        }
        // ... and so has the base strip, as r f(r) and the tail beyond r
        // (Simpson's rule over 10 standard deviations).
        let (n, h) = (100_000, 10.0 / 100_000.0);
        let tail = h / 3.0
            * (0..=n)
                .map(|k| {
                    let weight = match k {
                        0 | 100_000 => 1.0,
                        _ if k % 2 == 1 => 4.0,
                        _ => 2.0,
                    };
                    weight * density(R + k as f64 * h)
                })
                .sum::<f64>();
        assert!((R * density(R) + tail - V).abs() < 1e-11 * V, "tail {tail}");
        assert!((z.x[0] * z.f[1] - V).abs() < 1e-15 * V);
        // The fast path's words: a word is inside its layer's rectangle
        // exactly when its sample is, at the rectangle's edge too.
        for i in 0..LAYERS {
            assert_eq!(z.edge[i] / WORD_SCALE, z.x[i]);
            let b = z.bound[i];
            for m in [b.saturating_sub(1), b] {
                let sample = f64::from(m) * z.edge[i];
                assert_eq!(m < b, sample < z.x[i + 1], "layer {i}, word {m}");
            }
        }
        assert_eq!(z.bound[LAYERS - 1], 0, "the top layer has no rectangle");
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
        // Lanes 0 and 1 share a word, lanes 0 and 2 do not.
        let (mut halves, mut streams) = (0.0, 0.0);
        for _ in 0..10_000 {
            let (x, y, z) = (a.draw(), b.draw(), c.draw());
            same_seed_equal &= x == y;
            other_seed_equal += usize::from(x == z);
            halves += x[0][0] * x[0][1];
            streams += x[0][0] * x[1][0];
        }
        assert!(same_seed_equal);
        assert_eq!(other_seed_equal, 0);
        for (pair, sum) in [("a word's halves", halves), ("two streams", streams)] {
            assert!((sum / 10_000.0).abs() < 0.05, "{pair} correlate: {sum}");
        }
    }
}
