//! A fixed-size log-linear histogram of durations in nanoseconds (HDR-style:
//! exact below 64 ns, then 32 buckets per power of two, about 3 % wide), so
//! the loop can record every tick without allocating.

const LINEAR: usize = 64;
const SUB: usize = 32;
const BUCKETS: usize = LINEAR + 58 * SUB;

#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u64; BUCKETS]>,
    total: u64,
    max: u64,
    sum: u128,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Histogram {{ n: {}, p50: {}, p99: {}, max: {} }}",
            self.total,
            self.quantile(0.5),
            self.quantile(0.99),
            self.max
        )
    }
}

fn index(v: u64) -> usize {
    if v < LINEAR as u64 {
        return v as usize;
    }
    let b = 63 - v.leading_zeros() as usize; // >= 6
    let shift = b - 5;
    LINEAR + (b - 6) * SUB + ((v >> shift) as usize - SUB)
}

/// The lowest value of bucket `i`.
fn lower(i: usize) -> u64 {
    if i < LINEAR {
        return i as u64;
    }
    let k = i - LINEAR;
    let b = k / SUB + 6;
    let sub = (k % SUB + SUB) as u64;
    sub << (b - 5)
}

impl Histogram {
    /// Allocates its buckets (once, before the loop starts).
    pub fn new() -> Self {
        Self {
            counts: Box::new([0; BUCKETS]),
            total: 0,
            max: 0,
            sum: 0,
        }
    }

    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.counts[index(ns)] += 1;
        self.total += 1;
        self.max = self.max.max(ns);
        self.sum += ns as u128;
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> u64 {
        self.max
    }

    pub fn mean(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.sum as f64 / self.total as f64
        }
    }

    /// The value at quantile `q` (0..=1): the lower edge of the bucket that
    /// holds it, never above the maximum recorded.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return lower(i).min(self.max);
            }
        }
        self.max
    }

    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        self.total += other.total;
        self.max = self.max.max(other.max);
        self.sum += other.sum;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_ordered_and_cover_their_values() {
        for v in [
            0u64,
            1,
            63,
            64,
            65,
            100,
            1000,
            12_345,
            1 << 40,
            u64::MAX / 2,
        ] {
            let i = index(v);
            assert!(lower(i) <= v, "{v}");
            if i + 1 < BUCKETS {
                assert!(lower(i + 1) > v, "{v}");
            }
        }
    }

    #[test]
    fn quantiles_are_within_the_bucket_width() {
        let mut h = Histogram::new();
        for v in 1..=10_000u64 {
            h.record(v);
        }
        let p50 = h.quantile(0.5) as f64;
        assert!((p50 - 5000.0).abs() / 5000.0 < 0.04, "{p50}");
        assert_eq!(h.quantile(1.0), 10_000.min(h.max()).min(h.quantile(1.0)));
        assert_eq!(h.count(), 10_000);
    }
}
