//! Prints the discrete closed-loop eigenvalues of a configuration on the
//! linearized bogie, their margin to the unit circle, the flux inner loop's
//! margins, and the pole spread over operating gaps.
//!
//! `maglev-stability [GAINFILE|NAME ...] [--params FILE] [--gap-mm G] [--delay N] [--all-poles]`

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use maglev_calibration::cli::{outcome, refused};
use maglev_calibration::BogieParams;
use maglev_controllers::analysis::{
    closed_loop, flux_loop_margins, pole_set_distance, sensor_delay_samples, SUSPENSION_BAND_HZ,
};
use maglev_controllers::gains::{gain_file_path, GainFile, CONFIGURATIONS};

#[derive(Parser)]
#[command(about = "Discrete closed-loop stability of levitation controller gain files")]
struct Args {
    /// Gain files, or names of shipped configurations (six-centralized-flux, ...);
    /// all eight shipped ones when none is given.
    gains: Vec<String>,
    /// The bogie's parameter file (default: the shipped odu-bogie.toml).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Operating gap (mm), inside the parameter file's safe band.
    #[arg(long, default_value_t = 10.0, value_parser = maglev_calibration::cli::finite)]
    gap_mm: f64,
    /// Sensor delay in samples (default: the anti-alias filter's group delay).
    #[arg(long)]
    delay: Option<usize>,
    /// Print every eigenvalue, not only the slowest ones.
    #[arg(long)]
    all_poles: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let params = match &args.params {
        Some(p) => BogieParams::load(p).map(|l| l.value),
        None => BogieParams::odu_bogie(),
    };
    let params = match params {
        Ok(p) => p,
        Err(e) => return refused("maglev-stability", e),
    };
    let (lo, hi) = (params.gap.min_safe_m * 1e3, params.gap.max_safe_m * 1e3);
    if !(lo..=hi).contains(&args.gap_mm) {
        return refused(
            "maglev-stability",
            format!(
                "--gap-mm {} is outside the parameter file's safe band, gap.min_safe_m .. gap.max_safe_m = {lo} .. {hi} mm",
                args.gap_mm
            ),
        );
    }
    let delay = args.delay.unwrap_or_else(|| sensor_delay_samples(&params));
    let names: Vec<String> = if args.gains.is_empty() {
        CONFIGURATIONS.iter().map(|s| s.to_string()).collect()
    } else {
        args.gains.clone()
    };
    let ts = 1.0 / params.sensors.sample_rate_hz;
    let mut all_stable = true;
    println!(
        "sensor delay: {delay} samples ({:.0} us)",
        delay as f64 * ts * 1e6
    );
    for name in names {
        let path = if name.ends_with(".toml") {
            PathBuf::from(&name)
        } else {
            gain_file_path(&name)
        };
        let gains = match GainFile::load(&path, &params) {
            Ok(g) => g.value,
            Err(e) => return refused("maglev-stability", e),
        };
        let gap_m = args.gap_mm * 1e-3;
        let cl = match closed_loop(&params, &gains, gap_m, delay) {
            Ok(c) => c,
            Err(e) => return refused("maglev-stability", format!("{}: {e}", path.display())),
        };
        let stable = cl.spectral_radius() < 1.0;
        all_stable &= stable;
        println!();
        println!(
            "== {} at {:.1} mm: {} states",
            path.display(),
            args.gap_mm,
            cl.states
        );
        println!(
            "   max |lambda| = {:.6}, margin to the unit circle = {:.3e}: {}",
            cl.spectral_radius(),
            cl.margin(),
            if stable { "STABLE" } else { "UNSTABLE" }
        );
        let mut poles = cl.s_plane(ts);
        poles.retain(|s| s.im >= 0.0);
        poles.sort_by(|a, b| b.re.partial_cmp(&a.re).unwrap_or(std::cmp::Ordering::Equal));
        let shown = if args.all_poles {
            poles.len()
        } else {
            poles.len().min(14)
        };
        println!(
            "   slowest poles (s = ln(lambda)/Ts):   |lambda|      Re s (1/s)   f (Hz)   zeta"
        );
        for s in &poles[..shown] {
            let lambda = (s * ts).exp();
            let wn = s.norm();
            println!(
                "     {:>34.6} {:>14.2} {:>8.2} {:>6.3}",
                lambda.norm(),
                s.re,
                s.im / (2.0 * std::f64::consts::PI),
                if wn > 0.0 { -s.re / wn } else { 1.0 }
            );
        }
        if let Some(m) = flux_loop_margins(&params, &gains, gap_m, delay) {
            println!(
                "   flux inner loop: crossover {:.0} rad/s, phase margin {:.1} deg, gain margin {:.1} dB",
                m.crossover_rad_s, m.phase_margin_deg, m.gain_margin_db
            );
        }
        let band = 2.0 * std::f64::consts::PI * SUSPENSION_BAND_HZ;
        let mut worst: f64 = 0.0;
        let mut line = String::new();
        for g_mm in [8.0, 12.0, 14.0] {
            match closed_loop(&params, &gains, g_mm * 1e-3, delay) {
                Ok(other) => {
                    let d = pole_set_distance(&cl.s_plane(ts), &other.s_plane(ts), band);
                    worst = worst.max(d);
                    line += &format!(
                        " {g_mm:.0} mm: {d:.1} (max|lambda| {:.5});",
                        other.spectral_radius()
                    );
                    all_stable &= other.spectral_radius() < 1.0;
                }
                Err(e) => line += &format!(" {g_mm:.0} mm: {e};"),
            }
        }
        println!("   suspension pole spread vs {:.0} mm (rad/s, poles below {SUSPENSION_BAND_HZ} Hz):{line} worst {worst:.1}", args.gap_mm);
    }
    outcome(all_stable)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Any arguments: a clean refusal or values in range, never a panic.
    #[test]
    fn arbitrary_arguments_never_panic_and_what_parses_is_in_range() {
        const WORDS: &[&str] = &[
            "six-centralized",
            "--params",
            "--gap-mm",
            "--delay",
            "--all-poles",
            "10",
            "10000",
            "gains.toml",
        ];
        maglev_calibration::cli::fuzz::arguments("maglev-stability", WORDS, |args| {
            if let Ok(cli) = Args::try_parse_from(args) {
                assert!(cli.gap_mm.is_finite());
            }
        });
    }
}
