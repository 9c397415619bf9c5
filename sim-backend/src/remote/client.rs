//! `RemoteDaq`: the daemon's side of the virtual DAQ, a [`Daq`] over the
//! server's socket. `read_scan` returns the newest scan the server has
//! published (the socket's queue drained without blocking), as a
//! software-timed ADC returns the present inputs: the loop keeps its own
//! deadlines and never waits for the server's phase. A scan older than
//! `stale_after` is not returned: the call waits for a newer one until then
//! and fails with [`DaqError::Timeout`] (the loop's `daq_error` interlock).
//! `write` sends the frame, waiting up to `stale_after` for room in the
//! server's queue (about 10 messages: `net.unix.max_dgram_qlen`); a server
//! that does not take it by then is a [`DaqError::Write`]. No allocation after [`RemoteDaq::connect`].

use std::path::Path;
use std::time::{Duration, Instant};

use maglev_drivers::{Daq, DaqError, InputScan, OutputFrame};

use super::seqpacket::{Received, SeqPacket};
use super::wire::{Frame, Hello, Message, Scan, Welcome, MAX_MESSAGE_BYTES};

/// How the client waits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RemoteOptions {
    /// For the server's welcome.
    pub connect_timeout: Duration,
    /// The oldest scan `read_scan` returns (by its arrival on this side).
    pub stale_after: Duration,
}

impl Default for RemoteOptions {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(2),
            // 250 control periods: a loaded machine's scheduling hiccup
            // (the server's status lines count its lateness) passes, a
            // stopped or dead server is a DAQ error.
            stale_after: Duration::from_millis(25),
        }
    }
}

/// The client end of the virtual DAQ.
pub struct RemoteDaq {
    socket: SeqPacket,
    welcome: Welcome,
    options: RemoteOptions,
    latest: Option<Scan>,
    latest_at: Instant,
    frames_sent: u64,
    buf: [u8; MAX_MESSAGE_BYTES],
}

impl RemoteDaq {
    /// Connects to the `maglev-sim serve` listening on `path` and says
    /// hello; the error is one sentence naming the socket (refusals quote
    /// the server).
    pub fn connect(path: &Path, hello: Hello, options: RemoteOptions) -> Result<Self, String> {
        let at = |e: &dyn std::fmt::Display| {
            format!(
                "the simulated bench on {} (maglev-sim serve): {e}",
                path.display()
            )
        };
        let socket = SeqPacket::connect(path).map_err(|e| at(&e))?;
        let mut buf = [0u8; MAX_MESSAGE_BYTES];
        let n = Message::Hello(hello).encode(&mut buf);
        socket.send(&buf[..n]).map_err(|e| at(&e))?;
        let deadline = Instant::now() + options.connect_timeout;
        loop {
            let now = Instant::now();
            if now >= deadline || !socket.wait_readable(deadline - now).map_err(|e| at(&e))? {
                return Err(at(&format_args!(
                    "no welcome within {:.1} s",
                    options.connect_timeout.as_secs_f64()
                )));
            }
            match socket.try_recv(&mut buf).map_err(|e| at(&e))? {
                Received::Empty => continue,
                Received::Closed => return Err(at(&"the server closed the connection")),
                Received::Message(n) => {
                    let bytes = &buf[..n.min(MAX_MESSAGE_BYTES)];
                    return match Message::decode(bytes).map_err(|e| at(&e))? {
                        Message::Welcome(welcome) => {
                            let now = Instant::now();
                            Ok(Self {
                                socket,
                                welcome,
                                options,
                                latest: None,
                                latest_at: now,
                                frames_sent: 0,
                                buf,
                            })
                        }
                        Message::Refused(r) => Err(at(&format_args!("refused: {}", r.text()))),
                        other => Err(at(&format_args!(
                            "answered the hello with {other:?} instead of a welcome"
                        ))),
                    };
                }
            }
        }
    }

    /// The bench's state when it accepted this client.
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    /// The newest scan received, with the plant time and sequence number.
    pub fn latest(&self) -> Option<&Scan> {
        self.latest.as_ref()
    }

    /// Reads every queued message, keeping the newest scan.
    fn drain(&mut self) -> Result<(), DaqError> {
        loop {
            match self
                .socket
                .try_recv(&mut self.buf)
                .map_err(|e| DaqError::Read(format!("the simulator's socket: {e}")))?
            {
                Received::Empty => return Ok(()),
                Received::Closed => {
                    return Err(DaqError::Closed(
                        "the simulator (maglev-sim serve) closed the connection".into(),
                    ))
                }
                Received::Message(n) => {
                    let bytes = &self.buf[..n.min(MAX_MESSAGE_BYTES)];
                    match Message::decode(bytes) {
                        Ok(Message::Scan(scan)) => {
                            self.latest = Some(scan);
                            self.latest_at = Instant::now();
                        }
                        Ok(_) => {
                            return Err(DaqError::Read(
                                "the simulator sent a message that is not a scan".into(),
                            ))
                        }
                        Err(e) => {
                            return Err(DaqError::Read(format!("the simulator's message: {e}")))
                        }
                    }
                }
            }
        }
    }
}

impl Drop for RemoteDaq {
    /// Leaves cleanly. Closing a Unix socket with unread messages in its
    /// queue (the server's scans, one a period) resets the connection, and
    /// the server may then lose the output frames still queued for it: the
    /// last ones of a landed run, which lower the enable line, so the
    /// amplifiers' watchdog would trip on the stopped heartbeat. So the
    /// outputs are ended first (the server reads them, then the end), and
    /// the scans read until the server closes its side (or 0.1 s passed).
    fn drop(&mut self) {
        if self.socket.shutdown_write().is_err() {
            return;
        }
        let end = Instant::now() + Duration::from_millis(100);
        loop {
            match self.socket.try_recv(&mut self.buf) {
                Ok(Received::Message(_)) => {}
                Ok(Received::Empty) => {
                    let now = Instant::now();
                    if now >= end || !matches!(self.socket.wait_readable(end - now), Ok(true)) {
                        return;
                    }
                }
                _ => return,
            }
        }
    }
}

impl Daq for RemoteDaq {
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError> {
        loop {
            self.drain()?;
            let now = Instant::now();
            if let Some(s) = &self.latest {
                if now.duration_since(self.latest_at) <= self.options.stale_after {
                    *scan = s.scan;
                    return Ok(());
                }
            }
            // Before the first scan, `latest_at` is the connection's time.
            let deadline = self.latest_at + self.options.stale_after;
            let timeout = || DaqError::Timeout {
                timeout_us: self.options.stale_after.as_micros() as u64,
            };
            if now >= deadline {
                return Err(timeout());
            }
            let ready = self
                .socket
                .wait_readable(deadline - now)
                .map_err(|e| DaqError::Read(format!("the simulator's socket: {e}")))?;
            if !ready {
                return Err(timeout());
            }
        }
    }

    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError> {
        let n = Message::Frame(Frame {
            seq: self.frames_sent,
            frame: *out,
        })
        .encode(&mut self.buf);
        let mut sent = self.socket.send(&self.buf[..n]);
        if let Ok(false) = sent {
            // The server's queue holds ~10 messages (net.unix.max_dgram_qlen):
            // a server running late is waited for, as long as a scan may be stale.
            if let Ok(true) = self.socket.wait_writable(self.options.stale_after) {
                sent = self.socket.send(&self.buf[..n]);
            }
        }
        match sent {
            Ok(true) => {
                self.frames_sent += 1;
                Ok(())
            }
            Ok(false) => Err(DaqError::Write(
                "the simulator takes no outputs: its queue is full (is it stopped?)".into(),
            )),
            Err(e) => Err(DaqError::Closed(format!(
                "the simulator (maglev-sim serve) is gone: {e}"
            ))),
        }
    }
}
