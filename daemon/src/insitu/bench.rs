//! The shared runner of the in-situ procedures: the bogie at rest on its
//! skids behind the [`Daq`] trait, driven one scan at a time at the control
//! rate. Each tick reads a scan, refuses to go on when the e-stop or the
//! amplifier fault line is asserted, and writes the commands with the enable
//! line and the heartbeat toggled as the real-time loop does (so the
//! amplifiers' watchdog keeps them enabled). Not a real-time loop: it
//! allocates, and it paces itself with `std::thread::sleep` when the backend
//! does not keep time itself. Dropping it writes zero commands with the
//! amplifiers disabled, also when a procedure fails or panics.

use std::time::{Duration, Instant};

use maglev_drivers::{Daq, DaqError, InputScan, OutputFrame, SensorModels, SignalIndex};

use crate::sample::MAGNETS;

/// How the runner keeps the control rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// The backend advances one period per scan (the simulated bogie in lockstep).
    Lockstep,
    /// The runner sleeps to each scan's wall-clock deadline (the lab's boards).
    WallClock,
}

/// Why a procedure stopped before its end.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BenchError {
    #[error("the e-stop is pressed: stopped with the amplifiers disabled")]
    EStop,
    #[error("the amplifier fault line is raised: stopped with the amplifiers disabled")]
    AmplifierFault,
    #[error("{0}")]
    Daq(#[from] DaqError),
}

/// One channel's volts over a window: mean and scatter.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VoltStats {
    pub mean_v: f64,
    pub std_v: f64,
    /// The largest |reading - mean| in the window.
    pub max_dev_v: f64,
    pub count: usize,
}

impl VoltStats {
    pub fn of(values: &[f64]) -> Self {
        let n = values.len().max(1) as f64;
        let mean_v = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean_v).powi(2)).sum::<f64>() / n;
        let max_dev_v = values
            .iter()
            .map(|v| (v - mean_v).abs())
            .fold(0.0, f64::max);
        Self {
            mean_v,
            std_v: var.sqrt(),
            max_dev_v,
            count: values.len(),
        }
    }
}

/// The bogie at rest, one scan per control period.
pub struct RestBench<D: Daq> {
    daq: D,
    index: SignalIndex,
    /// The models that turn commanded amperes into volts (and readings into SI).
    pub models: SensorModels,
    pub period_s: f64,
    pace: Pace,
    heartbeat: bool,
    scan: InputScan,
    next_deadline: Option<Instant>,
}

impl<D: Daq> RestBench<D> {
    pub fn new(
        daq: D,
        index: SignalIndex,
        models: SensorModels,
        period_s: f64,
        pace: Pace,
    ) -> Self {
        Self {
            daq,
            index,
            models,
            period_s,
            pace,
            heartbeat: false,
            scan: InputScan::default(),
            next_deadline: None,
        }
    }

    pub fn index(&self) -> &SignalIndex {
        &self.index
    }

    /// Scans in `duration_s` at the control rate (at least one).
    pub fn scans_in(&self, duration_s: f64) -> usize {
        ((duration_s / self.period_s).round() as usize).max(1)
    }

    /// One tick: reads a scan (refused when the e-stop or the amplifier
    /// fault is asserted), then writes `current_a` with the enable line at
    /// `enable` and the heartbeat toggled. Returns the scan read.
    pub fn tick(
        &mut self,
        current_a: &[f64; MAGNETS],
        enable: bool,
    ) -> Result<&InputScan, BenchError> {
        if self.pace == Pace::WallClock {
            let now = Instant::now();
            let due = *self.next_deadline.get_or_insert(now);
            if due > now {
                std::thread::sleep(due - now);
            }
            self.next_deadline = Some(due + Duration::from_secs_f64(self.period_s));
        }
        if let Err(e) = self.daq.read_scan(&mut self.scan) {
            self.safe_off();
            return Err(e.into());
        }
        if self.index.estop.is_asserted(self.scan.di) {
            self.safe_off();
            return Err(BenchError::EStop);
        }
        if self.index.amplifier_fault.is_asserted(self.scan.di) {
            self.safe_off();
            return Err(BenchError::AmplifierFault);
        }
        let mut out = OutputFrame::default();
        for (i, c) in current_a.iter().enumerate() {
            out.ao_v[self.index.current_command[i]] = if enable {
                self.models.current_command[i].to_volts(*c)
            } else {
                0.0
            };
        }
        self.index.amplifier_enable.drive(&mut out.do_bits, enable);
        self.heartbeat = !self.heartbeat;
        self.index.heartbeat.drive(&mut out.do_bits, self.heartbeat);
        if let Err(e) = self.daq.write(&out) {
            self.safe_off();
            return Err(e.into());
        }
        Ok(&self.scan)
    }

    /// `scans` ticks at fixed outputs, handing each scan to `each`.
    pub fn hold(
        &mut self,
        current_a: &[f64; MAGNETS],
        enable: bool,
        scans: usize,
        mut each: impl FnMut(&InputScan),
    ) -> Result<(), BenchError> {
        for _ in 0..scans {
            let scan = self.tick(current_a, enable)?;
            each(scan);
        }
        Ok(())
    }

    /// The volts of the analog inputs `channels` (scan indices) over `scans` ticks.
    pub fn window(
        &mut self,
        current_a: &[f64; MAGNETS],
        enable: bool,
        scans: usize,
        channels: &[usize],
    ) -> Result<Vec<VoltStats>, BenchError> {
        let mut values = vec![Vec::with_capacity(scans); channels.len()];
        self.hold(current_a, enable, scans, |scan| {
            for (v, &c) in values.iter_mut().zip(channels) {
                v.push(scan.ai_v[c]);
            }
        })?;
        Ok(values.iter().map(|v| VoltStats::of(v)).collect())
    }

    /// Moves magnet `magnet`'s (0-based) command from `from_a` to `to_a` at
    /// `rate_a_per_s`, the others at zero, the amplifiers enabled.
    pub fn ramp(
        &mut self,
        magnet: usize,
        from_a: f64,
        to_a: f64,
        rate_a_per_s: f64,
    ) -> Result<(), BenchError> {
        let steps = ((to_a - from_a).abs() / (rate_a_per_s * self.period_s)).ceil() as usize;
        let mut cmd = [0.0; MAGNETS];
        for k in 1..=steps {
            cmd[magnet] = from_a + (to_a - from_a) * k as f64 / steps as f64;
            self.tick(&cmd, true)?;
        }
        Ok(())
    }

    /// Zero commands, amplifiers disabled, heartbeat still: the safe frame.
    fn safe_off(&mut self) {
        let mut out = OutputFrame::default();
        self.index.amplifier_enable.drive(&mut out.do_bits, false);
        let _ = self.daq.write(&out);
    }
}

impl<D: Daq> Drop for RestBench<D> {
    fn drop(&mut self) {
        self.safe_off();
    }
}
