//! `maglev-sim`: the simulated bogie on its own.
//!
//! `maglev-sim open-loop SCENARIO.toml --out states.csv` runs a scenario with
//! no controller and writes the states as CSV.
//!
//! `maglev-sim serve --socket PATH` runs the bogie in real time behind a
//! virtual DAQ for `maglevd run --backend sim-remote --sim-socket PATH`,
//! until SIGTERM or SIGINT; the bench's view goes out as JSON lines.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use clap::{Parser, Subcommand};
use maglev_calibration::cli::{finite, positive_seconds, refused};
use maglev_calibration::params::default_params_path;
use maglev_calibration::BogieParams;
use maglev_sim::remote::{serve, Bench, BenchConfig, ServeOptions};
use maglev_sim::scenario::{run_open_loop, Scenario};

/// The lab's channel map, shipped next to the parameter file.
fn default_channel_map_path() -> PathBuf {
    let params = default_params_path();
    let calibration = params.parent().and_then(|p| p.parent());
    calibration
        .map(|c| c.join("channels/lab-ni-pcimio.toml"))
        .unwrap_or_default()
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Layout {
    Centred,
    Staggered,
}

#[derive(Parser)]
#[command(name = "maglev-sim", about = "The simulated ODU maglev bogie")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run an open-loop scenario (no controller) and write the states as CSV.
    OpenLoop {
        /// The scenario file (format: sim-backend/README.md).
        scenario: PathBuf,
        /// Where to write the CSV ("-" for standard output).
        #[arg(long, default_value = "-")]
        out: PathBuf,
        /// The bogie's parameter file.
        #[arg(long, default_value_os_t = default_params_path())]
        params: PathBuf,
    },
    /// Run the bogie in real time behind a virtual DAQ on a Unix socket
    /// (one client at a time) until SIGTERM; its amplifiers' heartbeat
    /// watchdog runs on whatever the client does.
    Serve {
        /// The socket to listen on (a stale file is replaced).
        #[arg(long)]
        socket: PathBuf,
        /// Where the JSON status lines go ("-" for standard output).
        #[arg(long, default_value = "-")]
        report: PathBuf,
        /// Seconds between two periodic status lines.
        #[arg(long, default_value_t = 0.02, value_parser = positive_seconds)]
        report_interval_s: f64,
        /// The bogie's parameter file.
        #[arg(long, default_value_os_t = default_params_path())]
        params: PathBuf,
        /// The channel map: the client's must be the same file's content.
        #[arg(long, default_value_os_t = default_channel_map_path())]
        channel_map: PathBuf,
        /// The magnet layout (Sec. 4.7.1); the client's gains must expect it.
        #[arg(long, value_enum, default_value = "centred")]
        stagger: Layout,
        /// Control periods per second (the client's loop rate).
        #[arg(long, default_value_t = 10_000.0, value_parser = finite)]
        rate_hz: f64,
        /// The sensors' noise seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The amplifiers disable themselves when the heartbeat output has
        /// not toggled for this long (s).
        #[arg(long, default_value_t = 0.005, value_parser = positive_seconds)]
        watchdog_s: f64,
        /// Give the sensors curves of their own (gain, offset, bow), drawn from this seed.
        #[arg(long)]
        sim_sensor_errors: Option<u64>,
        /// Faults to inject at plant times (format: sim-backend/src/faults.rs).
        #[arg(long)]
        faults: Option<PathBuf>,
        /// Run under SCHED_FIFO at this priority (1-99; needs CAP_SYS_NICE,
        /// a refusal is a warning in the first status line).
        #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(i32).range(1..=99))]
        sched_fifo: Option<i32>,
    },
}

/// Why `maglev-sim` stopped (the exit codes of README.md, "Exit codes").
enum Stop {
    /// An argument or a file refused: nothing ran (2).
    Refused(String),
    /// It ran and failed (1).
    Failed(String),
}

impl From<String> for Stop {
    fn from(e: String) -> Self {
        Self::Refused(e)
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Stop::Refused(message)) => refused("maglev-sim", message),
        Err(Stop::Failed(message)) => {
            eprintln!("maglev-sim: {message}");
            ExitCode::from(maglev_calibration::cli::FAILED)
        }
    }
}

fn run(cli: Cli) -> Result<(), Stop> {
    match cli.command {
        Command::OpenLoop {
            scenario: path,
            out,
            params,
        } => {
            let params = BogieParams::load(&params).map_err(|e| e.to_string())?.value;
            let scenario = Scenario::load(&path).map_err(|e| e.to_string())?;
            scenario
                .check_against(&path, &params)
                .map_err(|e| e.to_string())?;
            let mut sink: Box<dyn Write> = if out.as_os_str() == "-" {
                Box::new(BufWriter::new(std::io::stdout().lock()))
            } else {
                let file = File::create(&out)
                    .map_err(|e| format!("{}: cannot create: {e}", out.display()))?;
                Box::new(BufWriter::new(file))
            };
            let rows = run_open_loop(&params, &scenario, &mut sink)
                .map_err(|e| Stop::Failed(format!("{}: {e}", out.display())))?;
            sink.flush()
                .map_err(|e| Stop::Failed(format!("{}: {e}", out.display())))?;
            if out.as_os_str() != "-" {
                eprintln!("maglev-sim: wrote {rows} rows to {}", out.display());
            }
            Ok(())
        }
        Command::Serve {
            socket,
            report,
            report_interval_s,
            params,
            channel_map,
            stagger,
            rate_hz,
            seed,
            watchdog_s,
            sim_sensor_errors,
            faults,
            sched_fifo,
        } => {
            let bench = Bench::load(&BenchConfig {
                params,
                channel_map,
                staggered: stagger == Layout::Staggered,
                rate_hz,
                seed,
                watchdog_s,
                sensor_errors: sim_sensor_errors,
                faults,
            })?;
            let stop = Arc::new(AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                signal_hook::flag::register(sig, Arc::clone(&stop))
                    .map_err(|e| format!("cannot watch signal {sig}: {e}"))?;
            }
            let mut sink: Box<dyn Write> = if report.as_os_str() == "-" {
                Box::new(std::io::stdout().lock())
            } else {
                let file = File::create(&report)
                    .map_err(|e| format!("{}: cannot create: {e}", report.display()))?;
                Box::new(BufWriter::new(file))
            };
            let opts = ServeOptions {
                socket,
                report_interval: Duration::from_secs_f64(report_interval_s),
                sched_fifo_priority: sched_fifo,
            };
            serve(bench, &opts, &mut sink, &stop).map_err(Stop::Refused)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any arguments: a clean refusal or values in range, never a panic.
    #[test]
    fn arbitrary_arguments_never_panic_and_what_parses_is_in_range() {
        const WORDS: &[&str] = &[
            "open-loop",
            "serve",
            "--out",
            "--params",
            "--socket",
            "--report",
            "--report-interval-s",
            "--channel-map",
            "--stagger",
            "centred",
            "staggered",
            "--rate-hz",
            "--seed",
            "--watchdog-s",
            "--sim-sensor-errors",
            "--faults",
            "--sched-fifo",
            "99",
            "100",
            "scenario.toml",
        ];
        maglev_calibration::cli::fuzz::arguments("maglev-sim", WORDS, |args| {
            if let Ok(cli) = Cli::try_parse_from(args) {
                if let Command::Serve {
                    report_interval_s,
                    rate_hz,
                    watchdog_s,
                    ..
                } = cli.command
                {
                    assert!(report_interval_s.is_finite() && report_interval_s > 0.0);
                    assert!(rate_hz.is_finite());
                    assert!(watchdog_s.is_finite() && watchdog_s > 0.0);
                }
            }
        });
    }
}
