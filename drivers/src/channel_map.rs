//! The channel map: which comedi channel (device, subdevice, channel, range,
//! analog reference) carries which sensor or amplifier line. Loaded from a
//! TOML file in calibration/ and resolved once, at start-up, into fixed
//! indices so the loop never searches.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use maglev_calibration::{parse_toml, read_toml, Checker, FileError, Loaded};
use serde::{Deserialize, Serialize};

use crate::daq::{MAX_AI_CHANNELS, MAX_AO_CHANNELS, MAX_DIO_LINES};

/// Number of magnets (and so of gap, Hall, accelerometer, monitor and
/// command channels) the bogie has.
pub const MAGNETS: usize = 6;
/// Number of lateral lasers.
pub const LATERAL_SENSORS: usize = 2;

/// A signal the bogie carries on an analog input. Magnet and sensor numbers
/// are 1-based, as on the bogie's labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum AnalogInput {
    Gap(usize),
    Lateral(usize),
    Hall(usize),
    Accel(usize),
    CurrentMonitor(usize),
}

/// A signal on an analog output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum AnalogOutput {
    CurrentCommand(usize),
}

/// A digital input line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DigitalInput {
    /// The e-stop chain: asserted when the e-stop is pressed (or the chain is open).
    EStop,
    /// The amplifiers' fault output.
    AmplifierFault,
}

impl DigitalInput {
    /// The name the channel map file uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::EStop => "e_stop",
            Self::AmplifierFault => "amplifier_fault",
        }
    }
}

impl fmt::Display for DigitalInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A digital output line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DigitalOutput {
    AmplifierEnable,
    /// Toggled every tick; the amplifiers' watchdog drops them when it stops.
    Heartbeat,
}

impl DigitalOutput {
    /// The name the channel map file uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::AmplifierEnable => "amplifier_enable",
            Self::Heartbeat => "heartbeat",
        }
    }
}

impl fmt::Display for DigitalOutput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// `prefix` followed by a number from 1 to `max`, written as the bogie's
/// labels write it (`gap_1`, not `gap_01` or `gap_+1`).
fn parse_numbered(s: &str, prefix: &str, max: usize) -> Option<usize> {
    let digits = s.strip_prefix(prefix)?;
    let n: usize = digits.parse().ok()?;
    ((1..=max).contains(&n) && n.to_string() == digits).then_some(n)
}

impl FromStr for AnalogInput {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let found = parse_numbered(s, "gap_", MAGNETS)
            .map(Self::Gap)
            .or_else(|| parse_numbered(s, "lateral_", LATERAL_SENSORS).map(Self::Lateral))
            .or_else(|| parse_numbered(s, "hall_", MAGNETS).map(Self::Hall))
            .or_else(|| parse_numbered(s, "accel_", MAGNETS).map(Self::Accel))
            .or_else(|| parse_numbered(s, "current_monitor_", MAGNETS).map(Self::CurrentMonitor));
        found.ok_or_else(|| {
            "is not an analog input signal: expected gap_1..gap_6, lateral_1..lateral_2, \
             hall_1..hall_6, accel_1..accel_6 or current_monitor_1..current_monitor_6"
                .to_string()
        })
    }
}

impl fmt::Display for AnalogInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Gap(n) => write!(f, "gap_{n}"),
            Self::Lateral(n) => write!(f, "lateral_{n}"),
            Self::Hall(n) => write!(f, "hall_{n}"),
            Self::Accel(n) => write!(f, "accel_{n}"),
            Self::CurrentMonitor(n) => write!(f, "current_monitor_{n}"),
        }
    }
}

impl FromStr for AnalogOutput {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_numbered(s, "current_command_", MAGNETS)
            .map(Self::CurrentCommand)
            .ok_or_else(|| {
                "is not an analog output signal: expected current_command_1..current_command_6"
                    .to_string()
            })
    }
}

impl fmt::Display for AnalogOutput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::CurrentCommand(n) => write!(f, "current_command_{n}"),
        }
    }
}

/// Comedi's analog reference (`AREF_GROUND`, `AREF_COMMON`, `AREF_DIFF`, `AREF_OTHER`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Aref {
    Ground,
    Common,
    Diff,
    Other,
}

/// A DAQ device the map uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceEntry {
    /// The name the channels refer to.
    pub name: String,
    /// The device node, e.g. `/dev/comedi0`.
    pub path: PathBuf,
    /// The comedi driver and board names the device must report.
    pub driver: String,
    pub board: String,
}

/// One analog channel as comedi addresses it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalogEntry {
    pub signal: String,
    pub device: String,
    pub subdevice: u32,
    pub channel: u32,
    /// Comedi's range index on that subdevice.
    pub range: u32,
    /// The range in volts that index stands for (checked against the board).
    pub range_v: [f64; 2],
    pub aref: Aref,
    /// The serial number of the sensor or amplifier on this channel.
    #[serde(default)]
    pub serial: Option<String>,
}

/// One digital line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DigitalEntry<S> {
    pub signal: S,
    pub device: String,
    pub subdevice: u32,
    pub channel: u32,
    /// Whether the signal is asserted by a high level. Safety lines are wired
    /// so that a broken wire reads as asserted (e-stop, fault) or as off
    /// (enable): fail-safe.
    pub active_high: bool,
}

/// The channel map file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelMapFile {
    pub devices: Vec<DeviceEntry>,
    pub analog_inputs: Vec<AnalogEntry>,
    pub analog_outputs: Vec<AnalogEntry>,
    pub digital_inputs: Vec<DigitalEntry<DigitalInput>>,
    pub digital_outputs: Vec<DigitalEntry<DigitalOutput>>,
}

/// Fixed indices of every signal into the scan and output arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SignalIndex {
    pub gap: [usize; MAGNETS],
    pub lateral: [usize; LATERAL_SENSORS],
    pub hall: [usize; MAGNETS],
    pub accel: [usize; MAGNETS],
    pub current_monitor: [usize; MAGNETS],
    pub current_command: [usize; MAGNETS],
    /// Bit positions and active levels of the digital lines.
    pub estop: Line,
    pub amplifier_fault: Line,
    pub amplifier_enable: Line,
    pub heartbeat: Line,
}

/// A digital line's bit in the DI/DO word and its active level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Line {
    pub bit: u32,
    pub active_high: bool,
}

impl Line {
    /// Whether the signal is asserted in the raw word `bits`.
    #[inline]
    pub fn is_asserted(&self, bits: u32) -> bool {
        (bits >> self.bit & 1 == 1) == self.active_high
    }

    /// Drives the signal asserted or not into the raw word `bits`.
    #[inline]
    pub fn drive(&self, bits: &mut u32, asserted: bool) {
        let high = asserted == self.active_high;
        if high {
            *bits |= 1 << self.bit;
        } else {
            *bits &= !(1 << self.bit);
        }
    }
}

/// A validated channel map with its resolved indices.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelMap {
    pub file: ChannelMapFile,
    pub analog_inputs: Vec<AnalogInput>,
    pub analog_outputs: Vec<AnalogOutput>,
    pub index: SignalIndex,
    /// The digital signals the file does not map (only a [`MapMode::Bench`]
    /// map may leave any out). Their [`Line`]s in `index` sit on bits no
    /// mapped line uses, never driven by a backend, and read as not asserted.
    pub unmapped_lines: Vec<&'static str>,
}

/// What a channel map is loaded for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapMode {
    /// A real bogie: every signal, digital lines included, must be mapped.
    Bogie,
    /// A bench or test rig without the bogie's safety wiring (e.g. the
    /// comedi_test virtual board, which has no digital subdevice): the four
    /// digital lines may be left out. Such a map is never armed on a bogie
    /// ([`ChannelMap::require_safety_lines`]).
    Bench,
}

/// A map that lacks the lines a real bogie must have to be armed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the channel map lacks the bogie's {} line(s): a real bogie is never armed without its \
     e-stop, amplifier fault, amplifier enable and heartbeat lines (a map without them runs only in bench mode).",
    .lines.join(", ")
)]
pub struct MissingSafetyLines {
    pub lines: Vec<&'static str>,
}

/// The channel map of the lab's two ni_pcimio boards, shipped in calibration/.
pub fn lab_channel_map_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/channels/lab-ni-pcimio.toml")
}

impl ChannelMap {
    /// Each analog channel's signal with the serial number of the sensor or
    /// amplifier on it: what a sensor calibration's serials are checked against.
    pub fn serials(&self) -> impl Iterator<Item = (&str, Option<&str>)> {
        self.file
            .analog_inputs
            .iter()
            .chain(&self.file.analog_outputs)
            .map(|e| (e.signal.as_str(), e.serial.as_deref()))
    }

    /// Reads, validates and resolves a channel map file.
    pub fn load(path: &Path) -> Result<Loaded<Self>, FileError> {
        let loaded: Loaded<ChannelMapFile> = read_toml(path)?;
        let map = Self::resolve(loaded.value, path)?;
        Ok(Loaded {
            value: map,
            path: loaded.path,
            sha256_hex: loaded.sha256_hex,
        })
    }

    /// Parses, validates and resolves channel map text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, FileError> {
        Self::resolve(parse_toml(text, origin)?, origin)
    }

    /// Reads a map for `mode`: [`MapMode::Bench`] accepts a map without
    /// digital lines (see [`ChannelMap::resolve_with`]).
    pub fn load_with(path: &Path, mode: MapMode) -> Result<Loaded<Self>, FileError> {
        let loaded: Loaded<ChannelMapFile> = read_toml(path)?;
        let map = Self::resolve_with(loaded.value, path, mode)?;
        Ok(Loaded {
            value: map,
            path: loaded.path,
            sha256_hex: loaded.sha256_hex,
        })
    }

    /// Validates the file and resolves every signal to its index; every
    /// signal, digital lines included, must be mapped ([`MapMode::Bogie`]).
    pub fn resolve(file: ChannelMapFile, origin: &Path) -> Result<Self, FileError> {
        Self::resolve_with(file, origin, MapMode::Bogie)
    }

    /// Refuses a map that lacks any of the bogie's e-stop, amplifier fault,
    /// amplifier enable or heartbeat lines. The daemon calls this before it
    /// arms a real bogie; the comedi backend calls it when opened for one.
    pub fn require_safety_lines(&self) -> Result<(), MissingSafetyLines> {
        if self.unmapped_lines.is_empty() {
            Ok(())
        } else {
            Err(MissingSafetyLines {
                lines: self.unmapped_lines.clone(),
            })
        }
    }

    /// As [`ChannelMap::resolve`], but in [`MapMode::Bench`] the digital
    /// lines may be missing: each missing one gets a [`Line`] on a bit no
    /// mapped line uses (counting down from bit 31), active high, so it reads
    /// as not asserted, and is listed in `unmapped_lines`.
    pub fn resolve_with(
        file: ChannelMapFile,
        origin: &Path,
        mode: MapMode,
    ) -> Result<Self, FileError> {
        let mut c = Checker::new(origin);
        let mut devices: BTreeSet<&str> = BTreeSet::new();
        for (i, d) in file.devices.iter().enumerate() {
            c.require(
                devices.insert(d.name.as_str()),
                &format!("devices[{i}].name"),
                &d.name,
                "is the name of another device",
            );
        }
        for (list, count, most, carrier) in [
            (
                "analog_inputs",
                file.analog_inputs.len(),
                MAX_AI_CHANNELS,
                "analog inputs than a scan",
            ),
            (
                "analog_outputs",
                file.analog_outputs.len(),
                MAX_AO_CHANNELS,
                "analog outputs than a write",
            ),
            (
                "digital_inputs",
                file.digital_inputs.len(),
                MAX_DIO_LINES,
                "digital input lines than a scan",
            ),
            (
                "digital_outputs",
                file.digital_outputs.len(),
                MAX_DIO_LINES,
                "digital output lines than a write",
            ),
        ] {
            c.require(
                count <= most,
                list,
                count,
                &format!("more {carrier} carries ({most})"),
            );
        }
        let mut addresses = BTreeSet::new();
        let mut analog_inputs = Vec::new();
        for (i, e) in file.analog_inputs.iter().enumerate() {
            check_analog(&mut c, &devices, &mut addresses, "analog_inputs", i, e);
            match e.signal.parse::<AnalogInput>() {
                Ok(s) => analog_inputs.push(s),
                Err(why) => c.require(
                    false,
                    &format!("analog_inputs[{i}].signal"),
                    &e.signal,
                    &why,
                ),
            }
        }
        let mut analog_outputs = Vec::new();
        for (i, e) in file.analog_outputs.iter().enumerate() {
            check_analog(&mut c, &devices, &mut addresses, "analog_outputs", i, e);
            match e.signal.parse::<AnalogOutput>() {
                Ok(s) => analog_outputs.push(s),
                Err(why) => c.require(
                    false,
                    &format!("analog_outputs[{i}].signal"),
                    &e.signal,
                    &why,
                ),
            }
        }
        for (i, e) in file.digital_inputs.iter().enumerate() {
            let field = format!("digital_inputs[{i}]");
            c.require(
                devices.contains(e.device.as_str()),
                &format!("{field}.device"),
                &e.device,
                "names no device of `devices`",
            );
            c.require(
                addresses.insert((e.device.clone(), e.subdevice, e.channel)),
                &field,
                format!("{}/{}/{}", e.device, e.subdevice, e.channel),
                "uses a channel another entry uses",
            );
        }
        for (i, e) in file.digital_outputs.iter().enumerate() {
            let field = format!("digital_outputs[{i}]");
            c.require(
                devices.contains(e.device.as_str()),
                &format!("{field}.device"),
                &e.device,
                "names no device of `devices`",
            );
            c.require(
                addresses.insert((e.device.clone(), e.subdevice, e.channel)),
                &field,
                format!("{}/{}/{}", e.device, e.subdevice, e.channel),
                "uses a channel another entry uses",
            );
        }
        c.finish()?;

        let find_ai = |signal: AnalogInput| -> Result<usize, FileError> {
            let hits: Vec<usize> = (0..analog_inputs.len())
                .filter(|&k| analog_inputs[k] == signal)
                .collect();
            one_index(origin, "analog_inputs", &signal.to_string(), &hits)
        };
        let find_ao = |signal: AnalogOutput| -> Result<usize, FileError> {
            let hits: Vec<usize> = (0..analog_outputs.len())
                .filter(|&k| analog_outputs[k] == signal)
                .collect();
            one_index(origin, "analog_outputs", &signal.to_string(), &hits)
        };
        // (list, signal) of every digital signal a bench map leaves out.
        let unmapped = std::cell::RefCell::new(Vec::<(&'static str, &'static str)>::new());
        let virtual_line =
            |list: &'static str, name: &'static str, used: usize| -> Result<Line, FileError> {
                let mut u = unmapped.borrow_mut();
                let n_virtual = u.iter().filter(|(l, _)| *l == list).count();
                let bit = MAX_DIO_LINES - 1 - n_virtual;
                if bit < used {
                    return Err(FileError::new(
                        origin,
                        list,
                        name,
                        "this signal is missing and no free bit is left for it",
                    ));
                }
                u.push((list, name));
                Ok(Line {
                    bit: bit as u32,
                    active_high: true,
                })
            };
        let find_di = |signal: DigitalInput| -> Result<Line, FileError> {
            let hits: Vec<usize> = (0..file.digital_inputs.len())
                .filter(|&k| file.digital_inputs[k].signal == signal)
                .collect();
            if hits.is_empty() && mode == MapMode::Bench {
                return virtual_line("digital_inputs", signal.name(), file.digital_inputs.len());
            }
            let k = one_index(origin, "digital_inputs", signal.name(), &hits)?;
            Ok(Line {
                bit: k as u32,
                active_high: file.digital_inputs[k].active_high,
            })
        };
        let find_do = |signal: DigitalOutput| -> Result<Line, FileError> {
            let hits: Vec<usize> = (0..file.digital_outputs.len())
                .filter(|&k| file.digital_outputs[k].signal == signal)
                .collect();
            if hits.is_empty() && mode == MapMode::Bench {
                return virtual_line("digital_outputs", signal.name(), file.digital_outputs.len());
            }
            let k = one_index(origin, "digital_outputs", signal.name(), &hits)?;
            Ok(Line {
                bit: k as u32,
                active_high: file.digital_outputs[k].active_high,
            })
        };
        let per_magnet = |f: &dyn Fn(usize) -> AnalogInput| -> Result<[usize; MAGNETS], FileError> {
            let mut out = [0; MAGNETS];
            for (m, slot) in out.iter_mut().enumerate() {
                *slot = find_ai(f(m + 1))?;
            }
            Ok(out)
        };
        let mut current_command = [0; MAGNETS];
        for (m, slot) in current_command.iter_mut().enumerate() {
            *slot = find_ao(AnalogOutput::CurrentCommand(m + 1))?;
        }
        let index = SignalIndex {
            gap: per_magnet(&AnalogInput::Gap)?,
            lateral: [
                find_ai(AnalogInput::Lateral(1))?,
                find_ai(AnalogInput::Lateral(2))?,
            ],
            hall: per_magnet(&AnalogInput::Hall)?,
            accel: per_magnet(&AnalogInput::Accel)?,
            current_monitor: per_magnet(&AnalogInput::CurrentMonitor)?,
            current_command,
            estop: find_di(DigitalInput::EStop)?,
            amplifier_fault: find_di(DigitalInput::AmplifierFault)?,
            amplifier_enable: find_do(DigitalOutput::AmplifierEnable)?,
            heartbeat: find_do(DigitalOutput::Heartbeat)?,
        };
        let unmapped_lines = unmapped.into_inner().into_iter().map(|(_, n)| n).collect();
        Ok(Self {
            file,
            analog_inputs,
            analog_outputs,
            index,
            unmapped_lines,
        })
    }

    /// The shipped map of the lab's boards.
    pub fn lab() -> Result<Self, FileError> {
        Self::load(&lab_channel_map_path()).map(|l| l.value)
    }
}

fn check_analog(
    c: &mut Checker,
    devices: &BTreeSet<&str>,
    addresses: &mut BTreeSet<(String, u32, u32)>,
    list: &str,
    i: usize,
    e: &AnalogEntry,
) {
    let field = format!("{list}[{i}]");
    c.require(
        devices.contains(e.device.as_str()),
        &format!("{field}.device"),
        &e.device,
        "names no device of `devices`",
    );
    c.interval(&format!("{field}.range_v"), e.range_v);
    c.require(
        addresses.insert((e.device.clone(), e.subdevice, e.channel)),
        &field,
        format!("{}/{}/{}", e.device, e.subdevice, e.channel),
        "uses a channel another entry uses",
    );
}

fn one_index(origin: &Path, list: &str, signal: &str, hits: &[usize]) -> Result<usize, FileError> {
    match hits {
        [k] => Ok(*k),
        [] => Err(FileError::new(
            origin,
            list,
            signal,
            "this signal is missing: every signal of the bogie needs a channel",
        )),
        _ => Err(FileError::new(
            origin,
            list,
            signal,
            "this signal is mapped more than once",
        )),
    }
}
