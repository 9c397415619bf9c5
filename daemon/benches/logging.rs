//! Logging at 10 kHz: a six-decentralized run whose hold lasts long enough
//! for MAGLEVD_BENCH_MINUTES simulated minutes (default 10), in lockstep so
//! every sample is logged. Prints the logger thread's CPU time per
//! simulated second (its share of one core at the real 10 kHz rate), the
//! drops, and the log's size per simulated minute. Then a paced run of
//! MAGLEVD_BENCH_PACED_S wall seconds (default 10) checks that the real
//! 10 kHz schedule drops nothing.
//!
//! Goals: zero drops; logger under 15 % of one core.

use std::path::Path;

use maglevd::RunOptions;

fn procedure_with_hold(dir: &Path, hold_s: f64) -> String {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let text = std::fs::read_to_string(repo.join("calibration/procedures/six-decentralized.toml"))
        .expect("procedure");
    let gains = repo.join("calibration/gains/six-decentralized.toml");
    let text = text
        .replace(
            "gains = \"../gains/six-decentralized.toml\"",
            &format!("gains = {:?}", gains.display().to_string()),
        )
        .replace("duration_s = 4.0", &format!("duration_s = {hold_s}"));
    let path = dir.join("long-hold.toml");
    std::fs::write(&path, text).expect("write");
    path.display().to_string()
}

fn main() {
    let minutes: f64 = std::env::var("MAGLEVD_BENCH_MINUTES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let paced_s: f64 = std::env::var("MAGLEVD_BENCH_PACED_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let dir = tempfile::tempdir().expect("tempdir");
    let hold_s = (minutes * 60.0 - 6.0).max(1.0);
    let proc = procedure_with_hold(dir.path(), hold_s);
    let mut opts = RunOptions::new(&proc);
    opts.log_dir = Some(dir.path().to_path_buf());
    let r = maglevd::run(&opts, None).expect("run");
    let sim_s = r.loop_report.ticks as f64 * r.period_s;
    let share = r.logger.cpu_s / sim_s;
    let drops = r.loop_report.dropped_samples + r.loop_report.dropped_events;
    println!(
        "logging, lockstep, {:.1} simulated minutes at 10 kHz: {} samples, {} drops, logger CPU {:.1} s = {:.1} % of one core at 10 kHz   (goal: 0 drops, < 15 %) {}",
        sim_s / 60.0,
        r.logger.samples,
        drops,
        r.logger.cpu_s,
        100.0 * share,
        if drops == 0 && share < 0.15 { "MET" } else { "NOT MET" }
    );
    println!(
        "  log size: {:.1} MB per simulated minute ({:.1} MB in all; wall {:.1} s, loop waited for the logger {} times)",
        r.logger.bytes as f64 / 1e6 / (sim_s / 60.0),
        r.logger.bytes as f64 / 1e6,
        r.logger.wall_s,
        r.loop_report.logger_waits
    );
    std::fs::remove_file(&r.log_path).ok();

    if paced_s > 0.0 {
        let proc = procedure_with_hold(dir.path(), (paced_s - 6.0).max(1.0));
        let mut opts = RunOptions::new(&proc);
        opts.log_dir = Some(dir.path().to_path_buf());
        opts.paced = true;
        let r = maglevd::run(&opts, None).expect("paced run");
        let us = |ns: u64| ns as f64 * 1e-3;
        let drops = r.loop_report.dropped_samples + r.loop_report.dropped_events;
        println!(
            "logging, paced at 10 kHz for {:.1} s: {} drops, {} overruns, logger CPU {:.1} % of one core, wake-up latency p99 {:.1} us max {:.1} us   (goal: 0 drops) {}",
            r.loop_report.ticks as f64 * r.period_s,
            drops,
            r.loop_report.overruns,
            100.0 * r.logger.cpu_s / r.logger.wall_s.max(1e-9),
            us(r.loop_report.latency.quantile(0.99)),
            us(r.loop_report.latency.max()),
            if drops == 0 { "MET" } else { "NOT MET" }
        );
        std::fs::remove_file(&r.log_path).ok();
    }
}
