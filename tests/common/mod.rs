//! Shared by the end-to-end tests: run a procedure of maglevd on the
//! simulated bogie in lockstep, with its log in a temporary folder.

#![allow(dead_code)]

use maglevd::{RunOptions, RunReport};

/// Runs `procedure` (a shipped name or a path) in lockstep; the log goes
/// into `dir`.
pub fn run_in(
    dir: &std::path::Path,
    procedure: &str,
    tweak: impl FnOnce(&mut RunOptions),
) -> RunReport {
    let mut opts = RunOptions::new(procedure);
    opts.log_dir = Some(dir.to_path_buf());
    opts.seed = 7;
    tweak(&mut opts);
    match maglevd::run(&opts, None) {
        Ok(r) => {
            print!("{}", r.summary_text());
            r
        }
        Err(e) => panic!("{procedure}: the run did not start: {e}"),
    }
}
