//! `maglev-cal`: make and check sensor calibrations.
//!
//! `maglev-cal fit --kind gap --signal gap_1 --serial EC-001 --method "..." SWEEP.csv`
//! fits a static sweep (CSV: `reference,volts`, SI reference) and prints the
//! sealed record as TOML for a calibration file; the fit's order, BIC and
//! residuals go to stderr. A sweep that cannot make a trustworthy curve is
//! refused with the reason. `maglev-cal check FILE` validates a calibration file.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{SystemTime, UNIX_EPOCH};

use clap::{Parser, Subcommand, ValueEnum};
use maglev_calibration::fit::{fit_linear, fit_polynomial, parse_sweep_csv, FitLimits};
use maglev_calibration::sensor_cal::{
    GapRecord, LinearKind, LinearRecord, RecordHeader, SensorCalibration,
};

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
        /// The sensor's serial number.
        #[arg(long)]
        serial: String,
        /// How the sweep was taken (gauge blocks, reference meter, ...).
        #[arg(long)]
        method: String,
        /// The date of the sweep (default: today, UTC).
        #[arg(long)]
        date: Option<String>,
        /// The largest residual accepted, SI (default: 20 um for gaps, 1 % of full scale otherwise).
        #[arg(long)]
        residual_max: Option<f64>,
        /// The highest polynomial order tried for a gap sensor.
        #[arg(long, default_value_t = 5)]
        max_order: usize,
        sweep: PathBuf,
    },
    /// Validate a calibration file (dates, ranges, monotonic curves, residuals, checksums).
    Check { file: PathBuf },
}

/// Today's UTC date as YYYY-MM-DD (civil-from-days, H. Hinnant).
fn today_utc() -> String {
    let days = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() / 86_400) as i64;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}")
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("maglev-cal: {message}");
            ExitCode::FAILURE
        }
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
            sweep,
        } => {
            let text = std::fs::read_to_string(&sweep)
                .map_err(|e| format!("{}: cannot read: {e}", sweep.display()))?;
            let points = parse_sweep_csv(&text)
                .map_err(|(line, why)| format!("{}: line {line}: {why}", sweep.display()))?;
            let header = RecordHeader {
                signal,
                serial,
                date: date.unwrap_or_else(today_utc),
                method,
            };
            let refuse =
                |e: maglev_calibration::fit::FitError| format!("{}: refused: {e}", sweep.display());
            let record = match kind.linear() {
                None => {
                    let limits = FitLimits {
                        max_order,
                        min_points: 8,
                        residual_max_si: residual_max.unwrap_or(20e-6),
                    };
                    let fit = fit_polynomial(&points, &limits).map_err(refuse)?;
                    eprintln!(
                        "order {} by BIC {:?}; residuals rms {:.2e} m, max {:.2e} m over {:.3}..{:.3} V",
                        fit.order, fit.bic_by_order, fit.residual_rms_si, fit.residual_max_si, fit.valid_v[0], fit.valid_v[1]
                    );
                    let r = GapRecord::from_fit(header, &fit);
                    toml::to_string(&SensorCalibrationRecords {
                        gap: vec![r],
                        linear: vec![],
                    })
                }
                Some(kind) => {
                    let span = points
                        .iter()
                        .map(|p| p.reference_si)
                        .fold(f64::NEG_INFINITY, f64::max)
                        - points
                            .iter()
                            .map(|p| p.reference_si)
                            .fold(f64::INFINITY, f64::min);
                    let limits = FitLimits {
                        max_order: 1,
                        min_points: 5,
                        residual_max_si: residual_max.unwrap_or(0.01 * span),
                    };
                    let fit = fit_linear(&points, &limits).map_err(refuse)?;
                    eprintln!(
                        "residuals rms {:.3e}, max {:.3e} (SI)",
                        fit.residual_rms_si, fit.residual_max_si
                    );
                    let r = LinearRecord::from_fit(header, kind, &fit);
                    toml::to_string(&SensorCalibrationRecords {
                        gap: vec![],
                        linear: vec![r],
                    })
                }
            };
            print!(
                "{}",
                record.map_err(|e| format!("cannot write the record: {e}"))?
            );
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
