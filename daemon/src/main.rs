//! `maglevd`: run, check and list levitation procedures.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::{Parser, Subcommand};
use maglev_calibration::cli::{outcome, positive_seconds};
use maglevd::{Backend, RunOptions};

#[derive(Parser)]
#[command(
    name = "maglevd",
    version,
    about = "The maglev bench daemon: levitation procedures on the bogie or its simulation"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Runs one procedure to its end; exits 0 only if it succeeded.
    Run {
        /// A procedure name (see `maglevd procedures`) or a path to a procedure file.
        procedure: String,
        #[arg(long, value_enum, default_value = "sim")]
        backend: Backend,
        /// The daemon's config file (default: daemon/maglevd.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where the MCAP log goes (default: the config's log.dir, `runs`).
        #[arg(long)]
        log_dir: Option<PathBuf>,
        /// Hold the simulated bogie to wall-clock time (default: lockstep, as fast as it goes).
        #[arg(long)]
        paced: bool,
        /// The simulated sensors' noise seed: a lockstep run repeats bit for bit.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Abort this many seconds into the run (a drill of the controlled landing).
        #[arg(long, value_parser = positive_seconds)]
        abort_after: Option<f64>,
        /// A sensor calibration file (calibration/README.md) for the volts -> SI models.
        #[arg(long)]
        sensor_calibration: Option<PathBuf>,
        /// Give the simulated sensors curves of their own (gain, offset, bow), drawn from this seed.
        #[arg(long)]
        sim_sensor_errors: Option<u64>,
        /// A fault schedule for the simulated bench (e.g. calibration/faults/gap-sensor-open.toml).
        #[arg(long)]
        faults: Option<PathBuf>,
        /// The socket of `maglev-sim serve` (with `--backend sim-remote --paced`).
        #[arg(long)]
        sim_socket: Option<PathBuf>,
    },
    /// Validates every file a run of PROCEDURE would use, without running.
    Check {
        procedure: String,
        /// A sensor calibration file to validate with the rest.
        #[arg(long)]
        sensor_calibration: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "sim")]
        backend: Backend,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Lists the lab's boards, subdevices, ranges and mapped channels with
    /// their present readings, and times a full tick's I/O (p50, p99, max);
    /// exits 0 only when every check passes and the I/O fits the control period.
    HwCheck {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Ticks of I/O to time.
        #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u32).range(1..=100_000_000))]
        ticks: u32,
    },
    /// Runs an in-situ calibration procedure with the bogie at rest on its
    /// skids (zero-offsets, resting-gap, amplifier, flux-cross-check, or all
    /// in that order); prints a JSON report and writes the new calibration
    /// to a new file. Exits 0 when every check passed, 1 when one refused, 2
    /// when it could not run (a file refused, an e-stop, the backend).
    Calibrate {
        #[arg(value_enum)]
        procedure: maglevd::insitu::InsituProcedure,
        #[arg(long, value_enum, default_value = "sim")]
        backend: Backend,
        #[arg(long)]
        config: Option<PathBuf>,
        /// The present calibration: the base of the new one (default: the
        /// config's sensor_calibration, else the nominal curves).
        #[arg(long)]
        sensor_calibration: Option<PathBuf>,
        /// The new calibration file; refused if it exists (default: a new
        /// timestamped file next to the base).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Give the simulated sensors curves of their own, drawn from this seed.
        #[arg(long)]
        sim_sensor_errors: Option<u64>,
        /// The simulated sensors' noise seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Lists the procedures, one line each.
    Procedures {
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Serves the operator API (newline-delimited JSON) on a Unix socket;
    /// runs the simulated bogie, paced, one procedure at a time.
    Serve {
        /// Default: $XDG_RUNTIME_DIR/maglevd.sock, or /tmp/maglevd-$UID.sock.
        #[arg(long)]
        socket: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where the runs' MCAP logs go (default: the config's log.dir).
        #[arg(long)]
        log_dir: Option<PathBuf>,
        /// Run the simulated bogie in lockstep (virtual time) instead of paced.
        #[arg(long)]
        lockstep: bool,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also listen on TCP 127.0.0.1:PORT (0: a free port, named by
        /// `status`); each connection's first line must be
        /// {"v":1,"req":"auth","token":"..."} with the token in --token-file.
        #[arg(long, value_name = "PORT", requires = "token_file")]
        tcp: Option<u16>,
        /// The TCP clients' token (the file's text, trimmed).
        #[arg(long, value_name = "FILE", requires = "tcp")]
        token_file: Option<PathBuf>,
        /// Only root and this group's members may take control over the
        /// Unix socket; everyone else may only observe.
        #[arg(long, value_name = "NAME")]
        group: Option<String>,
    },
    /// Run logs: recover the readable part of one cut short (kill -9,
    /// power loss, full disk).
    Log {
        #[command(subcommand)]
        command: LogCmd,
    },
    /// Sends requests to `maglevd serve` on one connection and prints each
    /// reply line; exits 0 if every reply is ok, 1 at the first refusal, 2
    /// when the server cannot be reached.
    Ctl {
        #[arg(long)]
        socket: Option<PathBuf>,
        /// Seconds to wait for each reply.
        #[arg(long, default_value_t = 30.0, value_parser = positive_seconds)]
        timeout: f64,
        /// JSON requests (`{"v":1,"req":"start","procedure":"six-decentralized"}`)
        /// or bare names of requests without arguments (`status`, `take_control`).
        #[arg(required = true)]
        requests: Vec<String>,
    },
}

#[derive(Subcommand)]
enum LogCmd {
    /// Writes a finalized copy (summary, indexes, statistics) of a log
    /// with every whole record of FILE, up to its last complete chunk.
    Recover {
        file: PathBuf,
        /// The copy (default: FILE's name with `.recovered.mcap`); refused if it exists.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// `maglevd log recover`: the copy, and one line saying what it holds.
fn log_recover(file: &std::path::Path, out: Option<PathBuf>) -> ExitCode {
    let out = out.unwrap_or_else(|| {
        let stem = file
            .file_stem()
            .map_or_else(|| "log".into(), |s| s.to_string_lossy().into_owned());
        file.with_file_name(format!("{stem}.recovered.mcap"))
    });
    match maglevd::logread::recover(file, &out) {
        Ok(r) => {
            let topics: Vec<String> = r.topics.iter().map(|(t, n)| format!("{t} {n}")).collect();
            println!(
                "{}: {} of {} bytes in whole records ({}); {} messages ({}){}; wrote {}",
                file.display(),
                r.extent.complete_bytes,
                r.extent.file_bytes,
                if r.extent.finalized {
                    "it was finalized"
                } else {
                    "it was not finalized"
                },
                r.messages,
                topics.join(", "),
                r.stopped.map_or(String::new(), |s| format!(
                    "; stopped at a damaged record: {s}"
                )),
                out.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => refused(e),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Cmd::Run {
            procedure,
            backend,
            config,
            log_dir,
            paced,
            seed,
            abort_after,
            sensor_calibration,
            sim_sensor_errors,
            faults,
            sim_socket,
        } => {
            let stop = Arc::new(AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                if let Err(e) = signal_hook::flag::register(sig, Arc::clone(&stop)) {
                    tracing::warn!("cannot watch signal {sig}: {e}");
                }
            }
            let mut opts = RunOptions::new(&procedure);
            opts.backend = backend;
            opts.config = config;
            opts.log_dir = log_dir;
            opts.paced = paced;
            opts.seed = seed;
            opts.abort_after_s = abort_after;
            opts.sensor_calibration = sensor_calibration;
            opts.sim_sensor_errors = sim_sensor_errors.map(maglev_sim::SensorErrors::typical);
            opts.faults_file = faults;
            opts.sim_socket = sim_socket;
            match maglevd::run(&opts, Some(stop)) {
                Ok(report) => {
                    print!("{}", report.summary_text());
                    outcome(report.succeeded)
                }
                Err(e) => refused(e),
            }
        }
        Cmd::Check {
            procedure,
            sensor_calibration,
            backend,
            config,
        } => {
            let mut opts = RunOptions::new(&procedure);
            opts.backend = backend;
            opts.config = config;
            opts.sensor_calibration = sensor_calibration;
            match maglevd::check(&opts) {
                Ok(text) => {
                    print!("{text}");
                    ExitCode::SUCCESS
                }
                Err(e) => refused(e),
            }
        }
        Cmd::HwCheck { config, ticks } => {
            match maglevd::run::hw_check_report(config.as_deref(), ticks as usize) {
                Ok((text, passed)) => {
                    print!("{text}");
                    outcome(passed)
                }
                Err(e) => refused(e),
            }
        }
        Cmd::Serve {
            socket,
            config,
            log_dir,
            lockstep,
            seed,
            tcp,
            token_file,
            group,
        } => {
            let stop = Arc::new(AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                if let Err(e) = signal_hook::flag::register(sig, Arc::clone(&stop)) {
                    tracing::warn!("cannot watch signal {sig}: {e}");
                }
            }
            let opts = maglevd::api::ServeOptions {
                socket: socket.unwrap_or_else(maglevd::api::default_socket_path),
                config,
                log_dir,
                lockstep,
                seed,
                tcp_port: tcp,
                token_file,
                group,
                limits: maglevd::api::Limits::default(),
            };
            let path = opts.socket.clone();
            match maglevd::api::serve(opts, stop) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => refused(format!("cannot serve on {}: {e}", path.display())),
            }
        }
        Cmd::Ctl {
            socket,
            timeout,
            requests,
        } => {
            let socket = socket.unwrap_or_else(maglevd::api::default_socket_path);
            let timeout = std::time::Duration::from_secs_f64(timeout.min(86_400.0));
            match maglevd::api::client::send(&socket, &requests, timeout, true) {
                Ok(replies) => {
                    for r in &replies {
                        println!("{r}");
                    }
                    let all_ok = replies.len() == requests.len()
                        && replies.iter().all(|r| {
                            serde_json::from_str::<serde_json::Value>(r)
                                .ok()
                                .and_then(|v| v.get("ok").and_then(|b| b.as_bool()))
                                == Some(true)
                        });
                    outcome(all_ok)
                }
                Err(e) => maglev_calibration::cli::refused("maglevd ctl", e),
            }
        }
        Cmd::Calibrate {
            procedure,
            backend,
            config,
            sensor_calibration,
            out,
            sim_sensor_errors,
            seed,
        } => {
            let mut opts = maglevd::insitu::CalibrateOptions::new(procedure);
            opts.backend = backend;
            opts.config = config;
            opts.sensor_calibration = sensor_calibration;
            opts.out = out;
            opts.seed = seed;
            opts.sim_sensor_errors = sim_sensor_errors.map(maglev_sim::SensorErrors::typical);
            match maglevd::insitu::calibrate(&opts) {
                Ok(run) => {
                    println!(
                        "{}",
                        serde_json::to_string_pretty(&run.to_json()).unwrap_or_default()
                    );
                    for line in run.failures() {
                        eprintln!("maglevd calibrate: refused: {line}");
                    }
                    match &run.written {
                        Some(path) => eprintln!("maglevd calibrate: wrote {}", path.display()),
                        None if run.passed => {
                            eprintln!(
                                "maglevd calibrate: passed; no record changed, no file written"
                            )
                        }
                        None => eprintln!("maglevd calibrate: no file written"),
                    }
                    outcome(run.passed)
                }
                Err(e) => refused(e),
            }
        }
        Cmd::Log {
            command: LogCmd::Recover { file, out },
        } => log_recover(&file, out),
        Cmd::Procedures { config } => match maglevd::procedures(config.as_deref()) {
            Ok(text) => {
                print!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => refused(e),
        },
    }
}

/// 2: it could not start (the error names the file, field and value).
fn refused(e: impl std::fmt::Display) -> ExitCode {
    maglev_calibration::cli::refused("maglevd", e)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any arguments: a clean refusal or values in range, never a panic.
    #[test]
    fn arbitrary_arguments_never_panic_and_what_parses_is_in_range() {
        const WORDS: &[&str] = &[
            "run",
            "check",
            "procedures",
            "hw-check",
            "calibrate",
            "serve",
            "ctl",
            "log",
            "recover",
            "six-decentralized",
            "--backend",
            "sim",
            "comedi",
            "sim-remote",
            "--abort-after",
            "--abort-after=NaN",
            "--seed",
            "--paced",
            "--ticks",
            "--timeout",
            "--socket",
            "--tcp",
            "--token-file",
            "--group",
            "--out",
            "--config",
            "status",
            "estop",
            "zero-offsets",
            "all",
            "--sim-sensor-errors",
            "--faults",
            "--log-dir",
            "--lockstep",
        ];
        maglev_calibration::cli::fuzz::arguments("maglevd", WORDS, |args| {
            if let Ok(cli) = Cli::try_parse_from(args) {
                match cli.command {
                    Cmd::Run { abort_after, .. } => {
                        assert!(abort_after.is_none_or(|s| s.is_finite() && s > 0.0));
                    }
                    Cmd::Ctl { timeout, .. } => assert!(timeout.is_finite() && timeout > 0.0),
                    Cmd::HwCheck { ticks, .. } => assert!(ticks >= 1),
                    _ => {}
                }
            }
        });
    }
}
