//! What leaves the real-time loop: one fixed-size [`Sample`] per tick and a
//! few fixed-size [`Event`]s, both `Copy` so the rings never allocate; and
//! the CDR encoding of a sample with its ros2msg schema, which Foxglove and
//! the official MCAP readers decode.

use maglev_drivers::{MAX_AI_CHANNELS, MAX_AO_CHANNELS};

use crate::interlock::{Fault, Reaction};
use crate::procedure::StageKind;

pub const MAGNETS: usize = 6;
pub const LATERALS: usize = 2;

/// One tick of the loop, everything the logger and the API need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Tick number since the loop started (0-based).
    pub tick: u64,
    /// Scheduled time of the tick since the loop started (s): virtual time in
    /// lockstep, the absolute deadline in paced runs.
    pub time_s: f64,
    pub stage: StageKind,
    /// Time since the stage was entered (s).
    pub stage_time_s: f64,
    /// Raw analog inputs in channel-map order (V).
    pub ai_v: [f64; MAX_AI_CHANNELS],
    /// Raw digital inputs (bit k = the map's k-th input line).
    pub di: u32,
    /// Analog outputs written (V), channel-map order.
    pub ao_v: [f64; MAX_AO_CHANNELS],
    /// Digital outputs written.
    pub do_bits: u32,
    pub gap_m: [f64; MAGNETS],
    pub lateral_m: [f64; LATERALS],
    pub flux_density_t: [f64; MAGNETS],
    pub accel_m_s2: [f64; MAGNETS],
    pub current_a: [f64; MAGNETS],
    pub magnet_valid: [bool; MAGNETS],
    pub lateral_valid: [bool; LATERALS],
    /// Heave (m), roll (rad), pitch (rad), twist (modal), lateral (m), yaw (rad).
    pub modes: [f64; 6],
    /// Their filtered rates (per s).
    pub mode_rates: [f64; 6],
    pub setpoint_gap_m: [f64; MAGNETS],
    pub setpoint_lateral_m: f64,
    pub setpoint_yaw_rad: f64,
    pub current_command_a: [f64; MAGNETS],
    pub amplifier_enable: bool,
    pub heartbeat: bool,
    /// The interlocks' reaction in force (latched).
    pub reaction: Reaction,
    /// The first fault that tripped (latched), `Fault::None` if none.
    pub first_fault: Fault,
    /// Bit `Fault as u32` set for every fault active this tick.
    pub active_faults: u32,
    /// How late the tick woke after its deadline (ns); 0 in lockstep.
    pub wake_latency_ns: u64,
    /// Duration of `Daq::read_scan` (ns), timed by the loop.
    pub read_ns: u64,
    /// Everything between read and write: convert, estimate, procedure,
    /// control, interlocks, amplifier model (ns).
    pub compute_ns: u64,
    /// Duration of `Daq::write` (ns).
    pub write_ns: u64,
    /// Cumulative counts.
    pub overruns: u64,
    pub dropped_samples: u64,
    pub dropped_events: u64,
}

impl Default for Sample {
    fn default() -> Self {
        Self {
            tick: 0,
            time_s: 0.0,
            stage: StageKind::Preflight,
            stage_time_s: 0.0,
            ai_v: [0.0; MAX_AI_CHANNELS],
            di: 0,
            ao_v: [0.0; MAX_AO_CHANNELS],
            do_bits: 0,
            gap_m: [0.0; MAGNETS],
            lateral_m: [0.0; LATERALS],
            flux_density_t: [0.0; MAGNETS],
            accel_m_s2: [0.0; MAGNETS],
            current_a: [0.0; MAGNETS],
            magnet_valid: [false; MAGNETS],
            lateral_valid: [false; LATERALS],
            modes: [0.0; 6],
            mode_rates: [0.0; 6],
            setpoint_gap_m: [0.0; MAGNETS],
            setpoint_lateral_m: 0.0,
            setpoint_yaw_rad: 0.0,
            current_command_a: [0.0; MAGNETS],
            amplifier_enable: false,
            heartbeat: false,
            reaction: Reaction::None,
            first_fault: Fault::None,
            active_faults: 0,
            wake_latency_ns: 0,
            read_ns: 0,
            compute_ns: 0,
            write_ns: 0,
            overruns: 0,
            dropped_samples: 0,
            dropped_events: 0,
        }
    }
}

/// Why a stage failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailReason {
    /// Its exit conditions did not hold before its timeout.
    Timeout,
    /// A condition that must hold throughout the stage broke.
    ConditionBroken,
    /// The interlocks asked for a landing or safe-off.
    Interlock,
    /// The operator aborted.
    Abort,
}

impl FailReason {
    pub fn name(self) -> &'static str {
        match self {
            Self::Timeout => "timeout",
            Self::ConditionBroken => "condition_broken",
            Self::Interlock => "interlock",
            Self::Abort => "abort",
        }
    }
}

/// The condition a stage checks, named in its events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Condition {
    None,
    GapsAtRest,
    HallNearZero,
    LateralNearZero,
    AmplifierFaultClear,
    EStopReleased,
    SensorsValid,
    CurrentsNearZero,
    GapsSettled,
    GapErrorWithinLimit,
    GapsLanded,
    /// The operator acknowledged the interlocks with every condition clear.
    Acknowledged,
}

impl Condition {
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::GapsAtRest => "gaps_at_rest",
            Self::HallNearZero => "hall_near_zero",
            Self::LateralNearZero => "lateral_near_zero",
            Self::AmplifierFaultClear => "amplifier_fault_clear",
            Self::EStopReleased => "estop_released",
            Self::SensorsValid => "sensors_valid",
            Self::CurrentsNearZero => "currents_near_zero",
            Self::GapsSettled => "gaps_settled",
            Self::GapErrorWithinLimit => "gap_error_within_limit",
            Self::GapsLanded => "gaps_landed",
            Self::Acknowledged => "acknowledged",
        }
    }
}

/// Something that happened in the loop, at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    pub tick: u64,
    pub kind: EventKind,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EventKind {
    StageEntered {
        stage: StageKind,
        /// Entered as a controlled landing (after a failure, trip or abort).
        controlled_landing: bool,
    },
    StageCompleted {
        stage: StageKind,
    },
    StageFailed {
        stage: StageKind,
        reason: FailReason,
        /// The condition that did not hold (for timeouts and broken conditions).
        condition: Condition,
        /// The magnet it was about (1-based), 0 for none.
        magnet: u8,
        /// The offending value (SI) and its limit.
        value: f64,
        limit: f64,
    },
    /// A fault became active.
    Fault {
        fault: Fault,
        reaction: Reaction,
        magnet: u8,
        value: f64,
    },
    /// The reaction in force rose.
    Reaction {
        reaction: Reaction,
    },
    AbortRequested,
    /// The hold's test input started.
    TestInputStarted,
    /// A magnet was lost (its coil, its amplifier or its gap reading) and
    /// the controller reconfigured for the landing on the others:
    /// `magnet` (1-based), `driven` the magnets it still drives (bit i =
    /// magnet i + 1), and whether its flux inner loop is still on.
    MagnetLost {
        magnet: u8,
        driven: u8,
        flux_loop: bool,
    },
    /// The loop finished; `succeeded` as the run's outcome, `at_rest`
    /// whether the bogie was at rest on its skids (`rt::RestWatch`).
    Finished {
        succeeded: bool,
        at_rest: bool,
    },
}

impl EventKind {
    pub fn name(&self) -> &'static str {
        match self {
            Self::StageEntered { .. } => "stage_entered",
            Self::StageCompleted { .. } => "stage_completed",
            Self::StageFailed { .. } => "stage_failed",
            Self::Fault { .. } => "fault",
            Self::Reaction { .. } => "reaction",
            Self::AbortRequested => "abort_requested",
            Self::TestInputStarted => "test_input_started",
            Self::MagnetLost { .. } => "magnet_lost",
            Self::Finished { .. } => "finished",
        }
    }

    /// Whether the event belongs on the stage channel (the others go to events).
    pub fn is_stage_change(&self) -> bool {
        matches!(
            self,
            Self::StageEntered { .. } | Self::StageCompleted { .. } | Self::StageFailed { .. }
        )
    }
}

/// The ros2msg definition of [`Sample`] as encoded by [`encode_cdr`].
pub const SAMPLE_SCHEMA_NAME: &str = "maglevd_msgs/msg/Sample";
pub const SAMPLE_SCHEMA: &str = "\
# One tick of maglevd's real-time loop (SI units unless the name says otherwise).
uint64 tick
float64 time_s
# 0 preflight, 1 arm, 2 lift, 3 hold, 4 land, 5 disarm, 6 done
uint8 stage
float64 stage_time_s
# raw analog inputs in channel-map order (V) and digital input bits
float64[32] ai_v
uint32 di
float64[8] ao_v
uint32 do_bits
float64[6] gap_m
float64[2] lateral_m
float64[6] flux_density_t
float64[6] accel_m_s2
float64[6] current_a
bool[6] magnet_valid
bool[2] lateral_valid
# heave m, roll rad, pitch rad, twist (modal), lateral m, yaw rad
float64[6] modes
float64[6] mode_rates
float64[6] setpoint_gap_m
float64 setpoint_lateral_m
float64 setpoint_yaw_rad
float64[6] current_command_a
bool amplifier_enable
bool heartbeat
# 0 none, 1 warn, 2 land, 3 safe_off
uint8 reaction
uint8 first_fault
uint32 active_faults
uint64 wake_latency_ns
uint64 read_ns
uint64 compute_ns
uint64 write_ns
uint64 overruns
uint64 dropped_samples
uint64 dropped_events
";

/// A little-endian CDR (XCDR1, as ROS 2 uses) writer: the 4-byte
/// encapsulation header `00 01 00 00`, then each primitive aligned to its
/// size relative to the end of the header. Fixed-size arrays carry no length.
pub struct Cdr<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> Cdr<'a> {
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - 4;
        let pad = (n - offset % n) % n;
        let len = self.buf.len();
        self.buf.resize(len + pad, 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }

    pub fn bools(&mut self, v: &[bool]) {
        for x in v {
            self.bool(*x);
        }
    }
}

/// Encodes `s` as CDR per [`SAMPLE_SCHEMA`] into `buf` (cleared first).
pub fn encode_cdr(s: &Sample, buf: &mut Vec<u8>) {
    let mut c = Cdr::new(buf);
    c.u64(s.tick);
    c.f64(s.time_s);
    c.u8(s.stage as u8);
    c.f64(s.stage_time_s);
    c.f64s(&s.ai_v);
    c.u32(s.di);
    c.f64s(&s.ao_v);
    c.u32(s.do_bits);
    c.f64s(&s.gap_m);
    c.f64s(&s.lateral_m);
    c.f64s(&s.flux_density_t);
    c.f64s(&s.accel_m_s2);
    c.f64s(&s.current_a);
    c.bools(&s.magnet_valid);
    c.bools(&s.lateral_valid);
    c.f64s(&s.modes);
    c.f64s(&s.mode_rates);
    c.f64s(&s.setpoint_gap_m);
    c.f64(s.setpoint_lateral_m);
    c.f64(s.setpoint_yaw_rad);
    c.f64s(&s.current_command_a);
    c.bool(s.amplifier_enable);
    c.bool(s.heartbeat);
    c.u8(s.reaction as u8);
    c.u8(s.first_fault as u8);
    c.u32(s.active_faults);
    c.u64(s.wake_latency_ns);
    c.u64(s.read_ns);
    c.u64(s.compute_ns);
    c.u64(s.write_ns);
    c.u64(s.overruns);
    c.u64(s.dropped_samples);
    c.u64(s.dropped_events);
}

/// A reader of the CDR written by [`encode_cdr`], for tests and replay.
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(data: &'a [u8]) -> Option<Self> {
        (data.len() >= 4 && data[..4] == [0, 1, 0, 0]).then_some(Self { data, pos: 4 })
    }

    fn align(&mut self, n: usize) {
        let offset = self.pos - 4;
        self.pos += (n - offset % n) % n;
    }

    fn take<const N: usize>(&mut self) -> [u8; N] {
        let b: [u8; N] = self.data[self.pos..self.pos + N].try_into().expect("bytes");
        self.pos += N;
        b
    }

    pub fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }

    pub fn u32(&mut self) -> u32 {
        self.align(4);
        u32::from_le_bytes(self.take())
    }

    pub fn u64(&mut self) -> u64 {
        self.align(8);
        u64::from_le_bytes(self.take())
    }

    pub fn f64(&mut self) -> f64 {
        self.align(8);
        f64::from_le_bytes(self.take())
    }

    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
}

fn stage_of(v: u8) -> Result<StageKind, String> {
    StageKind::STAGES
        .iter()
        .copied()
        .chain([StageKind::Done])
        .find(|s| *s as u8 == v)
        .ok_or_else(|| format!("stage byte {v} names no stage (0..=6)"))
}

fn reaction_of(v: u8) -> Result<Reaction, String> {
    [
        Reaction::None,
        Reaction::Warn,
        Reaction::Land,
        Reaction::SafeOff,
    ]
    .into_iter()
    .find(|r| *r as u8 == v)
    .ok_or_else(|| format!("reaction byte {v} names no reaction (0..=3)"))
}

fn fill(r: &mut CdrReader, out: &mut [f64]) {
    for x in out {
        *x = r.f64();
    }
}

fn fill_bools(r: &mut CdrReader, out: &mut [bool]) {
    for x in out {
        *x = r.u8() != 0;
    }
}

/// The length of every encoded sample (bytes): the encoding is fixed-size.
pub fn encoded_len() -> usize {
    static LEN: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *LEN.get_or_init(|| {
        let mut buf = Vec::new();
        encode_cdr(&Sample::default(), &mut buf);
        buf.len()
    })
}

/// Decodes one `/maglevd/sample` message (every field, in the order of
/// [`encode_cdr`] and [`SAMPLE_SCHEMA`]). The length is checked first, so a
/// short or foreign message is an error naming what is wrong, never a panic.
pub fn decode_cdr(data: &[u8]) -> Result<Sample, String> {
    let expected_len = encoded_len();
    if data.len() != expected_len {
        return Err(format!(
            "a sample is {expected_len} bytes of CDR, this message has {}",
            data.len()
        ));
    }
    let mut r = CdrReader::new(data).ok_or("not little-endian CDR (header 00 01 00 00)")?;
    let mut s = Sample {
        tick: r.u64(),
        time_s: r.f64(),
        stage: stage_of(r.u8())?,
        stage_time_s: r.f64(),
        ..Sample::default()
    };
    fill(&mut r, &mut s.ai_v);
    s.di = r.u32();
    fill(&mut r, &mut s.ao_v);
    s.do_bits = r.u32();
    fill(&mut r, &mut s.gap_m);
    fill(&mut r, &mut s.lateral_m);
    fill(&mut r, &mut s.flux_density_t);
    fill(&mut r, &mut s.accel_m_s2);
    fill(&mut r, &mut s.current_a);
    fill_bools(&mut r, &mut s.magnet_valid);
    fill_bools(&mut r, &mut s.lateral_valid);
    fill(&mut r, &mut s.modes);
    fill(&mut r, &mut s.mode_rates);
    fill(&mut r, &mut s.setpoint_gap_m);
    s.setpoint_lateral_m = r.f64();
    s.setpoint_yaw_rad = r.f64();
    fill(&mut r, &mut s.current_command_a);
    s.amplifier_enable = r.u8() != 0;
    s.heartbeat = r.u8() != 0;
    s.reaction = reaction_of(r.u8())?;
    s.first_fault = Fault::from_u8(r.u8());
    s.active_faults = r.u32();
    s.wake_latency_ns = r.u64();
    s.read_ns = r.u64();
    s.compute_ns = r.u64();
    s.write_ns = r.u64();
    s.overruns = r.u64();
    s.dropped_samples = r.u64();
    s.dropped_events = r.u64();
    match r.remaining() {
        0 => Ok(s),
        n => Err(format!("{n} bytes left over after a whole sample")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_with_every_field_set_round_trips() {
        let mut s = Sample {
            tick: 123_456,
            time_s: 12.3456,
            stage: StageKind::Hold,
            stage_time_s: 1.5,
            di: 0b1011,
            do_bits: 0b110,
            amplifier_enable: true,
            heartbeat: true,
            reaction: Reaction::Land,
            first_fault: Fault::SoftwareEStop,
            active_faults: Fault::SoftwareEStop.bit() | Fault::Overrun.bit(),
            setpoint_lateral_m: 1e-4,
            setpoint_yaw_rad: -2e-4,
            wake_latency_ns: 11,
            read_ns: 12,
            compute_ns: 13,
            write_ns: 14,
            overruns: 15,
            dropped_samples: 16,
            dropped_events: 17,
            ..Sample::default()
        };
        for (k, x) in s.ai_v.iter_mut().enumerate() {
            *x = k as f64 * 0.25 - 3.0;
        }
        for (k, x) in s.ao_v.iter_mut().enumerate() {
            *x = -(k as f64) * 0.5;
        }
        for k in 0..6 {
            s.gap_m[k] = 0.010 + k as f64 * 1e-4;
            s.flux_density_t[k] = 0.5 + k as f64 * 0.01;
            s.accel_m_s2[k] = k as f64 * 0.1;
            s.current_a[k] = 20.0 + k as f64;
            s.modes[k] = k as f64 * 1e-3;
            s.mode_rates[k] = -(k as f64) * 1e-3;
            s.setpoint_gap_m[k] = 0.0101 + k as f64 * 1e-5;
            s.current_command_a[k] = 21.0 + k as f64;
            s.magnet_valid[k] = k != 3;
        }
        s.lateral_m = [1e-4, -2e-4];
        s.lateral_valid = [true, false];
        let mut buf = Vec::new();
        encode_cdr(&s, &mut buf);
        assert_eq!(decode_cdr(&buf), Ok(s));
    }

    #[test]
    fn a_short_or_foreign_message_is_an_error_naming_the_length() {
        let mut buf = Vec::new();
        encode_cdr(&Sample::default(), &mut buf);
        let n = encoded_len();
        let e = decode_cdr(&buf[..n - 8]).unwrap_err();
        assert!(
            e.contains(&format!("{n} bytes")) && e.contains(&format!("{}", n - 8)),
            "{e}"
        );
        buf[0] = 1;
        assert!(decode_cdr(&buf).unwrap_err().contains("CDR"));
        buf[0] = 0;
        buf[4 + 16] = 9; // the stage byte
        assert!(decode_cdr(&buf).unwrap_err().contains("stage byte 9"));
    }
}
