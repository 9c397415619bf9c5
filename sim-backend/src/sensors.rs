//! The bogie's sensors as the DAQ sees them: each sensor's own curve from its
//! quantity to volts, the anti-aliasing low-pass, seeded noise, and the ADC's
//! clipping and 12-bit quantization. Gap sensors and accelerometers sit at the
//! magnets, Hall sensors at the pole faces, the two lateral lasers at the
//! front and rear stations, current monitors in the amplifiers.

use maglev_calibration::BogieParams;
use maglev_drivers::sensors::Quantizer;
use maglev_drivers::{AdcRange, InputScan, SignalIndex};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::aligned::CacheAligned;
use crate::noise::GaussianLanes;

use crate::butterworth::{Butterworth, FilterBank};
use crate::model::MAGNETS;
use crate::plant::SensedState;

/// A sensor's true response: `volts = sum c[k] q^k` (k = 0..3) in its quantity q.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCurve {
    pub coefficients_v: [f64; 4],
}

impl SensorCurve {
    /// The curve mapping `range_si` onto `output_v` linearly.
    pub fn spanning(range_si: [f64; 2], output_v: [f64; 2]) -> Self {
        let gain = (output_v[1] - output_v[0]) / (range_si[1] - range_si[0]);
        Self {
            coefficients_v: [output_v[0] - gain * range_si[0], gain, 0.0, 0.0],
        }
    }

    /// This curve with a gain error (fraction), an offset (V), and a bow of
    /// `bow_v` volts at the middle of `range_si` that vanishes at its ends
    /// (`bow_v * 4 x (1 - x)`, x the position in the range): the shape of an
    /// eddy-current probe's nonlinearity.
    pub fn with_errors(
        &self,
        range_si: [f64; 2],
        gain_error: f64,
        offset_v: f64,
        bow_v: f64,
    ) -> Self {
        let [c0, c1, _, _] = self.coefficients_v;
        let (lo, span) = (range_si[0], range_si[1] - range_si[0]);
        // 4 x (1 - x) with x = (q - lo) / span, expanded in q.
        let k = 4.0 * bow_v / (span * span);
        let bow = [-k * lo * (lo + span), k * (2.0 * lo + span), -k];
        Self {
            coefficients_v: [
                c0 * (1.0 + gain_error) + offset_v + bow[0],
                c1 * (1.0 + gain_error) + bow[1],
                bow[2],
                0.0,
            ],
        }
    }

    #[inline(always)]
    pub fn volts(&self, si: f64) -> f64 {
        cubic(si, self.coefficients_v)
    }

    /// dV/dq at q = 0 (for scaling noise from SI to volts).
    fn gain_v_per_si(&self) -> f64 {
        self.coefficients_v[1]
    }
}

/// `sum c[k] q^k` (k = 0..3) by Horner's rule in fused multiply-adds.
#[inline(always)]
fn cubic(q: f64, [c0, c1, c2, c3]: [f64; 4]) -> f64 {
    q.mul_add(q.mul_add(q.mul_add(c3, c2), c1), c0)
}

/// Number of simulated analog channels: 6 gaps, 2 lasers, 6 Hall, 6 accelerometers, 6 monitors.
pub const CHANNELS: usize = 4 * MAGNETS + 2;

const GAP: usize = 0;
const LATERAL: usize = MAGNETS;
const HALL: usize = MAGNETS + 2;
const ACCEL: usize = 2 * MAGNETS + 2;
const MONITOR: usize = 3 * MAGNETS + 2;

/// The channel (in [`SensorChain::sample`]'s order) of a sensor, 0-based.
pub(crate) fn channel_of(kind: crate::faults::SensorKind, i: usize) -> usize {
    use crate::faults::SensorKind;
    match kind {
        SensorKind::Gap => GAP + i.min(MAGNETS - 1),
        SensorKind::Lateral => LATERAL + i.min(1),
        SensorKind::Hall => HALL + i.min(MAGNETS - 1),
        SensorKind::Accel => ACCEL + i.min(MAGNETS - 1),
        SensorKind::Monitor => MONITOR + i.min(MAGNETS - 1),
    }
}

/// The sensors' curves and noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSet {
    pub curve: [SensorCurve; CHANNELS],
    /// Noise at the ADC input (V rms), in the filter's band.
    pub noise_rms_v: [f64; CHANNELS],
    /// Positions (x, m) of the lateral lasers.
    pub lateral_x_m: [f64; 2],
}

impl SensorSet {
    /// The parameter file's sensors, each exactly on its nominal curve.
    pub fn nominal(p: &BogieParams) -> Self {
        let s = &p.sensors;
        let gap = SensorCurve::spanning(s.gap_sensor.range_m, s.gap_sensor.output_v);
        let lateral = SensorCurve::spanning(s.lateral_sensor.range_m, s.lateral_sensor.output_v);
        let hall = SensorCurve::spanning(s.hall_sensor.range_t, s.hall_sensor.output_v);
        let accel = SensorCurve::spanning(s.accelerometer.range_m_s2, s.accelerometer.output_v);
        let fs = p.amplifier.monitor_full_scale_a;
        let monitor = SensorCurve::spanning([-fs, fs], [-10.0, 10.0]);
        let mut curve = [gap; CHANNELS];
        let mut noise = [0.0; CHANNELS];
        for i in 0..MAGNETS {
            curve[GAP + i] = gap;
            noise[GAP + i] = s.gap_sensor.noise_rms_m * gap.gain_v_per_si().abs();
            curve[HALL + i] = hall;
            noise[HALL + i] = s.hall_sensor.noise_rms_t * hall.gain_v_per_si().abs();
            curve[ACCEL + i] = accel;
            noise[ACCEL + i] = s.accelerometer.noise_rms_m_s2 * accel.gain_v_per_si().abs();
            curve[MONITOR + i] = monitor;
        }
        for j in 0..2 {
            curve[LATERAL + j] = lateral;
            noise[LATERAL + j] = s.lateral_sensor.noise_rms_m * lateral.gain_v_per_si().abs();
        }
        Self {
            curve,
            noise_rms_v: noise,
            lateral_x_m: [s.lateral_sensor.x_m[0], s.lateral_sensor.x_m[1]],
        }
    }
}

/// How far the simulated sensors stray from their nominal curves: each one
/// draws its own gain error, offset and (gap sensors) bow, uniformly within
/// these bounds, from a seed of its own. Like the lab's sensors, they differ
/// from the data sheet, so a run with the nominal calibration is measurably off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorErrors {
    pub seed: u64,
    /// Largest gain error (fraction).
    pub gain_error: f64,
    /// Largest offset, V.
    pub offset_v: f64,
    /// Largest bow of a gap sensor's curve at mid-range, V.
    pub gap_bow_v: f64,
}

impl SensorErrors {
    /// Typical of the lab's sensors: 2 % gain, 50 mV offset, a 150 mV bow
    /// (0.375 mm at mid-range) on the eddy-current probes.
    pub fn typical(seed: u64) -> Self {
        Self {
            seed,
            gain_error: 0.02,
            offset_v: 0.05,
            gap_bow_v: 0.15,
        }
    }
}

impl SensorSet {
    /// The parameter file's sensors, each with errors of its own.
    pub fn with_errors(p: &BogieParams, errors: &SensorErrors) -> Self {
        let mut set = Self::nominal(p);
        let mut rng = Pcg64Mcg::seed_from_u64(errors.seed);
        let mut draw = |bound: f64| bound * (2.0 * rng.gen::<f64>() - 1.0);
        let s = &p.sensors;
        let fs = p.amplifier.monitor_full_scale_a;
        for c in 0..CHANNELS {
            let (range, bow) = match c {
                _ if c < LATERAL => (s.gap_sensor.range_m, errors.gap_bow_v),
                _ if c < HALL => (s.lateral_sensor.range_m, 0.0),
                _ if c < ACCEL => (s.hall_sensor.range_t, 0.0),
                _ if c < MONITOR => (s.accelerometer.range_m_s2, 0.0),
                _ => ([-fs, fs], 0.0),
            };
            let (gain_error, offset_v, bow_v) = (
                draw(errors.gain_error),
                draw(errors.offset_v),
                draw(bow).abs(),
            );
            set.curve[c] = set.curve[c].with_errors(range, gain_error, offset_v, bow_v);
        }
        set
    }

    /// Gap sensor i's output (V) at `gap_m`, as a static sweep against gauge
    /// blocks would read it (before noise and the ADC).
    pub fn gap_volts(&self, i: usize, gap_m: f64) -> f64 {
        self.curve[GAP + i].volts(gap_m)
    }
}

/// One scan of the sensors, as hot-path work.
struct Sample<'a>(&'a mut SensorChain, &'a SensedState);

impl crate::isa::HotPath for Sample<'_> {
    type Output = [f64; CHANNELS];
    #[inline(always)]
    fn run<T: crate::isa::Tier>(self) -> [f64; CHANNELS] {
        self.0.sample_portable(self.1)
    }
}

/// The lanes every stage runs on: the channels padded to a whole number of
/// AVX-512 registers (the extra lanes have zero curves and noise).
const LANES: usize = CHANNELS.div_ceil(8) * 8;

/// The analog front end: from the true state to one scan of volts.
#[derive(Debug, Clone)]
pub struct SensorChain {
    /// The sensors' curves, coefficient by coefficient across the lanes
    /// (this and every lane array here cache-line aligned, `aligned.rs`).
    curve: CacheAligned<[[f64; LANES]; 4]>,
    noise_rms_v: CacheAligned<[f64; LANES]>,
    lateral_x_m: [f64; 2],
    filter: Butterworth,
    state: FilterBank<LANES>,
    adc: Quantizer,
    noise: GaussianLanes<{ LANES / 2 }>,
    settled: bool,
}

impl SensorChain {
    pub fn new(p: &BogieParams, set: SensorSet, seed: u64) -> Self {
        let aa = &p.sensors.anti_alias_filter;
        let mut curve = [[0.0; LANES]; 4];
        let mut noise_rms_v = [0.0; LANES];
        for c in 0..CHANNELS {
            for (k, coefficients) in curve.iter_mut().enumerate() {
                coefficients[c] = set.curve[c].coefficients_v[k];
            }
            noise_rms_v[c] = set.noise_rms_v[c];
        }
        Self {
            curve: CacheAligned(curve),
            noise_rms_v: CacheAligned(noise_rms_v),
            lateral_x_m: set.lateral_x_m,
            filter: Butterworth::low_pass(aa.order, aa.cutoff_hz, p.sensors.sample_rate_hz),
            state: FilterBank::default(),
            adc: AdcRange::from_params(p).quantizer(),
            noise: GaussianLanes::new(seed),
            settled: false,
        }
    }

    /// The physical quantity every lane senses (0 on the extra lanes).
    #[inline(always)]
    fn quantities(&self, s: &SensedState) -> CacheAligned<[f64; LANES]> {
        let mut q = CacheAligned([0.0; LANES]);
        q[GAP..GAP + MAGNETS].copy_from_slice(&s.gap_m);
        q[HALL..HALL + MAGNETS].copy_from_slice(&s.flux_density_t);
        q[ACCEL..ACCEL + MAGNETS].copy_from_slice(&s.accel_m_s2);
        q[MONITOR..MONITOR + MAGNETS].copy_from_slice(&s.current_a);
        for j in 0..2 {
            q[LATERAL + j] = s.lateral_m + s.yaw_rad * self.lateral_x_m[j];
        }
        q
    }

    /// Samples the sensors: every channel's volts at the ADC, in channel order
    /// gap 1-6, lateral 1-2, Hall 1-6, accel 1-6, monitor 1-6.
    pub fn sample(&mut self, sensed: &SensedState) -> [f64; CHANNELS] {
        crate::isa::vectorized(Sample(self, sensed))
    }

    #[inline(always)]
    fn sample_portable(&mut self, sensed: &SensedState) -> [f64; CHANNELS] {
        let q = self.quantities(sensed);
        // Each sensor's curve (as `SensorCurve::volts`).
        let [c0, c1, c2, c3] = &*self.curve;
        let mut volts = CacheAligned([0.0; LANES]);
        for l in 0..LANES {
            volts[l] = cubic(q[l], [c0[l], c1[l], c2[l], c3[l]]);
        }
        if !self.settled {
            self.state = FilterBank::settled_at(&self.filter, &volts);
            self.settled = true;
        }
        self.state.filter(&self.filter, &mut volts);
        // One standard normal draw per lane, all lanes at once.
        let noise = self.noise.draw();
        let noise = noise.as_flattened();
        let mut scan = [0.0; CHANNELS];
        for c in 0..CHANNELS {
            scan[c] = self
                .adc
                .quantize(self.noise_rms_v[c].mul_add(noise[c], volts[c]));
        }
        scan
    }

    /// Places sampled volts into a scan in the channel map's order.
    pub fn place(volts: &[f64; CHANNELS], index: &SignalIndex, scan: &mut InputScan) {
        for i in 0..MAGNETS {
            scan.ai_v[index.gap[i]] = volts[GAP + i];
            scan.ai_v[index.hall[i]] = volts[HALL + i];
            scan.ai_v[index.accel[i]] = volts[ACCEL + i];
            scan.ai_v[index.current_monitor[i]] = volts[MONITOR + i];
        }
        for j in 0..2 {
            scan.ai_v[index.lateral[j]] = volts[LATERAL + j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::isa::TierId;

    #[test]
    fn every_tier_scans_as_the_portable_build_bit_for_bit() {
        let p = BogieParams::odu_bogie().expect("parameter file");
        let set = SensorSet::with_errors(&p, &SensorErrors::typical(3));
        for tier in TierId::ALL {
            let (mut tiered, mut portable) =
                (SensorChain::new(&p, set, 11), SensorChain::new(&p, set, 11));
            let mut sensed = SensedState::default();
            for k in 0..500 {
                let phase = k as f64 * 0.05;
                for i in 0..MAGNETS {
                    sensed.gap_m[i] = 0.010 + 0.004 * (phase + i as f64).sin();
                    sensed.flux_density_t[i] = 0.5 + 0.2 * (phase * 0.7 + i as f64).cos();
                    sensed.accel_m_s2[i] = 3.0 * (phase * 1.3).sin();
                    sensed.current_a[i] = 12.0 + 5.0 * (phase * 0.4 + i as f64).sin();
                }
                sensed.lateral_m = 0.004 * (phase * 0.2).sin();
                let Some(a) = tier.run(Sample(&mut tiered, &sensed)) else {
                    eprintln!("this CPU lacks {tier:?}: not compared");
                    break;
                };
                let b = portable.sample_portable(&sensed);
                assert_eq!(
                    a.map(f64::to_bits),
                    b.map(f64::to_bits),
                    "{tier:?}, scan {k}"
                );
            }
        }
    }
}
