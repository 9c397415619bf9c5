//! `maglev-cal`: make and check sensor calibrations.
//!
//! `maglev-cal fit --kind gap --signal gap_1 --serial EC-001 --method "..." SWEEP.csv`
//! fits a static sweep (CSV with a header row: `reference_m` (SI, the kind's
//! unit) and `volts`) and prints the sealed record as TOML for a calibration
//! file; the fit's order, BIC and residuals go to stderr. Refused before
//! anything is sealed (exit 2, naming the file, field and value): a signal
//! the channel map does not carry or a serial that is not its, a date that
//! is not a date, a sweep in other units or outside the sensor's range, a
//! sweep that cannot make a trustworthy curve, and a record `check` would
//! refuse. `maglev-cal check FILE` validates a calibration file.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use maglev_calibration::cli::{finite, refused};
use maglev_calibration::fit::{fit_linear, fit_polynomial, parse_sweep_csv, FitLimits, SweepPoint};
use maglev_calibration::params::default_params_path;
use maglev_calibration::sensor_cal::{
    is_iso_date, today_utc, CalibrationLimits, GapRecord, LinearKind, LinearRecord, RecordHeader,
    SensorCalibration,
};
use maglev_calibration::{read_toml, BogieParams};

#[derive(Parser)]
#[command(
    name = "maglev-cal",
    about = "Fit and check the bogie's sensor calibrations"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum Kind {
    Gap,
    Hall,
    Accelerometer,
    Laser,
    CurrentMonitor,
    CurrentCommand,
}

impl Kind {
    /// The linear record's kind, or `None` for a gap sensor's polynomial.
    fn linear(self) -> Option<LinearKind> {
        match self {
            Self::Gap => None,
            Self::Hall => Some(LinearKind::Hall),
            Self::Accelerometer => Some(LinearKind::Accelerometer),
            Self::Laser => Some(LinearKind::Laser),
            Self::CurrentMonitor => Some(LinearKind::CurrentMonitor),
            Self::CurrentCommand => Some(LinearKind::CurrentCommand),
        }
    }

    /// The signal-name prefix the kind's records carry.
    fn signal_prefix(self) -> &'static str {
        self.linear().map_or("gap_", LinearKind::signal_prefix)
    }

    /// The SI unit of the sweep's reference column (`reference_<unit>`).
    fn unit(self) -> &'static str {
        match self {
            Self::Gap | Self::Laser => "m",
            Self::Hall => "t",
            Self::Accelerometer => "m_s2",
            Self::CurrentMonitor | Self::CurrentCommand => "a",
        }
    }

    /// The references a sweep of this sensor can hold: the sensor's range in
    /// the parameter file, and a tenth of it beyond (a sweep to the edges);
    /// currents up to twice the coils' peak rating. A sweep in millimetres
    /// (or mT, mA) falls far outside.
    fn reference_range(self, p: &BogieParams) -> ([f64; 2], String) {
        let widen = |r: [f64; 2], what: &str| {
            let m = 0.1 * (r[1] - r[0]);
            (
                [r[0] - m, r[1] + m],
                format!("{what} {:?}, and a tenth of it beyond", r),
            )
        };
        let s = &p.sensors;
        match self {
            Self::Gap => widen(s.gap_sensor.range_m, "sensors.gap_sensor.range_m"),
            Self::Laser => widen(s.lateral_sensor.range_m, "sensors.lateral_sensor.range_m"),
            Self::Hall => widen(s.hall_sensor.range_t, "sensors.hall_sensor.range_t"),
            Self::Accelerometer => widen(
                s.accelerometer.range_m_s2,
                "sensors.accelerometer.range_m_s2",
            ),
            Self::CurrentMonitor | Self::CurrentCommand => {
                let i = 2.0 * p.magnet.max_peak_current_a;
                (
                    [-i, i],
                    format!(
                        "twice magnet.max_peak_current_a ({} A)",
                        p.magnet.max_peak_current_a
                    ),
                )
            }
        }
    }
}

/// A calibration record's date: a day of the calendar, `YYYY-MM-DD`.
fn calendar_date(s: &str) -> Result<String, String> {
    if is_iso_date(s) {
        Ok(s.to_string())
    } else {
        Err(format!(
            "`{s}` is not a date: YYYY-MM-DD, a day of the calendar"
        ))
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Fit a static sweep and print the calibration record.
    Fit {
        #[arg(long, value_enum)]
        kind: Kind,
        /// The channel map's signal, e.g. gap_1.
        #[arg(long)]
        signal: String,
        /// The sensor's serial number (the channel map's for the signal).
        #[arg(long)]
        serial: String,
        /// How the sweep was taken (gauge blocks, reference meter, ...).
        #[arg(long)]
        method: String,
        /// The date of the sweep, YYYY-MM-DD (default: today, UTC).
        #[arg(long, value_parser = calendar_date)]
        date: Option<String>,
        /// The largest residual accepted, SI (default: 20 um for gaps, 1 % of full scale otherwise).
        #[arg(long, value_parser = finite)]
        residual_max: Option<f64>,
        /// The highest polynomial order tried for a gap sensor.
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u8).range(1..=5))]
        max_order: u8,
        /// The bogie's parameter file (the sensors' ranges, the ADC's).
        #[arg(long, default_value_os_t = default_params_path())]
        params: PathBuf,
        /// The channel map the signal and the serial must be in.
        #[arg(long, default_value_os_t = default_channel_map_path())]
        channel_map: PathBuf,
        /// The sweep: CSV with a header row, `reference_<unit>` (SI) and `volts`.
        sweep: PathBuf,
    },
    /// Validate a calibration file (dates, ranges, monotonic curves, residuals, checksums).
    Check { file: PathBuf },
}

/// The lab's channel map, shipped next to the parameter file.
fn default_channel_map_path() -> PathBuf {
    let params = default_params_path();
    params
        .parent()
        .and_then(Path::parent)
        .map(|c| c.join("channels/lab-ni-pcimio.toml"))
        .unwrap_or_default()
}

/// The signals of a channel map, with their sensors' serial numbers (the
/// map's own format is `maglev_drivers::channel_map`; these two fields are
/// all a calibration record names).
#[derive(serde::Deserialize)]
struct MapSignals {
    #[serde(default)]
    analog_inputs: Vec<MapSignal>,
    #[serde(default)]
    analog_outputs: Vec<MapSignal>,
}

#[derive(serde::Deserialize)]
struct MapSignal {
    signal: String,
    #[serde(default)]
    serial: Option<String>,
}

/// Refuses a signal the map does not carry, of another kind, or a serial
/// that is not the map's for it.
fn check_signal(map_path: &Path, kind: Kind, signal: &str, serial: &str) -> Result<(), String> {
    let map: MapSignals = read_toml(map_path).map_err(|e| e.to_string())?.value;
    if !signal.starts_with(kind.signal_prefix()) {
        return Err(format!(
            "--signal {signal}: a {} record is for a {}N signal",
            kind.to_possible_value()
                .map_or(String::new(), |v| v.get_name().to_string()),
            kind.signal_prefix()
        ));
    }
    let all: Vec<&MapSignal> = map
        .analog_inputs
        .iter()
        .chain(&map.analog_outputs)
        .collect();
    let Some(entry) = all.iter().find(|e| e.signal == signal) else {
        let names: Vec<&str> = all
            .iter()
            .map(|e| e.signal.as_str())
            .filter(|n| n.starts_with(kind.signal_prefix()))
            .collect();
        return Err(format!(
            "--signal {signal}: {} has no such signal (its {}N signals: {})",
            map_path.display(),
            kind.signal_prefix(),
            names.join(", ")
        ));
    };
    match entry.serial.as_deref() {
        Some(s) if s != serial => Err(format!(
            "--serial {serial}: {} has serial {s} on {signal}: the sweep is of another sensor",
            map_path.display()
        )),
        _ => Ok(()),
    }
}

/// Refuses a sweep whose references are outside what the sensor can see.
fn check_references(
    sweep: &Path,
    kind: Kind,
    points: &[SweepPoint],
    p: &BogieParams,
) -> Result<(), String> {
    let ([lo, hi], why) = kind.reference_range(p);
    match points.iter().position(|x| !(lo..=hi).contains(&x.reference_si)) {
        Some(k) => Err(format!(
            "{}: point {} has reference_{} = {}, outside {lo} .. {hi} ({why}): is the sweep in another unit?",
            sweep.display(),
            k + 1,
            kind.unit(),
            points[k].reference_si
        )),
        None => Ok(()),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => refused("maglev-cal", message),
    }
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Cmd::Check { file } => {
            let cal = SensorCalibration::load(&file).map_err(|e| e.to_string())?;
            println!(
                "{}: {} gap and {} linear records valid (sha256:{})",
                file.display(),
                cal.value.gap.len(),
                cal.value.linear.len(),
                cal.sha256_hex
            );
            Ok(())
        }
        Cmd::Fit {
            kind,
            signal,
            serial,
            method,
            date,
            residual_max,
            max_order,
            params,
            channel_map,
            sweep,
        } => {
            let params = BogieParams::load(&params).map_err(|e| e.to_string())?.value;
            check_signal(&channel_map, kind, &signal, &serial)?;
            let text = std::fs::read_to_string(&sweep)
                .map_err(|e| format!("{}: cannot read: {e}", sweep.display()))?;
            let points = parse_sweep_csv(&text, kind.unit())
                .map_err(|(line, why)| format!("{}: line {line}: {why}", sweep.display()))?;
            check_references(&sweep, kind, &points, &params)?;
            let header = RecordHeader {
                signal,
                serial,
                date: date.unwrap_or_else(today_utc),
                method,
            };
            let refuse =
                |e: maglev_calibration::fit::FitError| format!("{}: refused: {e}", sweep.display());
            let mut limits = CalibrationLimits::nominal(params.sensors.adc_range_v);
            let records = match kind.linear() {
                None => {
                    let fit_limits = FitLimits {
                        max_order: usize::from(max_order),
                        min_points: 8,
                        residual_max_si: residual_max.unwrap_or(limits.gap_residual_max_m),
                    };
                    limits.gap_residual_max_m = fit_limits.residual_max_si;
                    let fit = fit_polynomial(&points, &fit_limits).map_err(refuse)?;
                    eprintln!(
                        "order {} by BIC {:?}; residuals rms {:.2e} m, max {:.2e} m over {:.3}..{:.3} V",
                        fit.order, fit.bic_by_order, fit.residual_rms_si, fit.residual_max_si, fit.valid_v[0], fit.valid_v[1]
                    );
                    SensorCalibrationRecords {
                        gap: vec![GapRecord::from_fit(header, &fit)],
                        linear: vec![],
                    }
                }
                Some(lkind) => {
                    let span = points
                        .iter()
                        .map(|p| p.reference_si)
                        .fold(f64::NEG_INFINITY, f64::max)
                        - points
                            .iter()
                            .map(|p| p.reference_si)
                            .fold(f64::INFINITY, f64::min);
                    let fit_limits = FitLimits {
                        max_order: 1,
                        min_points: 5,
                        residual_max_si: residual_max
                            .unwrap_or(limits.linear_residual_max_fraction * span),
                    };
                    let fit = fit_linear(&points, &fit_limits).map_err(refuse)?;
                    eprintln!(
                        "residuals rms {:.3e}, max {:.3e} (SI)",
                        fit.residual_rms_si, fit.residual_max_si
                    );
                    SensorCalibrationRecords {
                        gap: vec![],
                        linear: vec![LinearRecord::from_fit(header, lkind, &fit)],
                    }
                }
            };
            // The record is held to what `check` holds a file to, before it is sealed out.
            let file = SensorCalibration {
                limits,
                gap: records.gap.clone(),
                linear: records.linear.clone(),
            };
            file.validate(&sweep)
                .map_err(|e| format!("refused (the record `check` would refuse): {e}"))?;
            let text =
                toml::to_string(&records).map_err(|e| format!("cannot write the record: {e}"))?;
            print!("{text}");
            Ok(())
        }
    }
}

/// The records part of a calibration file, for printing one record.
#[derive(serde::Serialize)]
struct SensorCalibrationRecords {
    #[serde(skip_serializing_if = "Vec::is_empty")]
    gap: Vec<GapRecord>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    linear: Vec<LinearRecord>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any arguments: a clean refusal or values in range, never a panic.
    #[test]
    fn arbitrary_arguments_never_panic_and_what_parses_is_in_range() {
        const WORDS: &[&str] = &[
            "fit",
            "check",
            "--kind",
            "gap",
            "hall",
            "laser",
            "current-monitor",
            "--signal",
            "gap_1",
            "gap_9",
            "--serial",
            "EC-001",
            "--method",
            "--date",
            "2024-02-29",
            "2023-02-29",
            "yesterday",
            "--residual-max",
            "--max-order",
            "6",
            "--params",
            "--channel-map",
            "sweep.csv",
        ];
        maglev_calibration::cli::fuzz::arguments("maglev-cal", WORDS, |args| {
            if let Ok(cli) = Cli::try_parse_from(args) {
                if let Cmd::Fit {
                    date,
                    residual_max,
                    max_order,
                    ..
                } = cli.command
                {
                    assert!(date.is_none_or(|d| is_iso_date(&d)));
                    assert!(residual_max.is_none_or(f64::is_finite));
                    assert!((1..=5).contains(&max_order));
                }
            }
        });
    }
}
