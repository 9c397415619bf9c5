//! The loop's per-tick work without the plant: read (a replayed scan),
//! convert, estimate, procedure, control, interlocks, amplifier model,
//! write, publish. The scans of a real lockstep run of
//! six-centralized-flux (the costliest controller) are recorded through
//! the simulated bogie first, then replayed through the same loop, so the
//! procedure takes the same path with no plant in the timing.
//!
//! Goal: p99.9 < 20 us per tick.

use maglev_drivers::{Daq, DaqError, InputScan, OutputFrame};
use maglevd::rt;
use maglevd::RunOptions;

struct Recording<D: Daq> {
    inner: D,
    scans: Vec<InputScan>,
}

impl<D: Daq> Daq for Recording<D> {
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError> {
        self.inner.read_scan(scan)?;
        self.scans.push(*scan);
        Ok(())
    }
    fn write(&mut self, out: &OutputFrame) -> Result<(), DaqError> {
        self.inner.write(out)
    }
}

struct Replay {
    scans: Vec<InputScan>,
    next: usize,
}

impl Daq for Replay {
    fn read_scan(&mut self, scan: &mut InputScan) -> Result<(), DaqError> {
        *scan = self.scans[self.next.min(self.scans.len() - 1)];
        self.next += 1;
        Ok(())
    }
    fn write(&mut self, _out: &OutputFrame) -> Result<(), DaqError> {
        Ok(())
    }
}

fn main() {
    let opts = RunOptions::new("six-centralized-flux");
    let prepared = maglevd::prepare(&opts).expect("procedure");
    let (sim, setup) = maglevd::run::build(&opts, &prepared).expect("build");
    let mut rec = Recording {
        inner: sim,
        scans: Vec::with_capacity(100_000),
    };
    let first = rt::run_loop_unlogged(&mut rec, setup);
    assert!(first.succeeded, "the recorded run must succeed");
    let (_, setup) = maglevd::run::build(&opts, &prepared).expect("build");
    let mut replay = Replay {
        scans: rec.scans,
        next: 0,
    };
    let r = rt::run_loop_unlogged(&mut replay, setup);
    let us = |ns: u64| ns as f64 * 1e-3;
    let p999 = us(r.tick.quantile(0.999));
    println!(
        "loop tick without the plant (six-centralized-flux, {} ticks, replayed scans): p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us, max {:.2} us   (goal: p99.9 < 20 us) {}",
        r.ticks,
        us(r.tick.quantile(0.5)),
        us(r.tick.quantile(0.99)),
        p999,
        us(r.tick.max()),
        if p999 < 20.0 { "MET" } else { "NOT MET" }
    );
    println!(
        "  of which compute (convert..publish): p50 {:.2} us, p99 {:.2} us, p99.9 {:.2} us; the replayed read p99 {:.2} us",
        us(r.compute.quantile(0.5)),
        us(r.compute.quantile(0.99)),
        us(r.compute.quantile(0.999)),
        us(r.read.quantile(0.99)),
    );
}
