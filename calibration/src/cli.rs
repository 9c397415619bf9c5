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
