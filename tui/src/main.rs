//! `maglev-tui`: the live console of `maglevd serve`, or the replay of a
//! run's MCAP log.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use maglev_calibration::BogieParams;
use maglev_tui::app::{App, Limits, Source};
use maglev_tui::console::{self, Driver, Live};
use maglev_tui::live::Address;
use maglev_tui::replay::Replay;

#[derive(Parser)]
#[command(
    name = "maglev-tui",
    about = "Monitor and operate maglevd, or replay a run's log"
)]
struct Cli {
    /// The server's Unix socket (default: maglevd's default socket).
    #[arg(long, conflicts_with = "tcp")]
    socket: Option<PathBuf>,
    /// The server's TCP address, HOST:PORT (needs --token-file).
    #[arg(long, requires = "token_file")]
    tcp: Option<String>,
    /// The file holding the TCP token.
    #[arg(long, requires = "tcp")]
    token_file: Option<PathBuf>,
    /// The bogie's parameter file (magnet layout and limits).
    #[arg(long)]
    params: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Replays a run's MCAP log (scrub with the arrow keys).
    Replay {
        file: PathBuf,
        /// Start at this time into the run (s).
        #[arg(long, default_value_t = 0.0, value_parser = maglev_calibration::cli::non_negative_seconds)]
        at: f64,
    },
}

fn params(path: Option<&Path>) -> Result<BogieParams, String> {
    match path {
        Some(p) => BogieParams::load(p).map(|l| l.value),
        None => BogieParams::odu_bogie(),
    }
    .map_err(|e| e.to_string())
}

fn address(cli: &Cli) -> Result<Address, String> {
    match (&cli.tcp, &cli.token_file) {
        (Some(addr), Some(file)) => {
            let text = std::fs::read_to_string(file)
                .map_err(|e| format!("cannot read the token file {}: {e}", file.display()))?;
            let token = text.trim().to_string();
            if token.is_empty() {
                return Err(format!("the token file {} is empty", file.display()));
            }
            Ok(Address::Tcp {
                addr: addr.clone(),
                token,
            })
        }
        _ => Ok(Address::Unix(
            cli.socket
                .clone()
                .unwrap_or_else(maglevd::api::default_socket_path),
        )),
    }
}

fn prepare(cli: &Cli) -> Result<(App, Driver), String> {
    match &cli.command {
        Some(Command::Replay { file, at }) => {
            let r = Replay::open(file)?;
            Ok((r.state_at(*at), Driver::Replay(Box::new(r))))
        }
        None => {
            let limits = Limits::from_params(&params(cli.params.as_deref())?);
            let addr = address(cli)?;
            let source = Source::Live {
                address: addr.describe(),
                connected: false,
            };
            let mut app = App::new(source, limits);
            // Not reached yet: the console waits for the server and reconnects.
            let live = Live::new(addr, &mut app);
            Ok((app, Driver::Live(Box::new(live))))
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let (app, driver) = match prepare(&cli) {
        Ok(x) => x,
        Err(e) => return maglev_calibration::cli::refused("maglev-tui", e),
    };
    let mut terminal = ratatui::init();
    let result = console::run(&mut terminal, app, driver);
    ratatui::restore();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("maglev-tui: the terminal: {e}");
            ExitCode::from(maglev_calibration::cli::FAILED)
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
            "replay",
            "--at",
            "--socket",
            "--tcp",
            "--token-file",
            "--params",
            "127.0.0.1:7878",
            "log.mcap",
        ];
        maglev_calibration::cli::fuzz::arguments("maglev-tui", WORDS, |args| {
            if let Ok(cli) = Cli::try_parse_from(args) {
                if let Some(Command::Replay { at, .. }) = cli.command {
                    assert!(at.is_finite() && at >= 0.0);
                }
            }
        });
    }
}
