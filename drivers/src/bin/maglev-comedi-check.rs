//! maglev-comedi-check: the comedi backend's own checks, outside the daemon.
//!
//! ```text
//! maglev-comedi-check hw-check [--bench] [--ticks N] [--period-us P] MAP
//!     what `maglevd hw-check` prints: boards, subdevices, ranges, mapped
//!     channels with their readings, the tick I/O round trip; exit 1 unless it passes.
//! maglev-comedi-check vm-selftest [--ticks N] MAP
//!     the VM acceptance test against comedi_test boards (drivers/vm/):
//!     discovery, AO -> AI loopback of every AO channel, a streamed AI
//!     sawtooth, N ticks with a loopback check each tick; ends with a
//!     `MAGLEV-COMEDI PASS` or `MAGLEV-COMEDI FAIL` line.
//! ```
//!
//! Arguments by clap; exit codes as every binary's (README.md): 0 passed,
//! 1 a check failed, 2 an argument or the map refused.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use maglev_calibration::cli::{finite, outcome, refused};
use maglev_calibration::BogieParams;
use maglev_drivers::channel_map::lab_channel_map_path;
use maglev_drivers::comedi::{
    ffi, hw_check, measure_round_trip, AiStream, ComediDaq, ComediError, Comedilib, Device,
    HwCheckOptions, LinearRange, OpenOptions, RoundTrip,
};
use maglev_drivers::{ChannelMap, Daq, InputScan, MapMode, SensorModels, MAGNETS};

const BOGIE: &str = include_str!("../../../calibration/bogie/odu-bogie.toml");
const LAB_MAP: &str = include_str!("../../../calibration/channels/lab-ni-pcimio.toml");

#[derive(Parser)]
#[command(
    name = "maglev-comedi-check",
    about = "The comedi backend's own checks, outside the daemon"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// What `maglevd hw-check` prints; exit 1 unless it passes.
    HwCheck {
        #[command(flatten)]
        args: Args,
    },
    /// The VM acceptance test against comedi_test boards (drivers/vm/).
    VmSelftest {
        #[command(flatten)]
        args: Args,
    },
}

#[derive(clap::Args)]
struct Args {
    /// A bench map (no bogie lines needed).
    #[arg(long)]
    bench: bool,
    /// Ticks of I/O to time.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u32).range(1..=100_000_000))]
    ticks: u32,
    /// The control period (us).
    #[arg(long, default_value_t = 100.0, value_parser = period_us)]
    period_us: f64,
    /// The channel map (default: the lab's).
    map: Option<PathBuf>,
}

/// A control period in microseconds: finite, 10 us to 1 s.
fn period_us(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if (10.0..=1e6).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} us is not a control period: 10 to 1000000 us"))
    }
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Cmd::HwCheck { args } => run_hw_check(&args),
        Cmd::VmSelftest { args } => vm_selftest(&args),
    }
}

fn load_map(path: &Path, mode: MapMode) -> Result<ChannelMap, String> {
    ChannelMap::load_with(path, mode)
        .map(|l| l.value)
        .map_err(|e| e.to_string())
}

fn run_hw_check(a: &Args) -> ExitCode {
    let mode = if a.bench {
        MapMode::Bench
    } else {
        MapMode::Bogie
    };
    let path = a.map.clone().unwrap_or_else(lab_channel_map_path);
    let map = match load_map(&path, mode) {
        Ok(m) => m,
        Err(e) => return refused("maglev-comedi-check", e),
    };
    let opts = HwCheckOptions {
        mode,
        ticks: a.ticks as usize,
        period_s: a.period_us * 1e-6,
        ..HwCheckOptions::default()
    };
    match hw_check(&map, opts) {
        Ok(r) => {
            println!("{r}");
            outcome(r.passed())
        }
        Err(e) => refused("maglev-comedi-check", e),
    }
}

struct Checks {
    failures: usize,
}

impl Checks {
    fn check(&mut self, ok: bool, what: impl std::fmt::Display) {
        if ok {
            println!("ok: {what}");
        } else {
            self.failures += 1;
            println!("FAIL: {what}");
        }
    }
}

fn vm_selftest(a: &Args) -> ExitCode {
    let t_start = Instant::now();
    let mut c = Checks { failures: 0 };
    let result = selftest(a, &mut c);
    if let Err(e) = &result {
        c.check(false, format!("aborted: {e}"));
    }
    let secs = t_start.elapsed().as_secs_f64();
    match (c.failures, result) {
        (0, Ok(rt)) => {
            println!(
                "MAGLEV-COMEDI PASS: {} ticks, round trip p50 {:.1} us p99 {:.1} us max {:.1} us, {:.1} s",
                rt.ticks, rt.p50_us, rt.p99_us, rt.max_us, secs
            );
            ExitCode::SUCCESS
        }
        (n, _) => {
            println!("MAGLEV-COMEDI FAIL: {n} check(s) failed, {secs:.1} s");
            ExitCode::FAILURE
        }
    }
}

fn selftest(a: &Args, c: &mut Checks) -> Result<RoundTrip, String> {
    let path = a
        .map
        .clone()
        .ok_or("vm-selftest needs the comedi_test map")?;
    let lib = Comedilib::shared().map_err(|e| e.to_string())?;
    println!("libcomedi: {}", lib.path().display());

    // 1. The map loads only in bench mode; a bogie open refuses it.
    c.check(
        load_map(&path, MapMode::Bogie).is_err(),
        "the comedi_test map (no digital lines) is refused for a real bogie",
    );
    let map = load_map(&path, MapMode::Bench)?;
    match ComediDaq::open(&map, OpenOptions::default()) {
        Err(e @ ComediError::SafetyLinesMissing { .. }) => {
            c.check(true, format!("bogie-mode open refused: {e}"))
        }
        Err(e) => c.check(false, format!("bogie-mode open failed otherwise: {e}")),
        Ok(_) => c.check(
            false,
            "bogie-mode open of a map without safety lines was accepted",
        ),
    }
    // The lab's map against comedi_test boards: a clear driver mismatch.
    {
        let lab = ChannelMap::from_toml_str(LAB_MAP, Path::new("lab-ni-pcimio.toml"))
            .map_err(|e| e.to_string())?;
        match ComediDaq::open(&lab, OpenOptions::default()) {
            Err(
                e @ (ComediError::DriverMismatch { .. } | ComediError::DeviceNodeMissing { .. }),
            ) => c.check(true, format!("the lab map is refused on comedi_test: {e}")),
            Err(e) => c.check(false, format!("the lab map failed otherwise: {e}")),
            Ok(_) => c.check(false, "the lab map was accepted on comedi_test boards"),
        }
    }

    // 2. Discovery: hw-check in bench mode.
    let t = Instant::now();
    let report = hw_check(
        &map,
        HwCheckOptions {
            mode: MapMode::Bench,
            ticks: 1000,
            ..HwCheckOptions::default()
        },
    )
    .map_err(|e| e.to_string())?;
    println!("{report}");
    println!("(the hw-check's preflight verdict above is informative here: the VM runs under software emulation)");
    c.check(
        report.problems.is_empty() && report.boards.len() == 4,
        format!(
            "board discovery: {} boards, {} problems, {:.2} s",
            report.boards.len(),
            report.problems.len(),
            t.elapsed().as_secs_f64()
        ),
    );

    // 3. Every AO channel of every board, written and read back through the AI loopback.
    for d in &map.file.devices {
        let dev = Device::open(&lib, &d.name, &d.path).map_err(|e| e.to_string())?;
        loopback_board(&dev, c)?;
    }

    // 4. A streamed AI command returns the sawtooth (ch 0) and square wave (ch 1).
    {
        let d = &map.file.devices[0];
        let dev = Device::open(&lib, &d.name, &d.path).map_err(|e| e.to_string())?;
        stream_sawtooth(&dev, c)?;
        stream_pacing(&dev, c)?;
    }

    // 5. The tick: N ticks with a loopback check each tick.
    tick_loop(&map, a.ticks as usize, c)
}

fn insn(dev: &Device, kind: u32, sub: u32, chan: u32, data: &mut u32) -> i32 {
    let mut i = ffi::comedi_insn {
        insn: kind,
        n: 1,
        data,
        subdev: sub,
        chanspec: ffi::cr_pack(chan, 0, ffi::AREF_GROUND),
        unused: [0; 3],
    };
    // SAFETY: a single instruction with one data word.
    unsafe { (dev.lib().comedi_do_insn)(dev.raw(), &mut i) }
}

fn loopback_board(dev: &Device, c: &mut Checks) -> Result<(), String> {
    let info = dev.info();
    let ai = info
        .subdevices
        .iter()
        .position(|s| s.kind == maglev_drivers::comedi::SubdeviceKind::AnalogInput)
        .ok_or("no AI subdevice")? as u32;
    let ao = info
        .subdevices
        .iter()
        .position(|s| s.kind == maglev_drivers::comedi::SubdeviceKind::AnalogOutput)
        .ok_or("no AO subdevice")? as u32;
    let n = info.subdevices[ao as usize].n_channels;
    let ao_range = dev.ranges(ao, 0)[0];
    let ai_range = dev.ranges(ai, 0)[0];
    let aor = LinearRange {
        min: ao_range.min,
        max: ao_range.max,
        maxdata: dev.maxdata(ao, 0),
    };
    let air = LinearRange {
        min: ai_range.min,
        max: ai_range.max,
        maxdata: dev.maxdata(ai, 0),
    };
    let mut worst = 0i64;
    let mut count = 0;
    for ch in 0..n {
        for v in [-9.5, -2.345, 0.0, 1.0, 7.77] {
            let mut w = aor
                .from_phys(v)
                .ok_or_else(|| format!("device `{}`: {v} V is outside the AO range", dev.name))?;
            let mut r = 0u32;
            if insn(dev, ffi::INSN_WRITE, ao, ch, &mut w) != 1
                || insn(dev, ffi::INSN_READ, ai, ch, &mut r) != 1
            {
                c.check(
                    false,
                    format!(
                        "device `{}` channel {ch}: insn failed: {}",
                        dev.name,
                        dev.lib().last_error()
                    ),
                );
                return Ok(());
            }
            let back = air.to_phys(r);
            let code_err = (r as i64 - w as i64).abs();
            worst = worst.max(code_err);
            count += 1;
            if code_err > 1 {
                c.check(false, format!("device `{}` AO {ch} wrote {v} V (code {w}), AI {ch} read code {r} ({back:.5} V)", dev.name));
            }
        }
    }
    c.check(worst <= 1, format!("device `{}`: {count} AO writes on {n} channels read back through the AI loopback within {worst} code(s)", dev.name));
    // Leave the outputs at 0 V.
    for ch in 0..n {
        if let Some(mut w) = aor.from_phys(0.0) {
            insn(dev, ffi::INSN_WRITE, ao, ch, &mut w);
        }
    }
    Ok(())
}

fn stream_sawtooth(dev: &Device, c: &mut Checks) -> Result<(), String> {
    use maglev_drivers::channel_map::Aref;
    let scans = 1000u32;
    let t0 = Instant::now();
    let mut s = AiStream::start(
        dev,
        0,
        &[(0, 0, Aref::Ground), (1, 0, Aref::Ground)],
        1_000_000,
        Some(scans),
    )
    .map_err(|e| e.to_string())?;
    let range = LinearRange {
        min: -10.0,
        max: 10.0,
        maxdata: dev.maxdata(0, 0),
    };
    let mut codes = [0u32; 2];
    let mut saw = Vec::with_capacity(scans as usize);
    let mut sq = Vec::with_capacity(scans as usize);
    while s.read_scan(&mut codes).map_err(|e| e.to_string())? {
        saw.push(range.to_phys(codes[0]));
        sq.push(range.to_phys(codes[1]));
        if saw.len() > scans as usize + 10 {
            break;
        }
    }
    let el = t0.elapsed().as_secs_f64();
    let (mn, mx) = saw
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let (qmn, qmx) = sq
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    // A sawtooth rises between its resets: nearly every step is up, a few drop by ~2 V.
    let ups = saw.windows(2).filter(|w| w[1] >= w[0]).count();
    let drops = saw.windows(2).filter(|w| w[0] - w[1] > 1.0).count();
    println!(
        "AI stream: {} scans in {el:.3} s (scan period {} ns); ch0 [{mn:.4}, {mx:.4}] V, {ups} rising steps, {drops} resets; ch1 [{qmn:.4}, {qmx:.4}] V",
        saw.len(),
        s.scan_period_ns()
    );
    c.check(
        saw.len() == scans as usize,
        format!(
            "streamed AI command returned {} of {scans} scans",
            saw.len()
        ),
    );
    c.check(
        (1.5..2.1).contains(&(mx - mn)) && ups as f64 >= 0.95 * (saw.len() as f64 - 1.0) - drops as f64 && drops >= 1,
        format!("ch0 is the sawtooth: peak-to-peak {:.4} V (1 V amplitude), {drops} resets over 1 s at a 1 s period", mx - mn),
    );
    c.check(
        (1.9..2.1).contains(&(qmx - qmn)),
        format!("ch1 is the square wave: peak-to-peak {:.4} V", qmx - qmn),
    );
    c.check(
        (0.8..3.0).contains(&el),
        format!("1000 scans at 1 kHz took {el:.3} s"),
    );
    Ok(())
}

/// A 10 kHz scan clock over all 8 channels, paced by the blocking read.
fn stream_pacing(dev: &Device, c: &mut Checks) -> Result<(), String> {
    use maglev_drivers::channel_map::Aref;
    let scans = 5000u32;
    let chans: Vec<(u32, u32, Aref)> = (0..8).map(|ch| (ch, 0, Aref::Ground)).collect();
    let t0 = Instant::now();
    let mut s = AiStream::start(dev, 0, &chans, 100_000, Some(scans)).map_err(|e| e.to_string())?;
    let mut codes = [0u32; 8];
    let mut n = 0u32;
    let mut arrivals = vec![0u64; scans as usize + 1];
    while s.read_scan(&mut codes).map_err(|e| e.to_string())? {
        if let Some(a) = arrivals.get_mut(n as usize) {
            *a = t0.elapsed().as_nanos() as u64;
        }
        n += 1;
    }
    let el = t0.elapsed().as_secs_f64();
    let gaps: Vec<u64> = arrivals[..n as usize]
        .windows(2)
        .map(|w| w[1] - w[0])
        .collect();
    let max_gap_us = gaps.iter().max().copied().unwrap_or(0) as f64 / 1e3;
    let bursts = gaps.iter().filter(|&&g| g > 1_000_000).count();
    println!(
        "AI stream at a 10 kHz scan clock: {n} scans of 8 channels in {el:.3} s ({:.0} scans/s, scan period {} ns); largest gap between scans {max_gap_us:.0} us, {bursts} gaps over 1 ms (comedi_test fills its buffer from a timer once a jiffy, so the paced reads arrive in bursts; an NI board's scan clock delivers each scan on time)",
        n as f64 / el,
        s.scan_period_ns()
    );
    c.check(
        n == scans && s.scan_period_ns() == 100_000,
        format!(
            "10 kHz streamed acquisition: {n} of {scans} scans, period {} ns",
            s.scan_period_ns()
        ),
    );
    Ok(())
}

fn tick_loop(map: &ChannelMap, ticks: usize, c: &mut Checks) -> Result<RoundTrip, String> {
    let params = BogieParams::from_toml_str(BOGIE, Path::new("odu-bogie.toml"))
        .map_err(|e| e.to_string())?;
    let models = SensorModels::nominal(&params);
    let mut daq = ComediDaq::open(
        map,
        OpenOptions {
            mode: MapMode::Bench,
            lock_memory: true,
        },
    )
    .map_err(|e| e.to_string())?;
    println!(
        "backend open: {} comedi_do_insnlist calls a tick; memory lock: {:?}",
        daq.syscalls_per_tick(),
        daq.memory_locked()
    );
    let idx = map.index;
    let mut scan = InputScan::default();
    let mut out = daq.safe_frame();
    let mut ai = [0u32; 32];
    let mut ao = [0u32; 8];
    let mut prev_ao = [0u32; 8];
    daq.write(&out).map_err(|e| e.to_string())?;
    daq.last_written_codes(&mut prev_ao);
    let mut rd = vec![0u64; ticks];
    let mut wr = vec![0u64; ticks];
    let mut tk = vec![0u64; ticks];
    let mut bad_ticks = 0usize;
    let mut worst = 0i64;
    let mut heartbeat = false;
    let mut out_of_band = 0usize;
    let t_loop = Instant::now();
    for t in 0..ticks {
        let t0 = Instant::now();
        daq.read_scan(&mut scan).map_err(|e| e.to_string())?;
        let t1 = Instant::now();
        daq.last_codes(&mut ai);
        // The loopback: each current monitor reads back last tick's command.
        let mut tick_ok = true;
        for m in 0..MAGNETS {
            let got = ai[idx.current_monitor[m]] as i64;
            let want = prev_ao[idx.current_command[m]] as i64;
            let e = (got - want).abs();
            worst = worst.max(e);
            tick_ok &= e <= 1;
            // The sensor stage: the monitor in amps (SI past this point).
            if models.current_monitor[m]
                .to_si(scan.ai_v[idx.current_monitor[m]])
                .is_err()
            {
                out_of_band += 1;
            }
        }
        bad_ticks += usize::from(!tick_ok);
        // The daemon's output stage: amps -> command volts, heartbeat toggles.
        for m in 0..MAGNETS {
            let phase = (t as f64) * 2.0 * std::f64::consts::PI / 500.0 + m as f64;
            let amps = 20.0 + 15.0 * phase.sin();
            out.ao_v[idx.current_command[m]] = models.current_command[m].to_volts(amps);
        }
        heartbeat = !heartbeat;
        idx.heartbeat.drive(&mut out.do_bits, heartbeat);
        let t2 = Instant::now();
        daq.write(&out).map_err(|e| e.to_string())?;
        let t3 = Instant::now();
        daq.last_written_codes(&mut ao);
        prev_ao = ao;
        rd[t] = (t1 - t0).as_nanos() as u64;
        wr[t] = (t3 - t2).as_nanos() as u64;
        tk[t] = ((t1 - t0) + (t3 - t2)).as_nanos() as u64;
    }
    let loop_s = t_loop.elapsed().as_secs_f64();
    println!("current monitors out of their sensor band: {out_of_band} readings");
    let rt = RoundTrip::from_samples(&mut rd, &mut wr, &mut tk, daq.syscalls_per_tick());
    println!("{rt}");
    c.check(
        bad_ticks == 0,
        format!("{ticks} ticks in {loop_s:.2} s, current_monitor_k == current_command_k of the tick before within {worst} code(s) on every tick ({bad_ticks} bad ticks)"),
    );
    let safe = daq.safe_frame();
    let rt2 = measure_round_trip(&mut daq, 1000, &safe).map_err(|e| e.to_string())?;
    println!("measure_round_trip (safe frame): {rt2}");
    Ok(rt)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any arguments: a clean refusal or values in range, never a panic.
    #[test]
    fn arbitrary_arguments_never_panic_and_what_parses_is_in_range() {
        const WORDS: &[&str] = &[
            "hw-check",
            "vm-selftest",
            "--bench",
            "--ticks",
            "--period-us",
            "5",
            "1e7",
            "map.toml",
        ];
        maglev_calibration::cli::fuzz::arguments("maglev-comedi-check", WORDS, |args| {
            if let Ok(cli) = Cli::try_parse_from(args) {
                let (Cmd::HwCheck { args } | Cmd::VmSelftest { args }) = cli.command;
                assert!(args.ticks >= 1);
                assert!((10.0..=1e6).contains(&args.period_us));
            }
        });
    }
}
