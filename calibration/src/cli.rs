//! What every binary of the workspace shares on its command line: one
//! exit-code convention (README.md, "Exit codes") and the value parsers
//! that refuse impossible arguments before anything runs.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | it did what was asked, and that succeeded |
//! | 1 | it ran, and what it ran failed (a run that landed, a check or a calibration that did not pass, an unstable configuration) |
//! | 2 | it could not start: an argument or a file refused (named, with the field, the value and what is expected), a backend or a server that cannot be reached; clap's own usage errors exit 2 too |

use std::fmt::Display;
use std::process::ExitCode;

/// It ran, and what it ran failed.
pub const FAILED: u8 = 1;
/// It could not start: refused input, or what it needs is not there.
pub const REFUSED: u8 = 2;

/// 0 when what ran succeeded, [`FAILED`] when it ran and failed.
pub fn outcome(succeeded: bool) -> ExitCode {
    if succeeded {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(FAILED)
    }
}

/// Prints `program: e` on stderr and returns [`REFUSED`].
pub fn refused(program: &str, e: impl Display) -> ExitCode {
    eprintln!("{program}: {e}");
    ExitCode::from(REFUSED)
}

/// A clap value parser: a finite number of seconds above zero (`NaN`,
/// `inf`, `0` and `-1` are refused, naming what was typed).
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!(
            "{v} is not a time: a finite number of seconds above zero"
        )),
        Err(_) => Err(format!("`{s}` is not a number of seconds")),
    }
}

/// A clap value parser: a finite number of seconds, zero or more.
pub fn non_negative_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(v) => Err(format!(
            "{v} is not a time: a finite number of seconds, zero or more"
        )),
        Err(_) => Err(format!("`{s}` is not a number of seconds")),
    }
}

/// A clap value parser for a finite number.
pub fn finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{v} is not a finite number")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// Every binary's arguments fuzzed alike (feature `testing`, for the
/// binaries' own tests): 10,000 command lines of the binary's own words and
/// what a careless or hostile hand types, none of which may panic its
/// parser or the checks the test makes of what parses.
#[cfg(feature = "testing")]
pub mod fuzz {
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};

    /// Arguments that are not what anyone meant.
    pub const CARELESS: &[&str] = &[
        "NaN",
        "nan",
        "inf",
        "-inf",
        "-1",
        "--",
        "-",
        "0",
        "1e999",
        "0.5",
        "30",
        "x",
        "",
        "/",
        "/dev/null",
        "--help",
        "-h",
        "--version",
    ];

    /// Runs `check` on 10,000 argument vectors (the program's name first)
    /// drawn from `words`, [`CARELESS`] and arbitrary strings; a panic in
    /// it (an `assert!` on a parsed value) fails the test with the vector.
    pub fn arguments(program: &str, words: &'static [&'static str], check: impl Fn(Vec<String>)) {
        let word = prop_oneof![
            4 => prop::sample::select(words).prop_map(String::from),
            2 => prop::sample::select(CARELESS).prop_map(String::from),
            1 => "\\PC{0,12}",
        ];
        let argv = prop::collection::vec(word, 0..8);
        let mut runner = TestRunner::new(Config {
            cases: 10_000,
            failure_persistence: None,
            ..Config::default()
        });
        runner
            .run(&argv, |args| {
                check(std::iter::once(program.to_string()).chain(args).collect());
                Ok(())
            })
            .unwrap();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_that_are_not_times_are_refused_naming_what_was_typed() {
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        for bad in ["NaN", "inf", "-inf", "0", "-1", "1e999"] {
            let e = positive_seconds(bad).unwrap_err();
            assert!(e.contains("not a time"), "{bad}: {e}");
        }
        assert!(positive_seconds("soon").unwrap_err().contains("`soon`"));
        assert_eq!(non_negative_seconds("0"), Ok(0.0));
        assert!(non_negative_seconds("NaN").is_err());
        assert!(finite("nan").is_err());
        assert_eq!(finite("-3"), Ok(-3.0));
    }
}
