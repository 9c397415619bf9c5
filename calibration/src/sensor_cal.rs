//! Sensor calibration files: one record per physical sensor, by signal
//! (channel) and serial number. Eddy-current gap sensors carry a polynomial
//! from volts to metres over a stated valid range with the residuals of its
//! fit; the linear sensors (Hall, accelerometers, lateral lasers, amplifier
//! current monitors and command gains) carry an offset and a gain. Every
//! record states its date and method and carries a checksum over its own
//! content, so an edited or corrupted record is refused.

use std::collections::BTreeSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Checker;
use crate::load::{parse_toml, read_toml, sha256_hex, Loaded};
use crate::FileError;

/// The most coefficients a gap polynomial has (order 5).
pub const MAX_GAP_COEFFICIENTS: usize = 6;
/// Points at which monotonicity is checked across a valid range.
const MONOTONIC_CHECK_POINTS: usize = 256;

/// A gap sensor's calibration: `gap_m = sum coefficients_m[k] v^k` for v in `valid_v`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GapRecord {
    pub signal: String,
    pub serial: String,
    /// ISO date, YYYY-MM-DD.
    pub date: String,
    pub method: String,
    /// The volts the fit covered: readings outside are not converted.
    pub valid_v: [f64; 2],
    pub coefficients_m: Vec<f64>,
    /// The fit's residuals against the reference gaps.
    pub residual_rms_m: f64,
    pub residual_max_m: f64,
    /// `sha256:` and the hex SHA-256 of the record with an empty checksum.
    #[serde(default)]
    pub checksum: String,
}

/// What a linear record calibrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearKind {
    /// Tesla per volt.
    Hall,
    /// m/s^2 per volt.
    Accelerometer,
    /// Metres per volt.
    Laser,
    /// Amperes per volt (the amplifier's current monitor).
    CurrentMonitor,
    /// Amperes per volt (the amplifier's command input).
    CurrentCommand,
}

impl LinearKind {
    /// The signal-name prefix the kind's records must carry.
    pub fn signal_prefix(self) -> &'static str {
        match self {
            Self::Hall => "hall_",
            Self::Accelerometer => "accel_",
            Self::Laser => "lateral_",
            Self::CurrentMonitor => "current_monitor_",
            Self::CurrentCommand => "current_command_",
        }
    }
}

/// A linear sensor's calibration: `si = offset_si + gain_si_per_v * v`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearRecord {
    pub signal: String,
    pub serial: String,
    pub kind: LinearKind,
    pub date: String,
    pub method: String,
    pub valid_v: [f64; 2],
    pub offset_si: f64,
    pub gain_si_per_v: f64,
    pub residual_rms_si: f64,
    pub residual_max_si: f64,
    #[serde(default)]
    pub checksum: String,
}

/// The limits a calibration file holds its records to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationLimits {
    /// The largest residual a gap fit may leave (m).
    pub gap_residual_max_m: f64,
    /// The largest residual of a linear fit, as a fraction of its range's full scale.
    pub linear_residual_max_fraction: f64,
    /// The ADC's input range: a valid range must lie inside it.
    pub adc_range_v: [f64; 2],
}

impl CalibrationLimits {
    /// The limits of a file that starts from the nominal curves (the
    /// in-situ procedures' base when no calibration is given): a gap fit may
    /// leave 20 um, a linear one 1 % of its full scale, as calibration/README.md's example.
    pub fn nominal(adc_range_v: [f64; 2]) -> Self {
        Self {
            gap_residual_max_m: 20e-6,
            linear_residual_max_fraction: 0.01,
            adc_range_v,
        }
    }
}

/// A sensor calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorCalibration {
    pub limits: CalibrationLimits,
    #[serde(default)]
    pub gap: Vec<GapRecord>,
    #[serde(default)]
    pub linear: Vec<LinearRecord>,
}

/// Evaluates `sum c[k] v^k`.
pub fn polynomial(coefficients: &[f64], v: f64) -> f64 {
    coefficients.iter().rev().fold(0.0, |acc, c| acc * v + c)
}

/// Whether the polynomial is strictly monotonic over `range` (checked at
/// evenly spaced points; a fit's curve is smooth at that scale).
pub fn is_monotonic(coefficients: &[f64], range: [f64; 2]) -> bool {
    let at = |k: usize| {
        let v = range[0] + (range[1] - range[0]) * k as f64 / MONOTONIC_CHECK_POINTS as f64;
        polynomial(coefficients, v)
    };
    let rising = at(MONOTONIC_CHECK_POINTS) > at(0);
    (0..MONOTONIC_CHECK_POINTS).all(|k| (at(k + 1) > at(k)) == rising && at(k + 1) != at(k))
}

/// The checksum a record must carry: SHA-256 of its TOML with the checksum emptied.
pub fn record_checksum<T: Serialize + Clone>(record: &T, clear: impl Fn(&mut T)) -> String {
    let mut blank = record.clone();
    clear(&mut blank);
    let text = toml::to_string(&blank).unwrap_or_default();
    format!("sha256:{}", sha256_hex(text.as_bytes()))
}

/// Who, what and when of a calibration record.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordHeader {
    pub signal: String,
    pub serial: String,
    pub date: String,
    pub method: String,
}

impl GapRecord {
    /// The sealed record of a fitted gap polynomial.
    pub fn from_fit(h: RecordHeader, fit: &crate::fit::Fit) -> Self {
        let mut r = Self {
            signal: h.signal,
            serial: h.serial,
            date: h.date,
            method: h.method,
            valid_v: fit.valid_v,
            coefficients_m: fit.coefficients.clone(),
            residual_rms_m: fit.residual_rms_si,
            residual_max_m: fit.residual_max_si,
            checksum: String::new(),
        };
        r.seal();
        r
    }

    /// The checksum this record's content calls for.
    pub fn expected_checksum(&self) -> String {
        record_checksum(self, |r| r.checksum.clear())
    }

    /// Sets the checksum from the content (after a fit).
    pub fn seal(&mut self) {
        self.checksum = self.expected_checksum();
    }
}

impl LinearRecord {
    /// The sealed record of a fitted offset and gain.
    pub fn from_fit(h: RecordHeader, kind: LinearKind, fit: &crate::fit::Fit) -> Self {
        let mut r = Self {
            signal: h.signal,
            serial: h.serial,
            kind,
            date: h.date,
            method: h.method,
            valid_v: fit.valid_v,
            offset_si: fit.coefficients[0],
            gain_si_per_v: fit.coefficients.get(1).copied().unwrap_or(0.0),
            residual_rms_si: fit.residual_rms_si,
            residual_max_si: fit.residual_max_si,
            checksum: String::new(),
        };
        r.seal();
        r
    }

    pub fn expected_checksum(&self) -> String {
        record_checksum(self, |r| r.checksum.clear())
    }

    pub fn seal(&mut self) {
        self.checksum = self.expected_checksum();
    }
}

/// A record's date: `YYYY-MM-DD`, a day of the calendar (`time` knows
/// that 2024-02-30 is not one).
pub fn is_iso_date(s: &str) -> bool {
    time::Date::parse(s, ISO_DATE).is_ok()
}

const ISO_DATE: &[time::format_description::BorrowedFormatItem<'static>] =
    time::macros::format_description!("[year]-[month]-[day]");

/// Today's date in UTC, as a record carries it.
pub fn today_utc() -> String {
    time::OffsetDateTime::now_utc()
        .date()
        .format(ISO_DATE)
        .unwrap_or_default()
}

impl SensorCalibration {
    pub fn load(path: &Path) -> Result<Loaded<Self>, FileError> {
        let loaded: Loaded<Self> = read_toml(path)?;
        loaded.value.validate(path)?;
        Ok(loaded)
    }

    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, FileError> {
        let cal: Self = parse_toml(text, origin)?;
        cal.validate(origin)?;
        Ok(cal)
    }

    /// The linear record of `signal`, if the file has one.
    pub fn linear_record(&self, signal: &str) -> Option<&LinearRecord> {
        self.linear.iter().find(|r| r.signal == signal)
    }

    /// The gap record of `signal`, if the file has one.
    pub fn gap_record(&self, signal: &str) -> Option<&GapRecord> {
        self.gap.iter().find(|r| r.signal == signal)
    }

    /// Puts `record` in place of the file's record for its signal, or adds
    /// it (a new calibration replaces, never duplicates, a sensor's record).
    pub fn replace_linear(&mut self, record: LinearRecord) {
        match self.linear.iter_mut().find(|r| r.signal == record.signal) {
            Some(old) => *old = record,
            None => self.linear.push(record),
        }
    }

    /// Every rule: dates, methods, ranges inside the ADC, monotonic gap
    /// curves, residuals under the limits, one record per signal, and each
    /// record's checksum.
    pub fn validate(&self, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let l = &self.limits;
        c.positive("limits.gap_residual_max_m", l.gap_residual_max_m);
        c.positive(
            "limits.linear_residual_max_fraction",
            l.linear_residual_max_fraction,
        );
        c.interval("limits.adc_range_v", l.adc_range_v);
        let mut signals = BTreeSet::new();
        for (i, r) in self.gap.iter().enumerate() {
            let f = |name: &str| format!("gap[{i}].{name}");
            common_fields(
                &mut c, &f, &r.signal, &r.serial, &r.date, &r.method, r.valid_v, l,
            );
            c.require(
                signals.insert(r.signal.clone()),
                &f("signal"),
                &r.signal,
                "has another record in this file",
            );
            c.require(
                r.signal.starts_with("gap_"),
                &f("signal"),
                &r.signal,
                "a gap record is for a gap_N signal",
            );
            c.require(
                (2..=MAX_GAP_COEFFICIENTS).contains(&r.coefficients_m.len()),
                &f("coefficients_m"),
                format!("{} values", r.coefficients_m.len()),
                "must have 2 to 6 coefficients (order 1 to 5)",
            );
            let finite = r.coefficients_m.iter().all(|x| x.is_finite());
            c.require(
                finite,
                &f("coefficients_m"),
                format!("{:?}", r.coefficients_m),
                "must be finite",
            );
            if finite && r.coefficients_m.len() >= 2 && r.valid_v[0] < r.valid_v[1] {
                c.require(
                    is_monotonic(&r.coefficients_m, r.valid_v),
                    &f("coefficients_m"),
                    format!("{:?}", r.coefficients_m),
                    "the curve is not monotonic over valid_v: one reading would stand for two gaps",
                );
                let ends = [
                    polynomial(&r.coefficients_m, r.valid_v[0]),
                    polynomial(&r.coefficients_m, r.valid_v[1]),
                ];
                c.require(
                    ends.iter().all(|g| (-0.005..=0.05).contains(g)),
                    &f("valid_v"),
                    format!("maps to {:.4} .. {:.4} m", ends[0], ends[1]),
                    "the curve leaves the physical gaps (-5 mm to 50 mm) inside its valid range",
                );
            }
            residuals(
                &mut c,
                &f,
                "_m",
                r.residual_rms_m,
                r.residual_max_m,
                l.gap_residual_max_m,
            );
            checksum(&mut c, &f("checksum"), &r.checksum, &r.expected_checksum());
        }
        for (i, r) in self.linear.iter().enumerate() {
            let f = |name: &str| format!("linear[{i}].{name}");
            common_fields(
                &mut c, &f, &r.signal, &r.serial, &r.date, &r.method, r.valid_v, l,
            );
            c.require(
                signals.insert(r.signal.clone()),
                &f("signal"),
                &r.signal,
                "has another record in this file",
            );
            c.require(
                r.signal.starts_with(r.kind.signal_prefix()),
                &f("signal"),
                &r.signal,
                &format!(
                    "a {:?} record is for a {}N signal",
                    r.kind,
                    r.kind.signal_prefix()
                ),
            );
            c.require(
                r.offset_si.is_finite(),
                &f("offset_si"),
                r.offset_si,
                "must be finite",
            );
            c.require(
                r.gain_si_per_v.is_finite() && r.gain_si_per_v != 0.0,
                &f("gain_si_per_v"),
                r.gain_si_per_v,
                "must be finite and not zero",
            );
            let full_scale = (r.gain_si_per_v * (r.valid_v[1] - r.valid_v[0])).abs();
            residuals(
                &mut c,
                &f,
                "_si",
                r.residual_rms_si,
                r.residual_max_si,
                l.linear_residual_max_fraction * full_scale,
            );
            checksum(&mut c, &f("checksum"), &r.checksum, &r.expected_checksum());
        }
        c.finish()
    }

    /// Checks every record's serial number against the channel map's, given
    /// as (signal, serial) pairs; a record for a signal the map does not
    /// carry, or with another serial, is refused.
    pub fn check_serials<'a>(
        &self,
        file: &Path,
        map_serials: impl IntoIterator<Item = (&'a str, Option<&'a str>)>,
    ) -> Result<(), FileError> {
        let map: Vec<(&str, Option<&str>)> = map_serials.into_iter().collect();
        let records = self
            .gap
            .iter()
            .enumerate()
            .map(|(i, r)| (format!("gap[{i}]"), &r.signal, &r.serial))
            .chain(
                self.linear
                    .iter()
                    .enumerate()
                    .map(|(i, r)| (format!("linear[{i}]"), &r.signal, &r.serial)),
            );
        for (field, signal, serial) in records {
            match map.iter().find(|(s, _)| *s == signal.as_str()) {
                None => {
                    return Err(FileError::new(
                        file,
                        format!("{field}.signal"),
                        signal,
                        "the channel map has no such signal",
                    ));
                }
                Some((_, mapped)) if *mapped != Some(serial.as_str()) => {
                    return Err(FileError::new(
                        file,
                        format!("{field}.serial"),
                        serial,
                        format!(
                            "the channel map has serial {} on {signal}: the calibration is for another sensor",
                            mapped.unwrap_or("(none)")
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        Ok(())
    }
}

#[allow(clippy::too_many_arguments)]
fn common_fields(
    c: &mut Checker,
    f: &dyn Fn(&str) -> String,
    signal: &str,
    serial: &str,
    date: &str,
    method: &str,
    valid_v: [f64; 2],
    l: &CalibrationLimits,
) {
    c.require(
        !signal.trim().is_empty(),
        &f("signal"),
        signal,
        "must name a signal",
    );
    c.require(
        !serial.trim().is_empty(),
        &f("serial"),
        serial,
        "must name the sensor's serial number",
    );
    c.require(
        is_iso_date(date),
        &f("date"),
        date,
        "must be a date as YYYY-MM-DD",
    );
    c.require(
        !method.trim().is_empty(),
        &f("method"),
        method,
        "must say how the calibration was made",
    );
    c.interval(&f("valid_v"), valid_v);
    c.require(
        valid_v[0] >= l.adc_range_v[0] && valid_v[1] <= l.adc_range_v[1],
        &f("valid_v"),
        format!("[{}, {}]", valid_v[0], valid_v[1]),
        "must lie inside limits.adc_range_v",
    );
}

/// The residual fields `residual_rms{unit}` and `residual_max{unit}`.
fn residuals(
    c: &mut Checker,
    f: &dyn Fn(&str) -> String,
    unit: &str,
    rms: f64,
    max: f64,
    limit: f64,
) {
    let (rms_field, max_field) = (
        f(&format!("residual_rms{unit}")),
        f(&format!("residual_max{unit}")),
    );
    c.non_negative(&rms_field, rms);
    c.require(
        max.is_finite() && max >= rms,
        &max_field,
        max,
        "must be finite and at least the RMS residual",
    );
    c.require(
        max <= limit,
        &max_field,
        max,
        &format!("is over the limit of {limit:e}: the fit is not good enough"),
    );
}

fn checksum(c: &mut Checker, field: &str, found: &str, expected: &str) {
    c.require(
        found == expected,
        field,
        found,
        &format!(
            "does not match the record's content ({expected}): the record was edited or corrupted"
        ),
    );
}
