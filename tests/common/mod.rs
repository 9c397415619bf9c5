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

/// A variant of a shipped procedure, written into `dir`: the shipped
/// file's text with each `(from, to)` replaced (each `from` must occur),
/// its gain file named by an absolute path. Returns the new file's path.
pub fn procedure_variant(
    dir: &std::path::Path,
    shipped: &str,
    replacements: &[(&str, &str)],
) -> String {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let procedures = repo.join("calibration/procedures");
    let path = procedures.join(format!("{shipped}.toml"));
    let mut text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let gains = format!("gains = \"{}/", repo.join("calibration/gains").display());
    text = text.replace("gains = \"../gains/", &gains);
    for (from, to) in replacements {
        assert!(text.contains(from), "{shipped}: no `{from}` to replace");
        text = text.replace(from, to);
    }
    let out = dir.join(format!("{shipped}-variant.toml"));
    std::fs::write(&out, text).unwrap_or_else(|e| panic!("{}: {e}", out.display()));
    out.display().to_string()
}

/// The daemon's shipped config with `edit` applied, written into `dir`
/// (its paths are absolute, so it works from there). Returns its path.
pub fn config_variant(
    dir: &std::path::Path,
    edit: impl FnOnce(&mut maglevd::config::Config),
) -> std::path::PathBuf {
    let (mut cfg, _) = maglevd::config::Config::load(&maglevd::config::default_config_path())
        .expect("the shipped config");
    edit(&mut cfg);
    let out = dir.join("maglevd.toml");
    let text = toml::to_string(&cfg).expect("the config as TOML");
    std::fs::write(&out, text).unwrap_or_else(|e| panic!("{}: {e}", out.display()));
    out
}
