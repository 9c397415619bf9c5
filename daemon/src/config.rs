//! The daemon's configuration file (`daemon/maglevd.toml` is the shipped
//! one): which parameter and channel-map files, the loop's rate and rings,
//! the real-time options, and the logger. Every field has a default;
//! unknown fields are refused. Relative paths are from the file's folder.

use std::path::{Path, PathBuf};

use maglev_calibration::{read_toml, Checker, FileError};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The bogie's parameter file.
    pub params: PathBuf,
    /// The DAQ channel map.
    pub channel_map: PathBuf,
    /// Where `maglevd run NAME` looks for `NAME.toml`.
    pub procedures_dir: PathBuf,
    #[serde(rename = "loop")]
    pub rt_loop: LoopConfig,
    pub realtime: RealtimeConfig,
    pub log: LogConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Ticks per second. The controllers are discretized at this rate (it
    /// replaces the parameter file's `sensors.sample_rate_hz` for the run).
    pub rate_hz: f64,
    /// Capacity of the sample ring to the logger (samples).
    pub sample_ring: usize,
    /// Capacity of the event ring (events).
    pub event_ring: usize,
    /// Capacity of the command ring into the loop.
    pub command_ring: usize,
    /// More consecutive overruns than this trip a controlled landing.
    pub max_consecutive_overruns: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Lock all pages in memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`).
    pub mlockall: bool,
    /// SCHED_FIFO priority of the loop thread (1..99); absent: normal scheduling.
    pub sched_fifo_priority: Option<i32>,
    /// Pin the loop thread to this CPU; absent: no pinning.
    pub cpu: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Where run logs go when `--log-dir` is not given.
    pub dir: PathBuf,
    /// The logger closes a chunk and flushes the file at least this often (s).
    pub flush_interval_s: f64,
    pub zstd_level: u32,
    /// A chunk is closed when it reaches this many bytes (before compression).
    pub chunk_size_bytes: u64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10_000.0,
            sample_ring: 16_384,
            event_ring: 1024,
            command_ring: 64,
            max_consecutive_overruns: 10,
        }
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("runs"),
            flush_interval_s: 1.0,
            zstd_level: 3,
            chunk_size_bytes: 4 << 20,
        }
    }
}

fn repo() -> PathBuf {
    tidy(&Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
}

/// `a/b/../c` -> `a/c`, lexically (no file system access), so paths in
/// messages and logs read as the operator would write them.
pub fn tidy(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other.as_os_str()),
        }
    }
    out
}

impl Default for Config {
    fn default() -> Self {
        Self {
            params: repo().join("calibration/bogie/odu-bogie.toml"),
            channel_map: repo().join("calibration/channels/lab-ni-pcimio.toml"),
            procedures_dir: repo().join("calibration/procedures"),
            rt_loop: LoopConfig::default(),
            realtime: RealtimeConfig::default(),
            log: LogConfig::default(),
        }
    }
}

/// The shipped configuration file.
pub fn default_config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("maglevd.toml")
}

impl Config {
    /// Reads and validates a config file; relative paths become relative to its folder.
    pub fn load(path: &Path) -> Result<(Self, String), FileError> {
        let loaded = read_toml::<Config>(path)?;
        let mut c = loaded.value;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut c.params, &mut c.channel_map, &mut c.procedures_dir] {
            if p.is_relative() {
                *p = base.join(&*p);
            }
            *p = tidy(p);
        }
        // `log.dir` stays relative to the working directory, like `--log-dir`.
        c.validate(path)?;
        Ok((c, loaded.sha256_hex))
    }

    pub fn validate(&self, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        let l = &self.rt_loop;
        c.require(
            l.rate_hz.is_finite() && (100.0..=100_000.0).contains(&l.rate_hz),
            "loop.rate_hz",
            l.rate_hz,
            "must be between 100 and 100000 ticks per second",
        );
        for (field, v) in [
            ("loop.sample_ring", l.sample_ring),
            ("loop.event_ring", l.event_ring),
            ("loop.command_ring", l.command_ring),
        ] {
            c.require(v >= 16, field, v, "must hold at least 16 entries");
        }
        if let Some(p) = self.realtime.sched_fifo_priority {
            c.require(
                (1..=99).contains(&p),
                "realtime.sched_fifo_priority",
                p,
                "must be a SCHED_FIFO priority, 1..99",
            );
        }
        c.require(
            self.log.flush_interval_s.is_finite()
                && self.log.flush_interval_s > 0.0
                && self.log.flush_interval_s <= 1.0,
            "log.flush_interval_s",
            self.log.flush_interval_s,
            "must be above zero and at most 1 s (a crash loses at most that)",
        );
        c.require(
            (1..=19).contains(&self.log.zstd_level),
            "log.zstd_level",
            self.log.zstd_level,
            "must be a zstd level, 1..19",
        );
        c.require(
            self.log.chunk_size_bytes >= 4096,
            "log.chunk_size_bytes",
            self.log.chunk_size_bytes,
            "must be at least 4096",
        );
        c.finish()
    }
}
