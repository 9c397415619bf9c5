//! Hardware-timed acquisition: a streaming `comedi_command` on an analog
//! input subdevice, its scans read with `read(2)` from the device file.
//!
//! The board's scan clock (`scan_begin_src = TRIG_TIMER`) samples every
//! channel of the list each period and the kernel queues the scans; a loop
//! that blocks in [`AiStream::read_scan`] is paced by the hardware clock, and
//! `CMDF_WAKE_EOS` wakes it at the end of every scan rather than every
//! buffer chunk. Cost: one `read(2)` per scan (plus one for each partial
//! return), against one `comedi_do_insnlist` whose time grows with the
//! channel count; the samples of one scan are a few microseconds apart (the
//! convert clock) instead of one instruction's round trip apart.

use super::board::{aref_code, Device};
use super::error::ComediError;
use super::ffi::*;
use crate::channel_map::Aref;

/// A running streaming acquisition (cancelled on drop with `comedi_cancel`).
pub struct AiStream<'d> {
    dev: &'d Device,
    subdevice: u32,
    _chanlist: Box<[u32]>,
    /// The command as the driver accepted it (after `comedi_command_test`).
    pub cmd: comedi_cmd,
    bytes_per_sample: usize,
    buf: Box<[u8]>,
    n_chan: usize,
}

impl<'d> AiStream<'d> {
    /// Starts a command on `subdevice` of `dev` that scans `chans`
    /// (channel, range, aref) every `scan_period_ns`, for `scans` scans or
    /// until dropped. Built with `comedi_get_cmd_generic_timed`, checked
    /// with `comedi_command_test` (twice, as comedilib's demos do: the
    /// driver may adjust arguments the first time) and started with
    /// `comedi_command`.
    pub fn start(
        dev: &'d Device,
        subdevice: u32,
        chans: &[(u32, u32, Aref)],
        scan_period_ns: u32,
        scans: Option<u32>,
    ) -> Result<Self, ComediError> {
        let lib = dev.lib();
        let io_err = |what: &str| ComediError::Io {
            what: what.to_string(),
            device: dev.name.clone(),
            subdevice,
            reason: lib.last_error().to_string(),
        };
        let mut chanlist: Box<[u32]> = chans
            .iter()
            .map(|&(c, r, a)| cr_pack(c, r, aref_code(a)))
            .collect();
        let n = chanlist.len() as u32;
        let stop = |cmd: &mut comedi_cmd| match scans {
            Some(k) => {
                cmd.stop_src = TRIG_COUNT;
                cmd.stop_arg = k;
            }
            None => {
                cmd.stop_src = TRIG_NONE;
                cmd.stop_arg = 0;
            }
        };
        // First choice: the scan clock itself (scan_begin TRIG_TIMER at the
        // period, conversions as fast as the board allows), so every scan
        // starts on a tick of the hardware clock.
        let mut cmd = comedi_cmd {
            subdev: subdevice,
            flags: CMDF_WAKE_EOS,
            start_src: TRIG_NOW,
            start_arg: 0,
            scan_begin_src: TRIG_TIMER,
            scan_begin_arg: scan_period_ns,
            convert_src: TRIG_TIMER,
            convert_arg: 0,
            scan_end_src: TRIG_COUNT,
            scan_end_arg: n,
            chanlist: chanlist.as_mut_ptr(),
            chanlist_len: n,
            ..comedi_cmd::default()
        };
        stop(&mut cmd);
        // SAFETY: cmd points at chanlist, which lives in self.
        let mut t = unsafe {
            (lib.comedi_command_test)(dev.raw(), &mut cmd);
            (lib.comedi_command_test)(dev.raw(), &mut cmd)
        };
        if t != 0 || cmd.scan_begin_arg != scan_period_ns {
            // Else whatever comedilib's generic timed command finds.
            cmd = comedi_cmd::default();
            // SAFETY: valid handle; cmd is a plain struct the call fills in.
            let ret = unsafe {
                (lib.comedi_get_cmd_generic_timed)(
                    dev.raw(),
                    subdevice,
                    &mut cmd,
                    n,
                    scan_period_ns,
                )
            };
            if ret < 0 {
                return Err(io_err("comedi_get_cmd_generic_timed"));
            }
            cmd.chanlist = chanlist.as_mut_ptr();
            cmd.chanlist_len = n;
            cmd.scan_end_arg = n;
            cmd.flags |= CMDF_WAKE_EOS;
            stop(&mut cmd);
            // SAFETY: as above.
            t = unsafe {
                (lib.comedi_command_test)(dev.raw(), &mut cmd);
                (lib.comedi_command_test)(dev.raw(), &mut cmd)
            };
        }
        if t != 0 {
            return Err(ComediError::Io {
                what: format!("comedi_command_test (returned {t})"),
                device: dev.name.clone(),
                subdevice,
                reason: lib.last_error().to_string(),
            });
        }
        // SAFETY: as above.
        if unsafe { (lib.comedi_command)(dev.raw(), &mut cmd) } < 0 {
            return Err(io_err("comedi_command"));
        }
        // SAFETY: valid handle.
        let flags = unsafe { (lib.comedi_get_subdevice_flags)(dev.raw(), subdevice) };
        let bytes_per_sample = if flags & SDF_LSAMPL != 0 { 4 } else { 2 };
        Ok(Self {
            dev,
            subdevice,
            n_chan: chanlist.len(),
            _chanlist: chanlist,
            cmd,
            bytes_per_sample,
            buf: vec![0u8; chans.len() * bytes_per_sample].into_boxed_slice(),
        })
    }

    /// The scan period the driver accepted, in ns (`scan_begin_arg` of a
    /// scan clock, or `convert_arg` times the channels when scans follow
    /// each other back to back on the convert clock).
    pub fn scan_period_ns(&self) -> u32 {
        if self.cmd.scan_begin_src == TRIG_TIMER {
            self.cmd.scan_begin_arg
        } else if self.cmd.convert_src == TRIG_TIMER {
            self.cmd.convert_arg.saturating_mul(self.cmd.chanlist_len)
        } else {
            0
        }
    }

    /// Blocks until the next whole scan is in, and stores its codes in
    /// `codes[..n_channels]`. Returns `false` once the acquisition has ended
    /// (after `scans` scans). No allocation.
    pub fn read_scan(&mut self, codes: &mut [u32]) -> Result<bool, ComediError> {
        let fd = self.dev.fileno();
        let want = self.buf.len();
        let mut got = 0usize;
        while got < want {
            // SAFETY: reads into the owned buffer within its length.
            let n = unsafe { libc::read(fd, self.buf.as_mut_ptr().add(got).cast(), want - got) };
            if n < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                return Err(ComediError::Io {
                    what: "read(2) of the command's buffer".into(),
                    device: self.dev.name.clone(),
                    subdevice: self.subdevice,
                    reason: e.to_string(),
                });
            }
            if n == 0 {
                return Ok(false);
            }
            got += n as usize;
        }
        for (i, c) in codes.iter_mut().take(self.n_chan).enumerate() {
            let o = i * self.bytes_per_sample;
            *c = if self.bytes_per_sample == 4 {
                u32::from_ne_bytes([
                    self.buf[o],
                    self.buf[o + 1],
                    self.buf[o + 2],
                    self.buf[o + 3],
                ])
            } else {
                u16::from_ne_bytes([self.buf[o], self.buf[o + 1]]) as u32
            };
        }
        Ok(true)
    }
}

impl Drop for AiStream<'_> {
    fn drop(&mut self) {
        // SAFETY: valid handle; cancelling an ended command is harmless.
        unsafe { (self.dev.lib().comedi_cancel)(self.dev.raw(), self.subdevice) };
    }
}
