//! [`ComediDaq`]: the [`Daq`] on comedi boards, through instruction lists
//! built once at open.
//!
//! Per tick and per device there is one `comedi_do_insnlist` (one
//! `ioctl(COMEDI_INSNLIST)`) for the inputs (an `INSN_READ` of one sample per
//! analog input, an `INSN_BITS` per digital-input subdevice) and one for the
//! outputs (an `INSN_WRITE` per analog output, an `INSN_BITS` with the write
//! mask per digital-output subdevice). With the lab's map (inputs on one
//! board, outputs on the other) that is exactly two system calls a tick.
//! Nothing is allocated and no lock is taken in `read_scan`/`write`: the
//! instruction arrays, their data words and the conversions are built at
//! open and locked in memory with `mlock(2)`.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

use super::board::{aref_code, validate, BoardInfo, Calibration, Device, Direction};
use super::convert::Conversion;
use super::error::ComediError;
use super::ffi::*;
use super::library::Comedilib;
use crate::channel_map::{AnalogEntry, ChannelMap, MapMode};
use crate::daq::{Daq, DaqError, InputScan, OutputFrame};

/// How the backend is opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenOptions {
    /// [`MapMode::Bogie`] refuses a map without the safety lines.
    pub mode: MapMode,
    /// `mlock(2)` the instruction lists and their data (a failure is
    /// reported in [`ComediDaq::memory_locked`], not fatal).
    pub lock_memory: bool,
}

impl Default for OpenOptions {
    fn default() -> Self {
        Self {
            mode: MapMode::Bogie,
            lock_memory: true,
        }
    }
}

/// What a mapped channel is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelKind {
    AnalogInput,
    AnalogOutput,
    DigitalInput,
    DigitalOutput,
}

impl ChannelKind {
    pub fn short(self) -> &'static str {
        match self {
            Self::AnalogInput => "AI",
            Self::AnalogOutput => "AO",
            Self::DigitalInput => "DI",
            Self::DigitalOutput => "DO",
        }
    }
}

/// One mapped channel as opened: where it is and how it converts.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    pub kind: ChannelKind,
    pub signal: String,
    /// Its position: `ai_v`/`ao_v` index, or bit of `di`/`do_bits`.
    pub index: usize,
    pub device: String,
    pub subdevice: u32,
    pub channel: u32,
    /// Analog only: range index, conversion and its source.
    pub range: Option<u32>,
    pub conversion: Option<Conversion>,
    pub calibration: Option<Calibration>,
    pub active_high: Option<bool>,
}

#[derive(Debug, Clone, Copy)]
struct AiSlot {
    scan_index: usize,
    data: usize,
    conv: Conversion,
}

#[derive(Debug, Clone, Copy)]
struct AoSlot {
    frame_index: usize,
    data: usize,
    conv: Conversion,
    /// The code for 0 V, written instead of a non-finite value.
    zero_code: u32,
}

/// One `INSN_BITS` and the map lines it carries: (line within the word, map bit).
#[derive(Debug, Clone)]
struct BitsSlot {
    data: usize,
    mask: u32,
    lines: Box<[(u32, u32)]>,
}

/// A prebuilt instruction list with its data words and the name of each
/// instruction (for errors).
struct InsnList {
    insns: Box<[comedi_insn]>,
    _data: Box<[lsampl_t]>,
    data_ptr: *mut lsampl_t,
    list: comedi_insnlist,
    labels: Box<[String]>,
}

/// What one instruction does, before the data words exist.
struct Spec {
    insn: u32,
    n: u32,
    subdev: u32,
    chanspec: u32,
    label: String,
}

impl InsnList {
    fn build(specs: Vec<Spec>) -> Self {
        let words: usize = specs.iter().map(|s| s.n as usize).sum();
        let mut data = vec![0 as lsampl_t; words.max(1)].into_boxed_slice();
        let data_ptr = data.as_mut_ptr();
        let mut off = 0usize;
        let mut labels = Vec::with_capacity(specs.len());
        let mut insns = Vec::with_capacity(specs.len());
        for s in specs {
            insns.push(comedi_insn {
                insn: s.insn,
                n: s.n,
                // SAFETY: off + n <= words, inside `data`, which is never reallocated.
                data: unsafe { data_ptr.add(off) },
                subdev: s.subdev,
                chanspec: s.chanspec,
                unused: [0; 3],
            });
            off += s.n as usize;
            labels.push(s.label);
        }
        let mut insns = insns.into_boxed_slice();
        let list = comedi_insnlist {
            n_insns: insns.len() as u32,
            insns: insns.as_mut_ptr(),
        };
        Self {
            insns,
            _data: data,
            data_ptr,
            list,
            labels: labels.into_boxed_slice(),
        }
    }

    fn is_empty(&self) -> bool {
        self.insns.is_empty()
    }

    #[inline]
    fn word(&self, i: usize) -> u32 {
        // SAFETY: slot indices were computed inside the buffer at build time.
        unsafe { *self.data_ptr.add(i) }
    }

    #[inline]
    fn set(&mut self, i: usize, v: u32) {
        // SAFETY: as above; the kernel only touches the buffer during the ioctl.
        unsafe { *self.data_ptr.add(i) = v }
    }

    fn lock(&self) -> Result<(), String> {
        let regions: [(*const u8, usize); 2] = [
            (
                self.insns.as_ptr().cast(),
                std::mem::size_of_val(&*self.insns),
            ),
            (
                self._data.as_ptr().cast(),
                std::mem::size_of_val(&*self._data),
            ),
        ];
        for (p, len) in regions {
            if len == 0 {
                continue;
            }
            // SAFETY: the region is owned memory of this list.
            if unsafe { libc::mlock(p.cast(), len) } != 0 {
                return Err(std::io::Error::last_os_error().to_string());
            }
        }
        Ok(())
    }
}

/// One device's prebuilt I/O.
struct DevIo {
    dev: Device,
    rd: InsnList,
    wr: InsnList,
    ai: Box<[AiSlot]>,
    di: Box<[BitsSlot]>,
    ao: Box<[AoSlot]>,
    dout: Box<[BitsSlot]>,
}

/// The comedi backend. Build it with [`ComediDaq::open`].
pub struct ComediDaq {
    lib: Arc<Comedilib>,
    io: Vec<DevIo>,
    boards: Vec<BoardInfo>,
    channels: Vec<ChannelInfo>,
    safe: OutputFrame,
    err_buf: String,
    memory_locked: Result<(), String>,
    mode: MapMode,
}

// SAFETY: the raw pointers inside point into buffers this value owns; the
// backend is used by one thread at a time.
unsafe impl Send for ComediDaq {}

impl std::fmt::Debug for ComediDaq {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ComediDaq")
            .field("boards", &self.boards)
            .field("mode", &self.mode)
            .finish_non_exhaustive()
    }
}

const ERR_CAPACITY: usize = 512;

impl ComediDaq {
    /// Loads libcomedi ([`Comedilib::shared`]), opens every device of the
    /// map, validates the boards against it, configures the digital lines
    /// (`comedi_dio_config`), builds the instruction lists and drives the
    /// safe state (every analog output at 0 V, every digital output
    /// deasserted). In [`MapMode::Bogie`] a map without the safety lines is
    /// refused before anything is opened.
    pub fn open(map: &ChannelMap, opts: OpenOptions) -> Result<Self, ComediError> {
        if opts.mode == MapMode::Bogie {
            map.require_safety_lines()
                .map_err(|e| ComediError::SafetyLinesMissing {
                    lines: e.lines.join(", "),
                })?;
        }
        let lib = Comedilib::shared()?;
        Self::open_with(lib, map, opts)
    }

    /// As [`ComediDaq::open`], with a given library.
    pub fn open_with(
        lib: Arc<Comedilib>,
        map: &ChannelMap,
        opts: OpenOptions,
    ) -> Result<Self, ComediError> {
        if opts.mode == MapMode::Bogie {
            map.require_safety_lines()
                .map_err(|e| ComediError::SafetyLinesMissing {
                    lines: e.lines.join(", "),
                })?;
        }
        let devices = open_devices(&lib, map)?;
        if let Some(p) = validate(map, &devices).into_iter().next() {
            return Err(p);
        }
        let boards = devices.iter().map(Device::info).collect();
        let mut channels = Vec::new();
        let mut io = Vec::new();
        for dev in devices {
            io.push(build_device(dev, map, &mut channels)?);
        }
        let mut me = Self {
            lib,
            io,
            boards,
            channels,
            safe: safe_frame(map),
            err_buf: String::with_capacity(ERR_CAPACITY),
            memory_locked: Ok(()),
            mode: opts.mode,
        };
        if opts.lock_memory {
            me.memory_locked = me
                .io
                .iter()
                .try_for_each(|d| d.rd.lock().and_then(|_| d.wr.lock()))
                .map_err(|e| format!("mlock of the instruction lists failed: {e}"));
        } else {
            me.memory_locked = Err("not requested".into());
        }
        let safe = me.safe;
        me.write(&safe).map_err(|e| ComediError::Io {
            what: "driving the safe state at open".into(),
            device: me
                .boards
                .first()
                .map(|b| b.device.clone())
                .unwrap_or_default(),
            subdevice: 0,
            reason: e.to_string(),
        })?;
        Ok(me)
    }

    /// The boards as discovered at open.
    pub fn boards(&self) -> &[BoardInfo] {
        &self.boards
    }

    /// Every mapped channel, in map order (AI, AO, DI, DO).
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// The library in use.
    pub fn library(&self) -> &Arc<Comedilib> {
        &self.lib
    }

    /// Whether the instruction lists are locked in memory, or why not.
    pub fn memory_locked(&self) -> &Result<(), String> {
        &self.memory_locked
    }

    /// The frame that holds the bogie safe: 0 V on every analog output and
    /// every digital output deasserted (amplifiers disabled, no heartbeat).
    pub fn safe_frame(&self) -> OutputFrame {
        self.safe
    }

    /// The mode the backend was opened in.
    pub fn mode(&self) -> MapMode {
        self.mode
    }

    /// The raw codes of the last [`Daq::read_scan`], in `ai_v` order
    /// (the instruction data words still hold them).
    pub fn last_codes(&self, codes: &mut [u32; crate::daq::MAX_AI_CHANNELS]) {
        for d in &self.io {
            for s in d.ai.iter() {
                codes[s.scan_index] = d.rd.word(s.data);
            }
        }
    }

    /// The raw codes of the last [`Daq::write`], in `ao_v` order.
    pub fn last_written_codes(&self, codes: &mut [u32; crate::daq::MAX_AO_CHANNELS]) {
        for d in &self.io {
            for s in d.ao.iter() {
                codes[s.frame_index] = d.wr.word(s.data);
            }
        }
    }

    /// Number of `comedi_do_insnlist` calls one tick makes (reads + writes).
    pub fn syscalls_per_tick(&self) -> usize {
        self.io
            .iter()
            .map(|d| usize::from(!d.rd.is_empty()) + usize::from(!d.wr.is_empty()))
            .sum()
    }

    /// The open devices, in map order (for streaming and board-level tests).
    pub fn device(&self, name: &str) -> Option<&Device> {
        self.io.iter().map(|d| &d.dev).find(|d| d.name == name)
    }

    /// Formats an I/O failure of instruction list `which` of device `d` into
    /// the preallocated error buffer, naming the failing instruction: the
    /// list is replayed one instruction at a time (`comedi_do_insn`) to find
    /// it. Only the first error of the backend's life is allocation-free.
    #[cold]
    fn fail(&mut self, d: usize, write: bool, ret: i32) -> String {
        let lib = self.lib.clone();
        let reason = lib.last_error();
        let dio = &mut self.io[d];
        let list = if write { &mut dio.wr } else { &mut dio.rd };
        let mut culprit = None;
        for i in 0..list.insns.len() {
            // SAFETY: a prebuilt instruction with its own data words.
            let r = unsafe { (lib.comedi_do_insn)(dio.dev.raw(), &mut list.insns[i]) };
            if r < 0 {
                culprit = Some((i, lib.last_error()));
                break;
            }
        }
        let mut buf = std::mem::take(&mut self.err_buf);
        buf.clear();
        let _ = write!(
            buf,
            "comedi_do_insnlist on device `{}` ({}) returned {ret} ({reason})",
            dio.dev.name,
            dio.dev.path.display()
        );
        if let Some((i, why)) = culprit {
            let ins = &list.insns[i];
            let _ = write!(
                buf,
                "; subdevice {} channel {} ({}) fails: {why}",
                ins.subdev,
                ins.chanspec & 0xffff,
                list.labels[i]
            );
        }
        buf
    }
}

/// Opens every device of the map, in map order (`comedi_open`).
pub fn open_devices_pub(
    lib: &Arc<Comedilib>,
    map: &ChannelMap,
) -> Result<Vec<Device>, ComediError> {
    open_devices(lib, map)
}

fn open_devices(lib: &Arc<Comedilib>, map: &ChannelMap) -> Result<Vec<Device>, ComediError> {
    map.file
        .devices
        .iter()
        .map(|d| {
            Device::open(lib, &d.name, &d.path).map_err(|e| match e {
                ComediError::DeviceNodeMissing { device, path, .. } => {
                    ComediError::DeviceNodeMissing {
                        device,
                        path,
                        driver: d.driver.clone(),
                    }
                }
                other => other,
            })
        })
        .collect()
}

/// The safe output frame of a map.
pub fn safe_frame(map: &ChannelMap) -> OutputFrame {
    let mut f = OutputFrame::default();
    for (k, e) in map.file.digital_outputs.iter().enumerate() {
        let line = crate::channel_map::Line {
            bit: k as u32,
            active_high: e.active_high,
        };
        line.drive(&mut f.do_bits, false);
    }
    f
}

/// One analog channel's instruction (a read for an input, a write for an
/// output) and its raw <-> volts conversion; records the channel in `channels`.
fn analog_channel(
    dev: &Device,
    e: &AnalogEntry,
    k: usize,
    kind: ChannelKind,
    channels: &mut Vec<ChannelInfo>,
) -> Result<(Spec, Conversion), ComediError> {
    let (direction, insn) = match kind {
        ChannelKind::AnalogInput => (Direction::ToPhysical, INSN_READ),
        _ => (Direction::FromPhysical, INSN_WRITE),
    };
    let (conv, cal) = dev
        .conversion(e.subdevice, e.channel, e.range, direction)
        .ok_or_else(|| {
            ComediError::Map(format!(
                "device `{}` subdevice {} channel {} has no range {} for {}",
                e.device, e.subdevice, e.channel, e.range, e.signal
            ))
        })?;
    channels.push(ChannelInfo {
        kind,
        signal: e.signal.clone(),
        index: k,
        device: e.device.clone(),
        subdevice: e.subdevice,
        channel: e.channel,
        range: Some(e.range),
        conversion: Some(conv),
        calibration: Some(cal),
        active_high: None,
    });
    let spec = Spec {
        insn,
        n: 1,
        subdev: e.subdevice,
        chanspec: cr_pack(e.channel, e.range, aref_code(e.aref)),
        label: e.signal.clone(),
    };
    Ok((spec, conv))
}

fn build_device(
    dev: Device,
    map: &ChannelMap,
    channels: &mut Vec<ChannelInfo>,
) -> Result<DevIo, ComediError> {
    let name = dev.name.clone();
    let mut rd = Vec::new();
    let mut ai = Vec::new();
    let mut words = 0usize;
    for (k, e) in map.file.analog_inputs.iter().enumerate() {
        if e.device != name {
            continue;
        }
        let (spec, conv) = analog_channel(&dev, e, k, ChannelKind::AnalogInput, channels)?;
        rd.push(spec);
        ai.push(AiSlot {
            scan_index: k,
            data: words,
            conv,
        });
        words += 1;
    }
    let mut di = Vec::new();
    let groups = bits_groups(
        map.file
            .digital_inputs
            .iter()
            .enumerate()
            .filter(|(_, e)| e.device == name)
            .map(|(k, e)| (k as u32, e.subdevice, e.channel)),
    );
    for (sub, base, lines) in groups {
        configure_dio(&dev, sub, lines.iter().map(|l| base + l.0), COMEDI_INPUT)?;
        rd.push(Spec {
            insn: INSN_BITS,
            n: 2,
            subdev: sub,
            chanspec: cr_pack(base, 0, 0),
            label: format!("digital inputs {}", label_lines(&lines, map, false)),
        });
        di.push(BitsSlot {
            data: words,
            mask: 0,
            lines: lines.into_boxed_slice(),
        });
        words += 2;
    }
    let mut wr = Vec::new();
    let mut ao = Vec::new();
    words = 0;
    for (k, e) in map.file.analog_outputs.iter().enumerate() {
        if e.device != name {
            continue;
        }
        let (spec, conv) = analog_channel(&dev, e, k, ChannelKind::AnalogOutput, channels)?;
        wr.push(spec);
        ao.push(AoSlot {
            frame_index: k,
            data: words,
            conv,
            zero_code: conv.to_code(0.0).unwrap_or(0),
        });
        words += 1;
    }
    let mut dout = Vec::new();
    let groups = bits_groups(
        map.file
            .digital_outputs
            .iter()
            .enumerate()
            .filter(|(_, e)| e.device == name)
            .map(|(k, e)| (k as u32, e.subdevice, e.channel)),
    );
    for (sub, base, lines) in groups {
        configure_dio(&dev, sub, lines.iter().map(|l| base + l.0), COMEDI_OUTPUT)?;
        let mask = lines.iter().fold(0u32, |m, l| m | 1 << l.0);
        wr.push(Spec {
            insn: INSN_BITS,
            n: 2,
            subdev: sub,
            chanspec: cr_pack(base, 0, 0),
            label: format!("digital outputs {}", label_lines(&lines, map, true)),
        });
        dout.push(BitsSlot {
            data: words,
            mask,
            lines: lines.into_boxed_slice(),
        });
        words += 2;
    }
    for (k, e) in map.file.digital_inputs.iter().enumerate() {
        if e.device == name {
            channels.push(digital_info(
                ChannelKind::DigitalInput,
                e.signal.name(),
                k,
                e.device.clone(),
                e.subdevice,
                e.channel,
                e.active_high,
            ));
        }
    }
    for (k, e) in map.file.digital_outputs.iter().enumerate() {
        if e.device == name {
            channels.push(digital_info(
                ChannelKind::DigitalOutput,
                e.signal.name(),
                k,
                e.device.clone(),
                e.subdevice,
                e.channel,
                e.active_high,
            ));
        }
    }
    Ok(DevIo {
        dev,
        rd: InsnList::build(rd),
        wr: InsnList::build(wr),
        ai: ai.into_boxed_slice(),
        di: di.into_boxed_slice(),
        ao: ao.into_boxed_slice(),
        dout: dout.into_boxed_slice(),
    })
}

fn digital_info(
    kind: ChannelKind,
    signal: &str,
    k: usize,
    device: String,
    subdevice: u32,
    channel: u32,
    active_high: bool,
) -> ChannelInfo {
    ChannelInfo {
        kind,
        signal: signal.to_string(),
        index: k,
        device,
        subdevice,
        channel,
        range: None,
        conversion: None,
        calibration: None,
        active_high: Some(active_high),
    }
}

fn label_lines(lines: &[(u32, u32)], map: &ChannelMap, out: bool) -> String {
    lines
        .iter()
        .map(|&(_, bit)| {
            if out {
                map.file.digital_outputs[bit as usize].signal.name()
            } else {
                map.file.digital_inputs[bit as usize].signal.name()
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Groups digital lines by (subdevice, 32-line word): one `INSN_BITS` each.
/// Lines are (map bit, subdevice, channel); the result holds (line in word, map bit).
/// (subdevice, base channel, [(line in word, map bit)]).
type BitsGroup = (u32, u32, Vec<(u32, u32)>);

fn bits_groups(lines: impl Iterator<Item = (u32, u32, u32)>) -> Vec<BitsGroup> {
    let mut groups: Vec<BitsGroup> = Vec::new();
    for (bit, sub, chan) in lines {
        let base = chan & !31;
        match groups.iter_mut().find(|g| g.0 == sub && g.1 == base) {
            Some(g) => g.2.push((chan - base, bit)),
            None => groups.push((sub, base, vec![(chan - base, bit)])),
        }
    }
    groups
}

/// `comedi_dio_config` each line of a DIO subdevice (fixed DI/DO subdevices need none).
fn configure_dio(
    dev: &Device,
    sub: u32,
    chans: impl Iterator<Item = u32>,
    dir: u32,
) -> Result<(), ComediError> {
    let lib = dev.lib();
    // SAFETY: valid handle and subdevice (validated).
    let kind = unsafe { (lib.comedi_get_subdevice_type)(dev.raw(), sub) };
    if kind != COMEDI_SUBD_DIO {
        return Ok(());
    }
    for c in chans {
        // SAFETY: as above.
        if unsafe { (lib.comedi_dio_config)(dev.raw(), sub, c, dir) } < 0 {
            return Err(ComediError::Io {
                what: format!(
                    "comedi_dio_config(channel {c}, {})",
                    if dir == COMEDI_OUTPUT {
                        "output"
                    } else {
                        "input"
                    }
                ),
                device: dev.name.clone(),
                subdevice: sub,
                reason: lib.last_error().to_string(),
            });
        }
    }
    Ok(())
}

impl Daq for ComediDaq {
    /// One `comedi_do_insnlist` per device with inputs; codes become volts
    /// by [`Conversion::to_volts`] (`comedi_to_phys` or the soft calibration).
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError> {
        let mut di = 0u32;
        for d in 0..self.io.len() {
            let dio = &mut self.io[d];
            if dio.rd.is_empty() {
                continue;
            }
            for b in dio.di.iter() {
                dio.rd.set(b.data, 0);
                dio.rd.set(b.data + 1, 0);
            }
            // SAFETY: the list and its data were built at open and outlive the call.
            let ret = unsafe { (self.lib.comedi_do_insnlist)(dio.dev.raw(), &mut dio.rd.list) };
            if ret != dio.rd.list.n_insns as i32 {
                let msg = self.fail(d, false, ret);
                return Err(DaqError::Read(msg));
            }
            let dio = &self.io[d];
            for s in dio.ai.iter() {
                scan.ai_v[s.scan_index] = s.conv.to_volts(dio.rd.word(s.data));
            }
            for b in dio.di.iter() {
                let bits = dio.rd.word(b.data + 1);
                for &(line, bit) in b.lines.iter() {
                    di |= (bits >> line & 1) << bit;
                }
            }
        }
        scan.di = di;
        Ok(())
    }

    /// One `comedi_do_insnlist` per device with outputs; volts become codes
    /// by [`Conversion::to_code`] (`comedi_from_phys`: clipped to the range).
    /// A non-finite volt value is written as 0 V and reported as an error
    /// naming device, subdevice, channel, signal and value.
    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError> {
        let mut bad: Option<(usize, usize, f64)> = None;
        for d in 0..self.io.len() {
            let dio = &mut self.io[d];
            if dio.wr.is_empty() {
                continue;
            }
            for (i, s) in dio.ao.iter().enumerate() {
                let v = out.ao_v[s.frame_index];
                let code = match s.conv.to_code(v) {
                    Some(c) => c,
                    None => {
                        bad.get_or_insert((d, i, v));
                        s.zero_code
                    }
                };
                dio.wr.set(s.data, code);
            }
            for b in dio.dout.iter() {
                let mut bits = 0u32;
                for &(line, bit) in b.lines.iter() {
                    bits |= (out.do_bits >> bit & 1) << line;
                }
                dio.wr.set(b.data, b.mask);
                dio.wr.set(b.data + 1, bits);
            }
            // SAFETY: as in read_scan.
            let ret = unsafe { (self.lib.comedi_do_insnlist)(dio.dev.raw(), &mut dio.wr.list) };
            if ret != dio.wr.list.n_insns as i32 {
                let msg = self.fail(d, true, ret);
                return Err(DaqError::Write(msg));
            }
        }
        if let Some((d, i, v)) = bad {
            let dio = &self.io[d];
            let s = &dio.ao[i];
            let ins = &dio.wr.insns[i];
            let mut buf = std::mem::take(&mut self.err_buf);
            buf.clear();
            let _ = write!(
                buf,
                "{} on device `{}` subdevice {} channel {} was commanded {v} V, which is not a number: wrote 0 V",
                dio.wr.labels[i],
                dio.dev.name,
                ins.subdev,
                ins.chanspec & 0xffff
            );
            let _ = s;
            return Err(DaqError::Write(buf));
        }
        Ok(())
    }
}

impl Drop for ComediDaq {
    /// Leaves the bogie safe: 0 V out, amplifiers disabled, heartbeat stopped.
    fn drop(&mut self) {
        let safe = self.safe;
        let _ = self.write(&safe);
    }
}

/// The device nodes a map names that do not exist, with their device names.
pub fn missing_device_nodes(map: &ChannelMap) -> Vec<(String, PathBuf)> {
    map.file
        .devices
        .iter()
        .filter(|d| !d.path.exists())
        .map(|d| (d.name.clone(), d.path.clone()))
        .collect()
}
