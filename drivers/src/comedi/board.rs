//! Board discovery and validation: open every device the channel map names
//! (`comedi_open`), list its subdevices (`comedi_get_subdevice_type`,
//! `comedi_get_n_channels`, `comedi_get_maxdata`, `comedi_get_range`), and
//! check the map against them.

use std::ffi::CString;
use std::fmt;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::Arc;

use super::convert::{Conversion, LinearRange, Polynomial};
use super::error::ComediError;
use super::ffi::*;
use super::library::{cstr_static, Comedilib};
use crate::channel_map::{AnalogEntry, Aref, ChannelMap};

/// An open comedi device (`comedi_open`), closed on drop (`comedi_close`).
pub struct Device {
    lib: Arc<Comedilib>,
    handle: NonNull<comedi_t>,
    /// The device's name in the channel map.
    pub name: String,
    pub path: PathBuf,
}

// SAFETY: a comedi_t is used by one thread at a time (the owner of the Device).
unsafe impl Send for Device {}

impl fmt::Debug for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Device")
            .field("name", &self.name)
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        // SAFETY: the handle came from comedi_open and is closed once.
        unsafe { (self.lib.comedi_close)(self.handle.as_ptr()) };
    }
}

impl Device {
    /// Opens `path` with `comedi_open`; a missing node is reported as such.
    pub fn open(lib: &Arc<Comedilib>, name: &str, path: &Path) -> Result<Self, ComediError> {
        if !path.exists() {
            return Err(ComediError::DeviceNodeMissing {
                device: name.to_string(),
                path: path.to_path_buf(),
                driver: "comedi".to_string(),
            });
        }
        let c = CString::new(path.as_os_str().as_bytes()).map_err(|_| ComediError::Open {
            device: name.to_string(),
            path: path.to_path_buf(),
            reason: "the path contains a NUL byte".into(),
        })?;
        // SAFETY: a valid C string; the result is checked for null.
        let raw = unsafe { (lib.comedi_open)(c.as_ptr()) };
        let handle = NonNull::new(raw).ok_or_else(|| ComediError::Open {
            device: name.to_string(),
            path: path.to_path_buf(),
            reason: format!("{} ({})", lib.last_error(), std::io::Error::last_os_error()),
        })?;
        Ok(Self {
            lib: lib.clone(),
            handle,
            name: name.to_string(),
            path: path.to_path_buf(),
        })
    }

    /// The library this device was opened with.
    pub fn lib(&self) -> &Arc<Comedilib> {
        &self.lib
    }

    /// The raw handle, for calls into libcomedi.
    pub fn raw(&self) -> *mut comedi_t {
        self.handle.as_ptr()
    }

    /// `comedi_fileno`.
    pub fn fileno(&self) -> i32 {
        // SAFETY: valid handle.
        unsafe { (self.lib.comedi_fileno)(self.raw()) }
    }

    /// Reads the board's description: driver, board, every subdevice.
    pub fn info(&self) -> BoardInfo {
        let l = &self.lib;
        let h = self.raw();
        // SAFETY: valid handle; the name strings live as long as the handle,
        // and are copied here.
        unsafe {
            let n_sub = (l.comedi_get_n_subdevices)(h).max(0) as u32;
            let subdevices = (0..n_sub).map(|s| self.subdevice_info(s)).collect();
            BoardInfo {
                device: self.name.clone(),
                path: self.path.clone(),
                driver: cstr_static((l.comedi_get_driver_name)(h)).to_string(),
                board: cstr_static((l.comedi_get_board_name)(h)).to_string(),
                version_code: (l.comedi_get_version_code)(h).max(0) as u32,
                subdevices,
            }
        }
    }

    fn subdevice_info(&self, s: u32) -> SubdeviceInfo {
        let l = &self.lib;
        let h = self.raw();
        // SAFETY: valid handle and subdevice index below n_subdevices.
        unsafe {
            let kind = SubdeviceKind::from_raw((l.comedi_get_subdevice_type)(h, s));
            let flags = (l.comedi_get_subdevice_flags)(h, s);
            let n_channels = (l.comedi_get_n_channels)(h, s).max(0) as u32;
            let (maxdata, ranges) = if n_channels > 0 {
                ((l.comedi_get_maxdata)(h, s, 0), self.ranges(s, 0))
            } else {
                (0, Vec::new())
            };
            SubdeviceInfo {
                index: s,
                kind,
                flags,
                n_channels,
                maxdata,
                ranges,
            }
        }
    }

    /// The ranges of one channel (`comedi_get_n_ranges`, `comedi_get_range`).
    pub fn ranges(&self, s: u32, chan: u32) -> Vec<RangeInfo> {
        let l = &self.lib;
        // SAFETY: valid handle; comedi_get_range returns a pointer into
        // libcomedi's per-device table (or null), read at once.
        unsafe {
            let n = (l.comedi_get_n_ranges)(self.raw(), s, chan).max(0) as u32;
            (0..n)
                .filter_map(|r| {
                    let p = (l.comedi_get_range)(self.raw(), s, chan, r);
                    p.as_ref().map(|rg| RangeInfo {
                        index: r,
                        min: rg.min,
                        max: rg.max,
                        unit: rg.unit,
                    })
                })
                .collect()
        }
    }

    /// `comedi_get_maxdata` of one channel.
    pub fn maxdata(&self, s: u32, chan: u32) -> u32 {
        // SAFETY: valid handle.
        unsafe { (self.lib.comedi_get_maxdata)(self.raw(), s, chan) }
    }

    /// How one channel converts: its soft calibration from the board's
    /// calibration file (`comedi_get_default_calibration_path`,
    /// `comedi_parse_calibration_file`, `comedi_get_softcal_converter`) when
    /// the subdevice is `SDF_SOFT_CALIBRATED` and the file exists, else its
    /// linear range (`comedi_to_phys` / `comedi_from_phys`).
    pub fn conversion(
        &self,
        s: u32,
        chan: u32,
        range: u32,
        direction: Direction,
    ) -> Option<(Conversion, Calibration)> {
        let rg = self
            .ranges(s, chan)
            .into_iter()
            .find(|r| r.index == range)?;
        let linear = LinearRange {
            min: rg.min,
            max: rg.max,
            maxdata: self.maxdata(s, chan),
        };
        let l = &self.lib;
        // SAFETY: valid handle and indices; the path is freed with free(3) as
        // comedilib documents; the parsed calibration is released with
        // comedi_cleanup_calibration.
        unsafe {
            let flags = (l.comedi_get_subdevice_flags)(self.raw(), s);
            if flags & SDF_SOFT_CALIBRATED == 0 {
                return Some((Conversion::Linear(linear), Calibration::Hardware));
            }
            let p = (l.comedi_get_default_calibration_path)(self.raw());
            if p.is_null() {
                return Some((
                    Conversion::Linear(linear),
                    Calibration::SoftCalFileMissing(PathBuf::new()),
                ));
            }
            let path = PathBuf::from(std::ffi::OsStr::from_bytes(
                std::ffi::CStr::from_ptr(p).to_bytes(),
            ));
            let cal = if path.exists() {
                (l.comedi_parse_calibration_file)(p)
            } else {
                std::ptr::null_mut()
            };
            libc::free(p.cast());
            if cal.is_null() {
                return Some((
                    Conversion::Linear(linear),
                    Calibration::SoftCalFileMissing(path),
                ));
            }
            let mut poly = comedi_polynomial_t::default();
            let dir = match direction {
                Direction::ToPhysical => COMEDI_TO_PHYSICAL,
                Direction::FromPhysical => COMEDI_FROM_PHYSICAL,
            };
            let ok = (l.comedi_get_softcal_converter)(s, chan, range, dir, cal, &mut poly) == 0;
            (l.comedi_cleanup_calibration)(cal);
            if ok {
                Some((
                    Conversion::SoftCal {
                        poly: Polynomial::from(poly),
                        range: linear,
                    },
                    Calibration::SoftCal(path),
                ))
            } else {
                Some((
                    Conversion::Linear(linear),
                    Calibration::SoftCalFileMissing(path),
                ))
            }
        }
    }
}

/// The direction of a conversion, for `comedi_get_softcal_converter`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    ToPhysical,
    FromPhysical,
}

/// Where a channel's conversion comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Calibration {
    /// The board calibrates in hardware (caldacs, e.g. the NI E series): its
    /// nominal range is the conversion.
    Hardware,
    /// The soft calibration of this file.
    SoftCal(PathBuf),
    /// A soft-calibrated subdevice without a usable calibration file: the
    /// nominal range is used (run `comedi_soft_calibrate` to make one).
    SoftCalFileMissing(PathBuf),
}

impl fmt::Display for Calibration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Hardware => f.write_str("nominal range"),
            Self::SoftCal(p) => write!(f, "soft calibration {}", p.display()),
            Self::SoftCalFileMissing(p) => {
                write!(
                    f,
                    "nominal range (no soft calibration file {})",
                    p.display()
                )
            }
        }
    }
}

/// A subdevice's type (`enum comedi_subdevice_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SubdeviceKind {
    Unused,
    AnalogInput,
    AnalogOutput,
    DigitalInput,
    DigitalOutput,
    DigitalIo,
    Counter,
    Timer,
    Memory,
    Calibration,
    Processor,
    Serial,
    Pwm,
    Other(i32),
}

impl SubdeviceKind {
    pub fn from_raw(t: i32) -> Self {
        match t {
            COMEDI_SUBD_UNUSED => Self::Unused,
            COMEDI_SUBD_AI => Self::AnalogInput,
            COMEDI_SUBD_AO => Self::AnalogOutput,
            COMEDI_SUBD_DI => Self::DigitalInput,
            COMEDI_SUBD_DO => Self::DigitalOutput,
            COMEDI_SUBD_DIO => Self::DigitalIo,
            COMEDI_SUBD_COUNTER => Self::Counter,
            COMEDI_SUBD_TIMER => Self::Timer,
            COMEDI_SUBD_MEMORY => Self::Memory,
            COMEDI_SUBD_CALIB => Self::Calibration,
            COMEDI_SUBD_PROC => Self::Processor,
            COMEDI_SUBD_SERIAL => Self::Serial,
            COMEDI_SUBD_PWM => Self::Pwm,
            other => Self::Other(other),
        }
    }

    /// The name comedi's documentation uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::Unused => "an unused subdevice",
            Self::AnalogInput => "an analog input subdevice",
            Self::AnalogOutput => "an analog output subdevice",
            Self::DigitalInput => "a digital input subdevice",
            Self::DigitalOutput => "a digital output subdevice",
            Self::DigitalIo => "a digital I/O subdevice",
            Self::Counter => "a counter subdevice",
            Self::Timer => "a timer subdevice",
            Self::Memory => "a memory subdevice",
            Self::Calibration => "a calibration subdevice",
            Self::Processor => "a processor subdevice",
            Self::Serial => "a serial subdevice",
            Self::Pwm => "a PWM subdevice",
            Self::Other(_) => "a subdevice of unknown type",
        }
    }

    fn short(self) -> &'static str {
        match self {
            Self::Unused => "unused",
            Self::AnalogInput => "AI",
            Self::AnalogOutput => "AO",
            Self::DigitalInput => "DI",
            Self::DigitalOutput => "DO",
            Self::DigitalIo => "DIO",
            Self::Counter => "counter",
            Self::Timer => "timer",
            Self::Memory => "memory",
            Self::Calibration => "calib",
            Self::Processor => "proc",
            Self::Serial => "serial",
            Self::Pwm => "PWM",
            Self::Other(_) => "other",
        }
    }
}

/// One range of a channel (`comedi_range`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeInfo {
    pub index: u32,
    pub min: f64,
    pub max: f64,
    pub unit: u32,
}

pub(crate) fn unit_name(unit: u32) -> &'static str {
    match unit {
        UNIT_VOLT => "V",
        UNIT_MA => "mA",
        UNIT_NONE => "(no unit)",
        _ => "(unknown unit)",
    }
}

/// One subdevice as the board describes it (channel 0's maxdata and ranges).
#[derive(Debug, Clone, PartialEq)]
pub struct SubdeviceInfo {
    pub index: u32,
    pub kind: SubdeviceKind,
    pub flags: i32,
    pub n_channels: u32,
    pub maxdata: u32,
    pub ranges: Vec<RangeInfo>,
}

/// One board: what `comedi_get_driver_name`, `comedi_get_board_name` and
/// the subdevice queries report.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardInfo {
    pub device: String,
    pub path: PathBuf,
    pub driver: String,
    pub board: String,
    pub version_code: u32,
    pub subdevices: Vec<SubdeviceInfo>,
}

impl fmt::Display for BoardInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.version_code;
        writeln!(
            f,
            "device `{}` {}: driver {}, board {}, comedi {}.{}.{}, {} subdevices",
            self.device,
            self.path.display(),
            self.driver,
            self.board,
            v >> 16,
            (v >> 8) & 0xff,
            v & 0xff,
            self.subdevices.len()
        )?;
        for s in &self.subdevices {
            write!(
                f,
                "  subdevice {:2}: {:7} {:3} channels",
                s.index,
                s.kind.short(),
                s.n_channels
            )?;
            if s.maxdata > 0 {
                write!(f, ", maxdata {}", s.maxdata)?;
            }
            if !s.ranges.is_empty()
                && matches!(
                    s.kind,
                    SubdeviceKind::AnalogInput | SubdeviceKind::AnalogOutput
                )
            {
                f.write_str(", ranges")?;
                for r in &s.ranges {
                    write!(
                        f,
                        " {}:[{}, {}]{}",
                        r.index,
                        r.min,
                        r.max,
                        unit_name(r.unit)
                    )?;
                }
            }
            let mut tags = Vec::new();
            if s.flags & SDF_CMD_READ != 0 {
                tags.push("cmd-read");
            }
            if s.flags & SDF_CMD_WRITE != 0 {
                tags.push("cmd-write");
            }
            if s.flags & SDF_SOFT_CALIBRATED != 0 {
                tags.push("soft-calibrated");
            }
            if s.flags & SDF_LSAMPL != 0 {
                tags.push("32-bit samples");
            }
            if !tags.is_empty() {
                write!(f, " ({})", tags.join(", "))?;
            }
            writeln!(f)?;
        }
        Ok(())
    }
}

/// Tolerance when comparing a map's `range_v` with the board's range.
pub const RANGE_TOLERANCE_V: f64 = 1e-6;

fn aref_flag(a: Aref) -> (i32, &'static str) {
    match a {
        Aref::Ground => (SDF_GROUND, "ground"),
        Aref::Common => (SDF_COMMON, "common"),
        Aref::Diff => (SDF_DIFF, "diff"),
        Aref::Other => (SDF_OTHER, "other"),
    }
}

/// comedi's `AREF_*` code for a map's analog reference.
pub fn aref_code(a: Aref) -> u32 {
    match a {
        Aref::Ground => AREF_GROUND,
        Aref::Common => AREF_COMMON,
        Aref::Diff => AREF_DIFF,
        Aref::Other => AREF_OTHER,
    }
}

/// Checks every device and channel of `map` against the open `devices`
/// (one per map device, in map order) and returns every problem found.
pub fn validate(map: &ChannelMap, devices: &[Device]) -> Vec<ComediError> {
    let mut problems = Vec::new();
    let infos: Vec<BoardInfo> = devices.iter().map(Device::info).collect();
    for (d, info) in map.file.devices.iter().zip(&infos) {
        if info.driver != d.driver {
            problems.push(ComediError::DriverMismatch {
                device: d.name.clone(),
                path: d.path.clone(),
                expected: d.driver.clone(),
                found: info.driver.clone(),
            });
        }
        if info.board != d.board {
            problems.push(ComediError::BoardMismatch {
                device: d.name.clone(),
                path: d.path.clone(),
                expected: d.board.clone(),
                found: info.board.clone(),
            });
        }
    }
    let find = |name: &str| map.file.devices.iter().position(|d| d.name == name);
    for (e, kind) in map
        .file
        .analog_inputs
        .iter()
        .map(|e| (e, SubdeviceKind::AnalogInput))
        .chain(
            map.file
                .analog_outputs
                .iter()
                .map(|e| (e, SubdeviceKind::AnalogOutput)),
        )
    {
        let Some(k) = find(&e.device) else { continue };
        if let Err(p) = check_analog(e, kind, &devices[k], &infos[k]) {
            problems.push(p);
        }
    }
    for e in &map.file.digital_inputs {
        let Some(k) = find(&e.device) else { continue };
        if let Err(p) = check_digital(
            e.signal.name(),
            &e.device,
            e.subdevice,
            e.channel,
            &[SubdeviceKind::DigitalInput, SubdeviceKind::DigitalIo],
            "a digital input or digital I/O subdevice",
            &infos[k],
        ) {
            problems.push(p);
        }
    }
    for e in &map.file.digital_outputs {
        let Some(k) = find(&e.device) else { continue };
        if let Err(p) = check_digital(
            e.signal.name(),
            &e.device,
            e.subdevice,
            e.channel,
            &[SubdeviceKind::DigitalOutput, SubdeviceKind::DigitalIo],
            "a digital output or digital I/O subdevice",
            &infos[k],
        ) {
            problems.push(p);
        }
    }
    problems
}

fn subdevice<'a>(
    signal: &str,
    device: &str,
    s: u32,
    info: &'a BoardInfo,
) -> Result<&'a SubdeviceInfo, ComediError> {
    info.subdevices
        .get(s as usize)
        .ok_or_else(|| ComediError::NoSubdevice {
            signal: signal.to_string(),
            device: device.to_string(),
            subdevice: s,
            n_subdevices: info.subdevices.len() as u32,
        })
}

fn check_analog(
    e: &AnalogEntry,
    kind: SubdeviceKind,
    dev: &Device,
    info: &BoardInfo,
) -> Result<(), ComediError> {
    let sig = || e.signal.clone();
    let sub = subdevice(&e.signal, &e.device, e.subdevice, info)?;
    if sub.kind != kind {
        return Err(ComediError::SubdeviceType {
            signal: sig(),
            device: e.device.clone(),
            subdevice: e.subdevice,
            expected: kind.name(),
            found: sub.kind.name(),
        });
    }
    if e.channel >= sub.n_channels {
        return Err(ComediError::NoChannel {
            signal: sig(),
            device: e.device.clone(),
            subdevice: e.subdevice,
            channel: e.channel,
            n_channels: sub.n_channels,
        });
    }
    let (flag, aref) = aref_flag(e.aref);
    if sub.flags & flag == 0 {
        return Err(ComediError::ArefUnsupported {
            signal: sig(),
            device: e.device.clone(),
            subdevice: e.subdevice,
            aref,
        });
    }
    let maxdata = dev.maxdata(e.subdevice, e.channel);
    if maxdata == 0 || maxdata > 0x00ff_ffff || (maxdata as u64 + 1).count_ones() != 1 {
        return Err(ComediError::BadMaxdata {
            signal: sig(),
            device: e.device.clone(),
            subdevice: e.subdevice,
            channel: e.channel,
            maxdata,
        });
    }
    let ranges = dev.ranges(e.subdevice, e.channel);
    let Some(r) = ranges.iter().find(|r| r.index == e.range) else {
        return Err(ComediError::NoRange {
            signal: sig(),
            device: e.device.clone(),
            subdevice: e.subdevice,
            channel: e.channel,
            range: e.range,
            n_ranges: ranges.len() as u32,
        });
    };
    if r.unit != UNIT_VOLT
        || (r.min - e.range_v[0]).abs() > RANGE_TOLERANCE_V
        || (r.max - e.range_v[1]).abs() > RANGE_TOLERANCE_V
    {
        return Err(ComediError::RangeMismatch {
            signal: sig(),
            device: e.device.clone(),
            subdevice: e.subdevice,
            channel: e.channel,
            range: e.range,
            map_min: e.range_v[0],
            map_max: e.range_v[1],
            board_min: r.min,
            board_max: r.max,
            unit: unit_name(r.unit),
        });
    }
    Ok(())
}

fn check_digital(
    signal: &str,
    device: &str,
    s: u32,
    chan: u32,
    kinds: &[SubdeviceKind],
    expected: &'static str,
    info: &BoardInfo,
) -> Result<(), ComediError> {
    let sub = subdevice(signal, device, s, info)?;
    if !kinds.contains(&sub.kind) {
        return Err(ComediError::SubdeviceType {
            signal: signal.to_string(),
            device: device.to_string(),
            subdevice: s,
            expected,
            found: sub.kind.name(),
        });
    }
    if chan >= sub.n_channels {
        return Err(ComediError::NoChannel {
            signal: signal.to_string(),
            device: device.to_string(),
            subdevice: s,
            channel: chan,
            n_channels: sub.n_channels,
        });
    }
    Ok(())
}
