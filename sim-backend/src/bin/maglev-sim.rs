//! `maglev-sim`: the simulated bogie on its own.
//!
//! `maglev-sim open-loop SCENARIO.toml --out states.csv` runs a scenario with
//! no controller and writes the states as CSV.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use maglev_calibration::params::default_params_path;
use maglev_calibration::BogieParams;
use maglev_sim::scenario::{run_open_loop, Scenario};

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
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("maglev-sim: {message}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::OpenLoop {
            scenario,
            out,
            params,
        } => {
            let params = BogieParams::load(&params).map_err(|e| e.to_string())?.value;
            let scenario = Scenario::load(&scenario).map_err(|e| e.to_string())?;
            let mut sink: Box<dyn Write> = if out.as_os_str() == "-" {
                Box::new(BufWriter::new(std::io::stdout().lock()))
            } else {
                let file = File::create(&out)
                    .map_err(|e| format!("{}: cannot create: {e}", out.display()))?;
                Box::new(BufWriter::new(file))
            };
            let rows = run_open_loop(&params, &scenario, &mut sink)
                .map_err(|e| format!("{}: {e}", out.display()))?;
            sink.flush()
                .map_err(|e| format!("{}: {e}", out.display()))?;
            if out.as_os_str() != "-" {
                eprintln!("maglev-sim: wrote {rows} rows to {}", out.display());
            }
            Ok(())
        }
    }
}
