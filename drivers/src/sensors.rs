//! Volts <-> SI for every sensor and amplifier line. Volts exist only here
//! and in the backends; everything past this module is SI.
//!
//! Every model has a valid band of input volts: the sensor's own output span
//! widened by a small tolerance, and never the ADC's rails, where an open
//! wire or a sensor beyond its range sits. A reading outside the band comes
//! back as [`OutOfBand`], not as a number.

use std::path::Path;

use maglev_calibration::sensor_cal::{LinearKind, SensorCalibration};
use maglev_calibration::{BogieParams, FileError};

use crate::channel_map::{AnalogInput, AnalogOutput};

/// A reading outside its sensor's valid band (open wire, short, beyond range).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutOfBand {
    pub volts: f64,
}

/// How far (as a fraction of the output span) a reading may stray past the
/// sensor's nominal output before it is called out of band.
pub const BAND_TOLERANCE: f64 = 0.01;

/// The ADC of the analog inputs: its range and resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdcRange {
    pub min_v: f64,
    pub max_v: f64,
    pub bits: u32,
}

impl AdcRange {
    pub fn from_params(p: &BogieParams) -> Self {
        Self {
            min_v: p.sensors.adc_range_v[0],
            max_v: p.sensors.adc_range_v[1],
            bits: p.sensors.adc_bits,
        }
    }

    /// One code step: the range over 2^bits.
    pub fn step_v(&self) -> f64 {
        (self.max_v - self.min_v) / (1u64 << self.bits) as f64
    }

    /// The highest code.
    pub fn max_code(&self) -> u32 {
        ((1u64 << self.bits) - 1) as u32
    }

    /// What the converter returns for an input of `volts`: clipped to the
    /// range and truncated to a code, as a bipolar NI E-series ADC does.
    pub fn quantize(&self, volts: f64) -> f64 {
        self.quantizer().quantize(volts)
    }

    /// The converter with its constants worked out, for many conversions.
    pub fn quantizer(&self) -> Quantizer {
        let step_v = self.step_v();
        let top_code = self.max_code() as f64;
        // The rounding errors `Quantizer::quantize` must outweigh, in codes
        // (u = 2^-53, the unit roundoff): under 3.5 u (top + 2) in the code
        // it computes, u (range + max(|min|, |max|)) / step in a level. Its
        // nudge, 8 u (top + 1) (1 + max(|min|, |max|) / range), is more.
        let largest_v = self.min_v.abs().max(self.max_v.abs());
        let range_v = self.max_v - self.min_v;
        let nudge = 4.0 * f64::EPSILON * (top_code + 1.0) * (1.0 + largest_v / range_v);
        // A range that includes 0 V (as the parameter file's validation
        // demands) keeps the nudge below 1e-7 at 24 bits.
        assert!(
            nudge < 0.25,
            "an ADC range [{}, {}] V at {} bits is too narrow for its offset",
            self.min_v,
            self.max_v,
            self.bits
        );
        Quantizer {
            min_v: self.min_v,
            step_v,
            codes_per_v: 1.0 / step_v,
            top_code,
            nudge,
        }
    }

    /// The valid band of a sensor whose output spans `output_v`: widened by
    /// [`BAND_TOLERANCE`], and kept one step inside both rails.
    pub fn band_for(&self, output_v: [f64; 2]) -> [f64; 2] {
        let tol = BAND_TOLERANCE * (output_v[1] - output_v[0]);
        let lowest = self.min_v + self.step_v();
        let highest = self.max_v - 1.5 * self.step_v();
        [
            (output_v[0] - tol).max(lowest),
            (output_v[1] + tol).min(highest),
        ]
    }
}

/// An [`AdcRange`]'s conversion with its constants precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantizer {
    min_v: f64,
    step_v: f64,
    codes_per_v: f64,
    top_code: f64,
    /// Added to the computed code before it is rounded: more than its
    /// rounding errors and a level's, in codes (see [`AdcRange::quantizer`]).
    nudge: f64,
}

/// Adding and subtracting 1.5 * 2^52 rounds a float of magnitude below 2^51
/// to a whole number (to nearest, ties to even).
const ROUND_TO_WHOLE: f64 = 1.5 * (1u64 << 52) as f64;

impl Quantizer {
    /// See [`AdcRange::quantize`]: the highest code whose level, computed as
    /// returned, is not above the input (the bottom code below the range).
    /// Inlined across crates: the simulated sensor chain quantizes its
    /// channels a scan in its hot loop, where all of this vectorizes (no
    /// float to integer cast, no `floor`, which is a libm call on baseline
    /// x86-64, and clamps written as the compares that SIMD max/min are).
    #[inline(always)]
    pub fn quantize(&self, volts: f64) -> f64 {
        // The input's place on the code scale less 1/2, nudged up by more
        // than the rounding errors of this and of a level, and clamped to
        // [0, top] (a NaN to 0): to the nearest whole number it is the
        // answer or the code above it.
        let code = (volts - self.min_v).mul_add(self.codes_per_v, self.nudge - 0.5);
        let code = if code > 0.0 { code } else { 0.0 };
        let code = if code < self.top_code {
            code
        } else {
            self.top_code
        };
        let code = (code + ROUND_TO_WHOLE) - ROUND_TO_WHOLE;
        // Settle: the code below when this code's level is above the input
        // (never below code 0).
        let code = if self.level_v(code) > volts {
            code - 1.0
        } else {
            code
        };
        let code = if code > 0.0 { code } else { 0.0 };
        self.level_v(code)
    }

    /// The voltage a code stands for.
    #[inline(always)]
    fn level_v(&self, code: f64) -> f64 {
        self.min_v + code * self.step_v
    }
}

#[inline]
fn in_band(band: [f64; 2], volts: f64) -> Result<f64, OutOfBand> {
    if volts.is_finite() && volts >= band[0] && volts <= band[1] {
        Ok(volts)
    } else {
        Err(OutOfBand { volts })
    }
}

/// A sensor whose output is linear in its quantity: Hall sensors, lasers,
/// accelerometers, amplifier current monitors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearSensor {
    /// The quantity at 0 V (SI).
    pub offset_si: f64,
    /// SI units per volt.
    pub gain_si_per_v: f64,
    pub band_v: [f64; 2],
}

impl LinearSensor {
    /// The model that maps `output_v` linearly onto `range_si`.
    pub fn spanning(range_si: [f64; 2], output_v: [f64; 2], adc: &AdcRange) -> Self {
        let gain = (range_si[1] - range_si[0]) / (output_v[1] - output_v[0]);
        Self {
            offset_si: range_si[0] - gain * output_v[0],
            gain_si_per_v: gain,
            band_v: adc.band_for(output_v),
        }
    }

    #[inline]
    pub fn to_si(&self, volts: f64) -> Result<f64, OutOfBand> {
        in_band(self.band_v, volts).map(|v| self.offset_si + self.gain_si_per_v * v)
    }

    /// The output the sensor gives for `si` (unclipped).
    pub fn to_volts(&self, si: f64) -> f64 {
        (si - self.offset_si) / self.gain_si_per_v
    }
}

/// The most coefficients a gap polynomial has (order 5).
pub const MAX_POLY_COEFFS: usize = 6;

/// An eddy-current gap sensor: a calibrated polynomial from volts to metres,
/// monotonic over its valid band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapSensor {
    /// `gap_m = sum c[k] v^k`, k from 0; unused coefficients are zero.
    pub coeffs_m: [f64; MAX_POLY_COEFFS],
    pub band_v: [f64; 2],
}

impl GapSensor {
    /// The nominal (linear) curve of the parameter file's gap sensor.
    pub fn nominal(p: &BogieParams, adc: &AdcRange) -> Self {
        let g = &p.sensors.gap_sensor;
        let lin = LinearSensor::spanning(g.range_m, g.output_v, adc);
        let mut coeffs_m = [0.0; MAX_POLY_COEFFS];
        coeffs_m[0] = lin.offset_si;
        coeffs_m[1] = lin.gain_si_per_v;
        Self {
            coeffs_m,
            band_v: lin.band_v,
        }
    }

    /// The polynomial at `volts`, without the band check.
    #[inline]
    pub fn eval_m(&self, volts: f64) -> f64 {
        self.coeffs_m
            .iter()
            .rev()
            .fold(0.0, |acc, c| acc * volts + c)
    }

    #[inline]
    pub fn to_si(&self, volts: f64) -> Result<f64, OutOfBand> {
        in_band(self.band_v, volts).map(|v| self.eval_m(v))
    }

    /// The volts at which the curve reads `gap_m`, by bisection over the
    /// valid band (the curve is monotonic there); clamped to the band's ends.
    pub fn to_volts(&self, gap_m: f64) -> f64 {
        let [mut lo, mut hi] = self.band_v;
        let rising = self.eval_m(hi) > self.eval_m(lo);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if (self.eval_m(mid) < gap_m) == rising {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

/// The amplifier's analog current command: amperes to volts, clipped to the
/// output range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentCommand {
    pub volts_per_a: f64,
    /// The current the amplifier delivers at a 0 V command.
    pub offset_a: f64,
    pub limit_v: f64,
}

impl CurrentCommand {
    pub fn from_params(p: &BogieParams) -> Self {
        Self {
            volts_per_a: 10.0 / p.amplifier.command_full_scale_a,
            offset_a: 0.0,
            limit_v: 10.0,
        }
    }

    #[inline]
    pub fn to_volts(&self, current_a: f64) -> f64 {
        let v = (current_a - self.offset_a) * self.volts_per_a;
        if v.is_finite() {
            v.clamp(-self.limit_v, self.limit_v)
        } else {
            0.0
        }
    }

    /// The current a command voltage asks for.
    #[inline]
    pub fn to_amps(&self, volts: f64) -> f64 {
        self.offset_a + volts / self.volts_per_a
    }
}

/// The nominal conversion models of every channel, from the parameter file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModels {
    pub adc: AdcRange,
    pub gap: [GapSensor; 6],
    pub lateral: [LinearSensor; 2],
    pub hall: [LinearSensor; 6],
    pub accel: [LinearSensor; 6],
    pub current_monitor: [LinearSensor; 6],
    pub current_command: [CurrentCommand; 6],
}

impl SensorModels {
    pub fn nominal(p: &BogieParams) -> Self {
        let adc = AdcRange::from_params(p);
        let s = &p.sensors;
        let lateral =
            LinearSensor::spanning(s.lateral_sensor.range_m, s.lateral_sensor.output_v, &adc);
        let hall = LinearSensor::spanning(s.hall_sensor.range_t, s.hall_sensor.output_v, &adc);
        let accel =
            LinearSensor::spanning(s.accelerometer.range_m_s2, s.accelerometer.output_v, &adc);
        let fs = p.amplifier.monitor_full_scale_a;
        let monitor = LinearSensor::spanning([-fs, fs], [-10.0, 10.0], &adc);
        Self {
            adc,
            gap: [GapSensor::nominal(p, &adc); 6],
            lateral: [lateral; 2],
            hall: [hall; 6],
            accel: [accel; 6],
            current_monitor: [monitor; 6],
            current_command: [CurrentCommand::from_params(p); 6],
        }
    }

    /// The nominal models with every sensor that has a record in `cal`
    /// replaced by its calibration: a gap sensor's polynomial over its valid
    /// range (no extrapolation: a reading outside is out of band), a linear
    /// sensor's offset and gain over its valid range. `origin` names the
    /// calibration file in errors.
    pub fn with_calibration(
        p: &BogieParams,
        cal: &SensorCalibration,
        origin: &Path,
    ) -> Result<Self, FileError> {
        let mut models = Self::nominal(p);
        let signal = |field: String, name: &str| {
            name.parse::<AnalogInput>()
                .map_err(|why| FileError::new(origin, field, name, why))
        };
        for (i, r) in cal.gap.iter().enumerate() {
            let field = format!("gap[{i}].signal");
            let AnalogInput::Gap(n) = signal(field.clone(), &r.signal)? else {
                return Err(FileError::new(
                    origin,
                    field,
                    &r.signal,
                    "a gap record is for a gap_N signal",
                ));
            };
            let mut coeffs_m = [0.0; MAX_POLY_COEFFS];
            if r.coefficients_m.len() > MAX_POLY_COEFFS {
                return Err(FileError::new(
                    origin,
                    format!("gap[{i}].coefficients_m"),
                    r.coefficients_m.len(),
                    "has more coefficients than a gap sensor model carries (6)",
                ));
            }
            coeffs_m[..r.coefficients_m.len()].copy_from_slice(&r.coefficients_m);
            models.gap[n - 1] = GapSensor {
                coeffs_m,
                band_v: r.valid_v,
            };
        }
        for (i, r) in cal.linear.iter().enumerate() {
            let field = format!("linear[{i}].signal");
            let model = LinearSensor {
                offset_si: r.offset_si,
                gain_si_per_v: r.gain_si_per_v,
                band_v: r.valid_v,
            };
            match (r.kind, signal(field.clone(), &r.signal)) {
                (LinearKind::Hall, Ok(AnalogInput::Hall(n))) => models.hall[n - 1] = model,
                (LinearKind::Accelerometer, Ok(AnalogInput::Accel(n))) => {
                    models.accel[n - 1] = model
                }
                (LinearKind::Laser, Ok(AnalogInput::Lateral(n))) => models.lateral[n - 1] = model,
                (LinearKind::CurrentMonitor, Ok(AnalogInput::CurrentMonitor(n))) => {
                    models.current_monitor[n - 1] = model
                }
                (LinearKind::CurrentCommand, _) => {
                    let AnalogOutput::CurrentCommand(n) = r
                        .signal
                        .parse::<AnalogOutput>()
                        .map_err(|why| FileError::new(origin, field, &r.signal, why))?;
                    models.current_command[n - 1] = CurrentCommand {
                        volts_per_a: 1.0 / r.gain_si_per_v,
                        offset_a: r.offset_si,
                        limit_v: models.current_command[n - 1].limit_v,
                    };
                }
                (kind, _) => {
                    return Err(FileError::new(
                        origin,
                        field,
                        &r.signal,
                        format!("is not a {kind:?} signal"),
                    ))
                }
            }
        }
        Ok(models)
    }
}
