//! One error type for every file the project reads: it names the file, the
//! field and the offending value, so an operator can fix the file at once.

use std::fmt;
use std::path::{Path, PathBuf};

/// What went wrong with one input file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct FileError {
    /// The file as the user named it.
    pub file: PathBuf,
    /// The dotted path of the field (`gap.nominal_m`), or empty when the
    /// whole file is at fault (unreadable, not TOML).
    pub field: String,
    /// The offending value as written, or empty.
    pub value: String,
    /// Why the value is refused.
    pub problem: String,
}

impl FileError {
    pub fn new(
        file: &Path,
        field: impl Into<String>,
        value: impl fmt::Display,
        problem: impl Into<String>,
    ) -> Self {
        Self {
            file: file.to_path_buf(),
            field: field.into(),
            value: value.to_string(),
            problem: problem.into(),
        }
    }

    /// An error about the file as a whole (I/O, syntax).
    pub fn whole_file(file: &Path, problem: impl Into<String>) -> Self {
        Self::new(file, "", "", problem)
    }
}

impl fmt::Display for FileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if !self.field.is_empty() {
            write!(f, ": field `{}`", self.field)?;
        }
        if !self.value.is_empty() {
            write!(f, " = {}", self.value)?;
        }
        write!(f, ": {}", self.problem)
    }
}

/// Collects the validation findings of one file, so a loader can report the
/// first problem with its field path while the checks stay one-liners.
pub struct Checker<'a> {
    file: &'a Path,
    first: Option<FileError>,
}

impl<'a> Checker<'a> {
    pub fn new(file: &'a Path) -> Self {
        Self { file, first: None }
    }

    /// Records a problem with `field` unless `ok` holds.
    pub fn require(&mut self, ok: bool, field: &str, value: impl fmt::Display, problem: &str) {
        if !ok && self.first.is_none() {
            self.first = Some(FileError::new(self.file, field, value, problem));
        }
    }

    /// A finite number greater than zero.
    pub fn positive(&mut self, field: &str, value: f64) {
        self.require(
            value.is_finite() && value > 0.0,
            field,
            value,
            "must be a finite number greater than zero",
        );
    }

    /// A finite number zero or greater.
    pub fn non_negative(&mut self, field: &str, value: f64) {
        self.require(
            value.is_finite() && value >= 0.0,
            field,
            value,
            "must be a finite number zero or greater",
        );
    }

    /// A finite `[low, high]` pair with `low < high`.
    pub fn interval(&mut self, field: &str, value: [f64; 2]) {
        self.require(
            value.iter().all(|v| v.is_finite()) && value[0] < value[1],
            field,
            format!("[{}, {}]", value[0], value[1]),
            "must be [low, high] with low < high",
        );
    }

    pub fn file(&self) -> &Path {
        self.file
    }

    pub fn finish(self) -> Result<(), FileError> {
        match self.first {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}
