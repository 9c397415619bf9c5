//! Seeded Gaussian noise for many sensor channels at once.
//!
//! Every lane has its own xoshiro256++ stream (Blackman and Vigna 2019,
//! seeded by SplitMix64 from the chain's seed and the lane) and draws by the
//! ziggurat (Marsaglia and Tsang 2000, 256 layers, the tables of Doornik's
//! ZIGNOR): one 64-bit word gives the layer (its low 8 bits) and a uniform
//! in [-1, 1) (its high 52), and the sample `u x_i` is taken when it lies
//! inside the layer's rectangle, `|u x_i| < x_(i+1)`, 98.8 % of the time.
//! That fast path runs for all lanes in one straight (vectorized) pass; the
//! rare lane outside its rectangle finishes the ziggurat's wedge or tail
//! test, and draws anew after a rejection, from a scalar stream of its own.
//! The draws are exact standard normals, bit-for-bit repeatable for a seed.

/// The ziggurat's layer count.
const LAYERS: usize = 256;
/// The base layer's right edge, `r`, and the layers' common area, `v`.
const R: f64 = 3.654_152_885_361_009;
const V: f64 = 0.004_928_673_233_99;

/// The layers' right edges `x_i` (x_0 = v / f(r) for the base strip and its
/// tail, x_1 = r, ..., x_256 = 0) and the density `f(x_i) = exp(-x_i^2 / 2)`.
#[derive(Debug, Clone)]
struct Ziggurat {
    x: [f64; LAYERS + 1],
    f: [f64; LAYERS + 1],
}

fn density(x: f64) -> f64 {
    (-0.5 * x * x).exp()
}

impl Ziggurat {
    fn new() -> Self {
        let mut x = [0.0; LAYERS + 1];
        x[0] = V / density(R);
        x[1] = R;
        for i in 2..LAYERS {
            // Each layer has area v: x_(i-1) (f(x_i) - f(x_(i-1))) = v.
            x[i] = (-2.0 * (V / x[i - 1] + density(x[i - 1])).ln()).sqrt();
        }
        x[LAYERS] = 0.0;
        let mut f = [0.0; LAYERS + 1];
        for (f, x) in f.iter_mut().zip(&x) {
            *f = density(*x);
        }
        Self { x, f }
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

/// A uniform in [-1, 1) from a word's high 52 bits: the float in [2, 4)
/// they make with exponent 1, less 3.
#[inline(always)]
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

/// `N` lanes of standard normal draws, one per lane per [`GaussianLanes::draw`].
#[derive(Debug, Clone)]
pub struct GaussianLanes<const N: usize> {
    /// The lanes' xoshiro256++ states, word by word (so a pass over the
    /// lanes is a straight loop).
    s: [[u64; N]; 4],
    slow: Stream,
    table: Ziggurat,
}

impl<const N: usize> GaussianLanes<N> {
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let mut s = [[0u64; N]; 4];
        for lane in 0..N {
            for word in &mut s {
                word[lane] = splitmix64(&mut sm);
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

    /// One standard normal draw on every lane.
    #[inline(always)]
    pub fn draw(&mut self) -> [f64; N] {
        let mut bits = [0u64; N];
        let [s0, s1, s2, s3] = &mut self.s;
        for l in 0..N {
            bits[l] = s0[l]
                .wrapping_add(s3[l])
                .rotate_left(23)
                .wrapping_add(s0[l]);
            let t = s1[l] << 17;
            s2[l] ^= s0[l];
            s3[l] ^= s1[l];
            s1[l] ^= s2[l];
            s0[l] ^= s3[l];
            s2[l] ^= t;
            s3[l] = s3[l].rotate_left(45);
        }
        let (xt, mut out, mut inside) = (&self.table.x, [0.0; N], [true; N]);
        for l in 0..N {
            let i = (bits[l] & 0xff) as usize;
            out[l] = symmetric_uniform(bits[l]) * xt[i];
            inside[l] = out[l].abs() < xt[i + 1];
        }
        if inside.iter().any(|&inside| !inside) {
            for l in 0..N {
                if !inside[l] {
                    out[l] = self.finish((bits[l] & 0xff) as usize, out[l]);
                }
            }
        }
        out
    }

    /// The ziggurat's slow path for a draw `x` of layer `i` outside its
    /// rectangle: the tail beyond r for the base layer, the wedge test
    /// under the density for the others, and whole new draws after a rejection.
    #[cold]
    fn finish(&mut self, mut i: usize, mut x: f64) -> f64 {
        let Ziggurat { x: xt, f } = &self.table;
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
            i = (bits & 0xff) as usize;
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
        let z = Ziggurat::new();
        // ZIGNOR's (and rand_distr's) first edges and the last ones.
        assert!((z.x[0] - 3.910_757_959_537_09).abs() < 1e-12);
        assert!((z.x[2] - 3.449_278_298_560_964).abs() < 1e-12);
        assert!((z.x[255] - 0.215_241_895_913_273_8).abs() < 1e-12);
        assert_eq!(z.f[LAYERS], 1.0);
        // Each layer's area is v.
        for i in 2..LAYERS {
            let area = z.x[i - 1] * (z.f[i] - z.f[i - 1]);
            assert!((area - V).abs() < 1e-12, "layer {i}: {area}");
        }
    }

    /// The fraction of draws beyond `k` standard deviations.
    fn beyond(draws: &[f64], k: f64) -> f64 {
        draws.iter().filter(|d| d.abs() > k).count() as f64 / draws.len() as f64
    }

    #[test]
    fn draws_are_standard_normal() {
        let mut lanes = GaussianLanes::<28>::new(7);
        let draws: Vec<f64> = (0..40_000).flat_map(|_| lanes.draw()).collect();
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
        let mut a = GaussianLanes::<4>::new(1);
        let mut b = GaussianLanes::<4>::new(1);
        let mut c = GaussianLanes::<4>::new(2);
        let (mut same_seed_equal, mut other_seed_equal, mut corr) = (true, 0, 0.0);
        for _ in 0..10_000 {
            let (x, y, z) = (a.draw(), b.draw(), c.draw());
            same_seed_equal &= x == y;
            other_seed_equal += usize::from(x == z);
            corr += x[0] * x[1];
        }
        assert!(same_seed_equal);
        assert_eq!(other_seed_equal, 0);
        assert!(
            (corr / 10_000.0).abs() < 0.05,
            "lanes 0 and 1 correlate: {corr}"
        );
    }
}
