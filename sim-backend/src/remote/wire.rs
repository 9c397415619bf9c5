//! The virtual DAQ's wire format: fixed-size little-endian messages, one
//! per `SOCK_SEQPACKET` record, encoded into and decoded from stack buffers
//! (no allocation on either side, so the daemon's loop may call them).
//!
//! Every message starts with an 8-byte header: the magic `MGSM`, the
//! protocol version (u16) and the kind (u16). The client opens with
//! [`Hello`]; the server answers [`Welcome`] or [`Refused`] (then closes);
//! then the server sends a [`Scan`] every control period and the client a
//! [`Frame`] whenever it writes its outputs.

use maglev_drivers::{InputScan, OutputFrame, MAX_AI_CHANNELS, MAX_AO_CHANNELS};

/// The first four bytes of every message.
pub const MAGIC: [u8; 4] = *b"MGSM";
/// The protocol version this build speaks; a peer with another is refused.
pub const VERSION: u16 = 1;
/// The largest message: a buffer this long receives any of them.
pub const MAX_MESSAGE_BYTES: usize = 512;
/// The longest refusal text carried (bytes of UTF-8).
pub const REFUSAL_TEXT_BYTES: usize = 240;

const HEADER_BYTES: usize = 8;
const HELLO_BYTES: usize = HEADER_BYTES + 8 + 8 + 64;
const WELCOME_BYTES: usize = HEADER_BYTES + 8 + 8 + 8;
const REFUSED_BYTES: usize = HEADER_BYTES + REFUSAL_TEXT_BYTES;
const SCAN_BYTES: usize = HEADER_BYTES + 8 + 8 + 8 * MAX_AI_CHANNELS + 8;
const FRAME_BYTES: usize = HEADER_BYTES + 8 + 8 * MAX_AO_CHANNELS + 8;

/// The client's opening: what it expects of the bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hello {
    /// The client's control period (ns); the server's must be the same.
    pub period_ns: u64,
    /// Whether the client's controller expects the staggered magnet layout (Sec. 4.7.1).
    pub staggered: bool,
    /// SHA-256 of the client's channel map file (64 lowercase hex digits):
    /// both ends must read the channels in the same order.
    pub channel_map_sha256_hex: [u8; 64],
}

impl Hello {
    /// A hello; `channel_map_sha256_hex` as `maglev_calibration::sha256_hex` writes it.
    pub fn new(period_ns: u64, staggered: bool, channel_map_sha256_hex: &str) -> Self {
        let mut digest = [b'0'; 64];
        for (d, s) in digest.iter_mut().zip(channel_map_sha256_hex.bytes()) {
            *d = s;
        }
        Self {
            period_ns,
            staggered,
            channel_map_sha256_hex: digest,
        }
    }

    /// The channel map's digest as text.
    pub fn channel_map_sha256(&self) -> &str {
        std::str::from_utf8(&self.channel_map_sha256_hex).unwrap_or("(not hex)")
    }
}

/// The server's acceptance, with the bench's state at the connection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Welcome {
    pub period_ns: u64,
    /// The plant's time when the client was accepted (s).
    pub plant_time_s: f64,
    /// Heartbeat-watchdog trips since the server started.
    pub watchdog_trips: u32,
    /// The amplifiers are held off by a tripped watchdog now (until the
    /// client drops and raises the enable line).
    pub watchdog_latched: bool,
}

/// The server's refusal; the connection closes after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refused {
    text: [u8; REFUSAL_TEXT_BYTES],
    len: usize,
}

impl Refused {
    /// A refusal saying `why` (cut at a character boundary to fit).
    pub fn new(why: &str) -> Self {
        let mut len = why.len().min(REFUSAL_TEXT_BYTES);
        while !why.is_char_boundary(len) {
            len -= 1;
        }
        let mut text = [0u8; REFUSAL_TEXT_BYTES];
        text[..len].copy_from_slice(&why.as_bytes()[..len]);
        Self { text, len }
    }

    pub fn text(&self) -> &str {
        std::str::from_utf8(&self.text[..self.len]).unwrap_or("(a refusal that is not UTF-8)")
    }
}

/// One scan of the bench's inputs, published every control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scan {
    /// Counts the server's published scans from 0.
    pub seq: u64,
    /// The plant's time at the scan (s).
    pub plant_time_s: f64,
    pub scan: InputScan,
}

/// One write of the client's outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Counts the client's writes from 0.
    pub seq: u64,
    pub frame: OutputFrame,
}

/// Every message of the protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    Hello(Hello),
    Welcome(Welcome),
    Refused(Refused),
    Scan(Scan),
    Frame(Frame),
}

/// A message that is not one this build can read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("a {got}-byte message is shorter than the 8-byte header")]
    TooShort { got: usize },
    #[error("the message does not start with the magic `MGSM` (not the maglev-sim virtual DAQ?)")]
    BadMagic,
    #[error("protocol version {got}, this build speaks {VERSION}")]
    Version { got: u16 },
    #[error("unknown message kind {kind}")]
    UnknownKind { kind: u16 },
    #[error("a {kind} message of {got} bytes, expected {want}")]
    WrongLength {
        kind: &'static str,
        got: usize,
        want: usize,
    },
}

const KIND_HELLO: u16 = 1;
const KIND_WELCOME: u16 = 2;
const KIND_REFUSED: u16 = 3;
const KIND_SCAN: u16 = 4;
const KIND_FRAME: u16 = 5;

struct Put<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Put<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }
}

struct Take<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Take<'_> {
    fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        a
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.array())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.array())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.array())
    }
}

impl Message {
    fn kind(&self) -> (u16, usize) {
        match self {
            Self::Hello(_) => (KIND_HELLO, HELLO_BYTES),
            Self::Welcome(_) => (KIND_WELCOME, WELCOME_BYTES),
            Self::Refused(_) => (KIND_REFUSED, REFUSED_BYTES),
            Self::Scan(_) => (KIND_SCAN, SCAN_BYTES),
            Self::Frame(_) => (KIND_FRAME, FRAME_BYTES),
        }
    }

    /// Writes the message into `buf`; returns its length.
    pub fn encode(&self, buf: &mut [u8; MAX_MESSAGE_BYTES]) -> usize {
        let (kind, len) = self.kind();
        let mut p = Put {
            buf: &mut buf[..],
            at: 0,
        };
        p.bytes(&MAGIC);
        p.u16(VERSION);
        p.u16(kind);
        match self {
            Self::Hello(h) => {
                p.u64(h.period_ns);
                p.u32(h.staggered as u32);
                p.u32(0);
                p.bytes(&h.channel_map_sha256_hex);
            }
            Self::Welcome(w) => {
                p.u64(w.period_ns);
                p.f64(w.plant_time_s);
                p.u32(w.watchdog_trips);
                p.u32(w.watchdog_latched as u32);
            }
            Self::Refused(r) => p.bytes(&r.text),
            Self::Scan(s) => {
                p.u64(s.seq);
                p.f64(s.plant_time_s);
                for v in s.scan.ai_v {
                    p.f64(v);
                }
                p.u32(s.scan.di);
                p.u32(0);
            }
            Self::Frame(f) => {
                p.u64(f.seq);
                for v in f.frame.ao_v {
                    p.f64(v);
                }
                p.u32(f.frame.do_bits);
                p.u32(0);
            }
        }
        debug_assert_eq!(p.at, len);
        len
    }

    /// Reads one message (exactly its length, nothing after it).
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        if bytes.len() < HEADER_BYTES {
            return Err(WireError::TooShort { got: bytes.len() });
        }
        if bytes[..4] != MAGIC {
            return Err(WireError::BadMagic);
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if version != VERSION {
            return Err(WireError::Version { got: version });
        }
        let kind = u16::from_le_bytes([bytes[6], bytes[7]]);
        let (name, want) = match kind {
            KIND_HELLO => ("hello", HELLO_BYTES),
            KIND_WELCOME => ("welcome", WELCOME_BYTES),
            KIND_REFUSED => ("refused", REFUSED_BYTES),
            KIND_SCAN => ("scan", SCAN_BYTES),
            KIND_FRAME => ("frame", FRAME_BYTES),
            kind => return Err(WireError::UnknownKind { kind }),
        };
        if bytes.len() != want {
            return Err(WireError::WrongLength {
                kind: name,
                got: bytes.len(),
                want,
            });
        }
        let mut t = Take {
            buf: bytes,
            at: HEADER_BYTES,
        };
        Ok(match kind {
            KIND_HELLO => {
                let period_ns = t.u64();
                let staggered = t.u32() != 0;
                let _ = t.u32();
                Self::Hello(Hello {
                    period_ns,
                    staggered,
                    channel_map_sha256_hex: t.array(),
                })
            }
            KIND_WELCOME => Self::Welcome(Welcome {
                period_ns: t.u64(),
                plant_time_s: t.f64(),
                watchdog_trips: t.u32(),
                watchdog_latched: t.u32() != 0,
            }),
            KIND_REFUSED => {
                let text: [u8; REFUSAL_TEXT_BYTES] = t.array();
                let len = text.iter().position(|&b| b == 0).unwrap_or(text.len());
                Self::Refused(Refused { text, len })
            }
            KIND_SCAN => {
                let seq = t.u64();
                let plant_time_s = t.f64();
                let mut scan = InputScan::default();
                for v in scan.ai_v.iter_mut() {
                    *v = t.f64();
                }
                scan.di = t.u32();
                Self::Scan(Scan {
                    seq,
                    plant_time_s,
                    scan,
                })
            }
            _ => {
                let seq = t.u64();
                let mut frame = OutputFrame::default();
                for v in frame.ao_v.iter_mut() {
                    *v = t.f64();
                }
                frame.do_bits = t.u32();
                Self::Frame(Frame { seq, frame })
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(m: Message) {
        let mut buf = [0u8; MAX_MESSAGE_BYTES];
        let n = m.encode(&mut buf);
        assert_eq!(Message::decode(&buf[..n]), Ok(m));
        // One byte short or long is refused, never misread.
        assert!(matches!(
            Message::decode(&buf[..n - 1]),
            Err(WireError::WrongLength { .. })
        ));
        assert!(matches!(
            Message::decode(&buf[..n + 1]),
            Err(WireError::WrongLength { .. })
        ));
    }

    #[test]
    fn every_message_survives_the_wire_and_a_wrong_length_is_refused() {
        let digest = maglev_calibration::sha256_hex(b"map");
        let hello = Hello::new(100_000, true, &digest);
        assert_eq!(hello.channel_map_sha256(), digest);
        round_trip(Message::Hello(hello));
        round_trip(Message::Welcome(Welcome {
            period_ns: 100_000,
            plant_time_s: 12.5,
            watchdog_trips: 2,
            watchdog_latched: true,
        }));
        round_trip(Message::Refused(Refused::new(
            "busy: pid 42 holds the bench",
        )));
        let mut scan = InputScan::default();
        for (k, v) in scan.ai_v.iter_mut().enumerate() {
            *v = k as f64 * 0.3125 - 5.0;
        }
        scan.di = 0b101;
        round_trip(Message::Scan(Scan {
            seq: u64::MAX - 1,
            plant_time_s: 3.2,
            scan,
        }));
        let mut frame = OutputFrame::default();
        frame.ao_v[5] = -9.75;
        frame.do_bits = 0b11;
        round_trip(Message::Frame(Frame { seq: 9, frame }));
    }

    #[test]
    fn a_foreign_or_newer_peer_is_named_not_misread() {
        let mut buf = [0u8; MAX_MESSAGE_BYTES];
        let n = Message::Frame(Frame {
            seq: 0,
            frame: OutputFrame::default(),
        })
        .encode(&mut buf);
        let mut bad = buf;
        bad[0] = b'X';
        assert_eq!(Message::decode(&bad[..n]), Err(WireError::BadMagic));
        let mut newer = buf;
        newer[4] = 2;
        assert_eq!(
            Message::decode(&newer[..n]),
            Err(WireError::Version { got: 2 })
        );
        let mut odd = buf;
        odd[6] = 99;
        assert_eq!(
            Message::decode(&odd[..n]),
            Err(WireError::UnknownKind { kind: 99 })
        );
        assert_eq!(
            Message::decode(&buf[..3]),
            Err(WireError::TooShort { got: 3 })
        );
    }

    #[test]
    fn a_long_refusal_is_cut_at_a_character_boundary() {
        let why = "é".repeat(200);
        let r = Refused::new(&why);
        assert!(r.text().len() <= REFUSAL_TEXT_BYTES);
        assert!(r.text().chars().all(|c| c == 'é'));
        assert_eq!(r.text().len(), REFUSAL_TEXT_BYTES);
    }
}
