//! The lab's parameter and calibration files: their formats, loading with
//! checksums, validation with errors that name file, field and value, and
//! the electromagnet laws the parameters describe; and the command line's
//! shared exit codes and argument checks ([`cli`]).

pub mod cli;
pub mod error;
pub mod fit;
pub mod load;
pub mod magnetics;
pub mod params;
pub mod sensor_cal;

pub use error::{Checker, FileError};
pub use load::{parse_toml, read_toml, sha256_hex, Loaded};
pub use magnetics::{ForceGradients, LawTerms, MagnetAnchor, MagnetModel, MagnetPoint};
pub use params::BogieParams;
