//! `maglev-design`: the design and analysis tools of issue 25 on the
//! command line (see the crate's README).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use maglev_calibration::BogieParams;
use maglev_controllers::analysis::{loop_model, sensor_delay_samples};
use maglev_controllers::gate::{check_stability, StabilityFloors};
use maglev_controllers::{gain_file_path, GainFile, CONFIGURATIONS};
use maglev_design::bogie::{bogie_model, Actuation, BogieConfig};
use maglev_design::figures;
use maglev_design::flux::case4;
use maglev_design::lqr::{with_gains, Gradient, Problem};
use maglev_design::measures::dc_measures;
use maglev_design::pair::{Pair, PairConfig, PairScheme};
use maglev_design::place::design_shipped;
use maglev_design::poles::{coordinate_name, poles};
use serde_json::json;

#[derive(Parser)]
#[command(
    name = "maglev-design",
    about = "Linear models, coupling measures, root loci, pole placement and LQR tuning of the bogie's controllers"
)]
struct Cli {
    /// The bogie's parameter file (default: the shipped odu-bogie.toml).
    #[arg(long, global = true)]
    params: Option<PathBuf>,
    /// Print JSON instead of text tables.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Solves the gains of shipped configurations from their targets
    /// (calibration/gains/targets/) and writes their gain files.
    Place {
        /// Configurations (default: all eight).
        names: Vec<String>,
        /// Only compare with the files on disk; exit 1 when one differs.
        #[arg(long)]
        check: bool,
    },
    /// The closed-loop poles of a gain file (name or path), each with the
    /// plant coordinate it moves most.
    Poles {
        gains: String,
        #[arg(long, default_value_t = 10.0)]
        gap_mm: f64,
        /// Poles up to this |s| (rad/s).
        #[arg(long, default_value_t = 3000.0)]
        band_rad_s: f64,
    },
    /// Every loop's margins, one loop open at a time, and the stability
    /// gate over the operating range.
    Margins {
        gains: String,
        #[arg(long, default_value_t = 10.0)]
        gap_mm: f64,
    },
    /// The 2-DOF staggered pair (Sec. 2.3): poles, transmission zeros, RGA
    /// at DC, coupling factor, Niederlinski index.
    Pair {
        #[arg(long, value_enum, default_value = "decentralized")]
        scheme: SchemeArg,
        /// The flexible case: the secondary mass's fraction of the total.
        #[arg(long)]
        flexible: Option<f64>,
        /// Stagger (mm; default: 0.001 decentralized, 7.5 centralized).
        #[arg(long)]
        stagger_mm: Option<f64>,
        #[arg(long, default_value_t = 10.0)]
        gap_mm: f64,
        #[arg(long, default_value_t = 0.0)]
        lateral_mm: f64,
    },
    /// The whole bogie's open-loop linear model at an operating point:
    /// its poles, continuous or sampled at the loop rate.
    Bogie {
        /// The magnets (default: all six).
        #[arg(long, value_delimiter = ',')]
        magnets: Option<Vec<usize>>,
        #[arg(long)]
        staggered: bool,
        #[arg(long, default_value_t = 10.0)]
        gap_mm: f64,
        #[arg(long, default_value_t = 0.0)]
        lateral_mm: f64,
        /// Rigid coordinates only (no flexible modes).
        #[arg(long)]
        rigid: bool,
        #[arg(long, value_enum, default_value = "amplifier")]
        actuation: ActuationArg,
        /// The flux loop's gains from this gain file (with --actuation flux-loop).
        #[arg(long, default_value = "six-decentralized-flux")]
        flux_gains: String,
        /// Sampled at the loop rate (ZOH) instead of continuous.
        #[arg(long)]
        sampled: bool,
    },
    /// Writes the README's figures.
    Figures {
        #[arg(long, default_value = "design/figures")]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "svg")]
        format: FormatArg,
    },
    /// The LQR gradient-like search (Eq. 3.45-3.53) on a decentralized
    /// file's PID, its gradient checked against differences of J first.
    Lqr {
        #[arg(default_value = "six-decentralized")]
        gains: String,
        #[arg(long, default_value_t = 20)]
        iterations: usize,
        /// Weight of the current commands (per A^2; gaps weigh 1 per mm^2).
        #[arg(long, default_value_t = 1.0)]
        current_weight: f64,
        /// Write the tuned gain file here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Case 4 (track gap variation) by the linear loop: without flux, with
    /// flux and its own outer loops, with flux and the outer targets of the
    /// file without.
    FluxCompare,
}

#[derive(Clone, Copy, ValueEnum)]
enum SchemeArg {
    Decentralized,
    Centralized,
}

#[derive(Clone, Copy, ValueEnum)]
enum ActuationArg {
    Voltage,
    Amplifier,
    FluxLoop,
}

#[derive(Clone, Copy, ValueEnum)]
enum FormatArg {
    Svg,
    Png,
}

fn gains_of(name: &str, params: &BogieParams) -> Result<(PathBuf, GainFile), String> {
    let path = if name.ends_with(".toml") {
        PathBuf::from(name)
    } else {
        gain_file_path(name)
    };
    let g = GainFile::load(&path, params)
        .map_err(|e| e.to_string())?
        .value;
    Ok((path, g))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let params = match &cli.params {
        Some(p) => BogieParams::load(p).map(|l| l.value),
        None => BogieParams::odu_bogie(),
    };
    let params = match params {
        Ok(p) => p,
        Err(e) => {
            eprintln!("maglev-design: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&cli, &params) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("maglev-design: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: &Cli, p: &BogieParams) -> Result<bool, String> {
    match &cli.command {
        Cmd::Place { names, check } => place(p, names, *check, cli.json),
        Cmd::Poles {
            gains,
            gap_mm,
            band_rad_s,
        } => {
            let (_, g) = gains_of(gains, p)?;
            let model = loop_model(p, &g, gap_mm * 1e-3, sensor_delay_samples(p))?;
            let list = poles(p, &model, *band_rad_s);
            if cli.json {
                let v: Vec<_> = list
                    .iter()
                    .map(|q| json!({"re": q.s.re, "im": q.s.im, "wn_rad_s": q.wn_rad_s(), "zeta": q.zeta(), "coordinate": coordinate_name(p, q.coordinate)}))
                    .collect();
                println!("{}", json!({"gap_mm": gap_mm, "poles": v}));
            } else {
                println!("{gains} at {gap_mm} mm: {} states", model.states());
                println!(
                    "  {:>10} {:>10} {:>9} {:>6}  moves most",
                    "Re s", "Im s", "|s|", "zeta"
                );
                for q in list {
                    println!(
                        "  {:>10.2} {:>10.2} {:>9.2} {:>6.3}  {}",
                        q.s.re,
                        q.s.im,
                        q.wn_rad_s(),
                        q.zeta(),
                        coordinate_name(p, q.coordinate)
                    );
                }
            }
            Ok(true)
        }
        Cmd::Margins { gains, gap_mm } => {
            let (_, g) = gains_of(gains, p)?;
            let model = loop_model(p, &g, gap_mm * 1e-3, sensor_delay_samples(p))?;
            let margins = model.margins();
            let gate = check_stability(p, &g, &StabilityFloors::default());
            if cli.json {
                let v: Vec<_> = margins
                    .iter()
                    .map(|(id, m)| json!({"loop": id.to_string(), "crossover_rad_s": m.map(|m| m.crossover_rad_s), "phase_margin_deg": m.map(|m| m.phase_margin_deg), "gain_margin_db": m.map(|m| m.gain_margin_db), "lower_gain_margin_db": m.map(|m| m.lower_gain_margin_db)}))
                    .collect();
                let gate = match &gate {
                    Ok(r) => json!({"passed": true, "report": r.text()}),
                    Err(e) => json!({"passed": false, "field": e.field, "problem": e.problem}),
                };
                println!("{}", json!({"gap_mm": gap_mm, "loops": v, "gate": gate}));
            } else {
                println!("{gains} at {gap_mm} mm, one loop open at a time:");
                println!(
                    "  {:<24} {:>10} {:>8} {:>8} {:>8}",
                    "loop", "wc rad/s", "PM deg", "GM+ dB", "GM- dB"
                );
                for (id, m) in &margins {
                    match m {
                        Some(m) => println!(
                            "  {:<24} {:>10.0} {:>8.1} {:>8.1} {:>8.1}",
                            id.to_string(),
                            m.crossover_rad_s,
                            m.phase_margin_deg,
                            m.gain_margin_db,
                            m.lower_gain_margin_db
                        ),
                        None => println!("  {:<24} |G| never reaches 1", id.to_string()),
                    }
                }
                match &gate {
                    Ok(r) => print!("gate over 8-14 mm: passed\n{}", r.text()),
                    Err(e) => println!("gate over 8-14 mm: REFUSED: {}: {}", e.field, e.problem),
                }
            }
            Ok(gate.is_ok())
        }
        Cmd::Pair {
            scheme,
            flexible,
            stagger_mm,
            gap_mm,
            lateral_mm,
        } => {
            let scheme = match scheme {
                SchemeArg::Decentralized => PairScheme::Decentralized,
                SchemeArg::Centralized => PairScheme::Centralized,
            };
            let stagger_m = stagger_mm.map(|s| s * 1e-3).unwrap_or(match scheme {
                PairScheme::Decentralized => figures::DECENTRALIZED_STAGGER_M,
                PairScheme::Centralized => p.stagger.delta_over_nominal_gap * p.gap.nominal_m,
            });
            if !(*gap_mm > 0.0 && *gap_mm < 30.0) {
                return Err(format!("--gap-mm {gap_mm}: a gap in millimetres, 0 to 30"));
            }
            let mut c = PairConfig::dissertation(p, stagger_m);
            c.gap_m = gap_mm * 1e-3;
            c.lateral_m = lateral_mm * 1e-3;
            c.secondary_fraction = *flexible;
            let pair = Pair::new(p, c);
            let ss = pair.model(scheme, false);
            let dc = dc_measures(&ss).ok_or("G(0) is singular")?;
            let fmt = |v: Vec<maglev_design::lti::C64>| -> Vec<String> {
                v.iter()
                    .map(|s| format!("{:.2}{:+.2}i", s.re, s.im))
                    .collect()
            };
            let (pl, zs) = (fmt(ss.poles_s()), fmt(ss.transmission_zeros()));
            if cli.json {
                println!(
                    "{}",
                    json!({"poles": pl, "transmission_zeros": zs, "dc": dc, "currents_a": pair.current_a})
                );
            } else {
                println!(
                    "2-DOF pair, {} inputs {:?}, outputs {:?}",
                    ss.inputs.join(", "),
                    ss.inputs,
                    ss.outputs
                );
                println!(
                    "  currents {:.2} A, {:.2} A",
                    pair.current_a[0], pair.current_a[1]
                );
                println!("  poles: {}", pl.join("  "));
                println!(
                    "  transmission zeros: {}",
                    if zs.is_empty() {
                        "none".into()
                    } else {
                        zs.join("  ")
                    }
                );
                println!(
                    "  RGA at DC (Eq. 2.38): [{:.4} {:.4}; {:.4} {:.4}]",
                    dc.rga[0][0], dc.rga[0][1], dc.rga[1][0], dc.rga[1][1]
                );
                println!("  coupling factor (Eq. 2.42): {:.4}", dc.coupling_factor);
                println!(
                    "  Niederlinski index (Eq. 2.44): {:.4}",
                    dc.niederlinski_index
                );
            }
            Ok(true)
        }
        Cmd::Bogie {
            magnets,
            staggered,
            gap_mm,
            lateral_mm,
            rigid,
            actuation,
            flux_gains,
            sampled,
        } => {
            let actuation = match actuation {
                ActuationArg::Voltage => Actuation::Voltage,
                ActuationArg::Amplifier => Actuation::Amplifier,
                ActuationArg::FluxLoop => Actuation::FluxLoop(
                    gains_of(flux_gains, p)?
                        .1
                        .flux_loop
                        .ok_or_else(|| format!("{flux_gains} has no [flux_loop]"))?,
                ),
            };
            let config = BogieConfig {
                magnets: magnets.clone().unwrap_or_else(|| vec![1, 2, 3, 4, 5, 6]),
                staggered: *staggered,
                gap_m: gap_mm * 1e-3,
                lateral_m: lateral_mm * 1e-3,
                flexible: !rigid,
                actuation,
            };
            let mut ss = bogie_model(p, &config)?;
            if *sampled {
                ss = ss.discretized(1.0 / p.sensors.sample_rate_hz);
            }
            let mut poles = ss.poles_s();
            poles.sort_by(|a, b| b.re.total_cmp(&a.re));
            if cli.json {
                let v: Vec<_> = poles.iter().map(|s| json!([s.re, s.im])).collect();
                println!(
                    "{}",
                    json!({"states": ss.states, "inputs": ss.inputs, "outputs": ss.outputs, "poles": v})
                );
            } else {
                println!(
                    "the bogie at {gap_mm} mm, lateral {lateral_mm} mm: {} states, inputs {}",
                    ss.a.nrows(),
                    ss.inputs.join(" ")
                );
                for s in poles {
                    println!("  {:>12.3} {:>+12.3}i", s.re, s.im);
                }
            }
            Ok(true)
        }
        Cmd::Figures { out, format } => {
            let ext = match format {
                FormatArg::Svg => "svg",
                FormatArg::Png => "png",
            };
            for f in figures::write_all(p, out, ext)? {
                println!("wrote {}", out.join(f).display());
            }
            Ok(true)
        }
        Cmd::Lqr {
            gains,
            iterations,
            current_weight,
            out,
        } => lqr(
            p,
            gains,
            *iterations,
            *current_weight,
            out.as_deref(),
            cli.json,
        ),
        Cmd::FluxCompare => {
            let rows = case4(p)?;
            if cli.json {
                println!("{}", serde_json::to_string(&rows).unwrap_or_default());
            } else {
                println!(
                    "case 4, track gap variation (1 mm at 2 Hz), gap-error RMS by the linear loop:"
                );
                for r in &rows {
                    let (retuned, same) = r.improvements();
                    println!(
                        "  {}: {:.4} mm without flux; with flux {:.4} mm on its own outer loops ({retuned:.1} % better), \
                         {:.4} mm on the outer targets without flux ({same:.1} % better)",
                        r.scheme,
                        r.without_flux_rms_m * 1e3,
                        r.flux_retuned_rms_m * 1e3,
                        r.flux_same_targets_rms_m * 1e3
                    );
                }
            }
            Ok(true)
        }
    }
}

fn place(p: &BogieParams, names: &[String], check: bool, json_out: bool) -> Result<bool, String> {
    let names: Vec<String> = if names.is_empty() {
        CONFIGURATIONS.iter().map(|s| s.to_string()).collect()
    } else {
        names.to_vec()
    };
    let mut same = true;
    let mut report = Vec::new();
    for name in &names {
        let (text, placement) = design_shipped(p, name)?;
        let path = gain_file_path(name);
        let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
        let differs = on_disk != text;
        same &= !differs;
        if !check && differs {
            std::fs::write(&path, &text).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        for r in &placement.realized {
            report.push(json!({"configuration": name, "loop": r.target.field, "target": [r.target.s.re, r.target.s.im], "realized": [r.pole.s.re, r.pole.s.im], "error": r.target.error(r.pole.s)}));
        }
        if !json_out {
            let worst = placement
                .realized
                .iter()
                .map(|r| r.target.error(r.pole.s))
                .fold(0.0, f64::max);
            let what = match (check, differs) {
                (_, false) => "unchanged",
                (true, true) => "DIFFERS from the file",
                (false, true) => "written",
            };
            println!(
                "{name}: {} Newton steps, poles within {:.3} % of the targets; {}: {what}",
                placement.iterations,
                100.0 * worst,
                path.display()
            );
        }
    }
    if json_out {
        println!("{}", serde_json::Value::Array(report));
    }
    Ok(same || !check)
}

fn lqr(
    p: &BogieParams,
    name: &str,
    iterations: usize,
    current_weight: f64,
    out: Option<&Path>,
    json_out: bool,
) -> Result<bool, String> {
    let (_, g) = gains_of(name, p)?;
    let l = g
        .gap_loop
        .ok_or("the LQR search tunes a decentralized file's gap loop")?;
    let problem = Problem::decentralized(p, &g, current_weight)?;
    let theta = [l.kp_per_s2, l.ki_per_s3, l.kd_per_s];
    let corrected = problem
        .gradient(&theta, Gradient::Corrected)
        .ok_or("unstable start")?;
    let printed = problem
        .gradient(&theta, Gradient::Printed)
        .ok_or("unstable start")?;
    let differences = problem
        .gradient_by_differences(&theta)
        .ok_or("unstable start")?;
    // Each step must keep the sampled loop (delay, filters) through the gate.
    let floors = StabilityFloors::default();
    let keeps_margins = |t: &[f64; 3]| {
        let mut trial = g.clone();
        trial.gap_loop = Some(with_gains(&l, *t));
        check_stability(p, &trial, &floors).is_ok()
    };
    let its = problem.search(theta, theta[1], iterations, 0.05, &keeps_margins)?;
    let last = its.last().ok_or("no iteration")?;
    let mut tuned = g.clone();
    tuned.gap_loop = Some(with_gains(&l, last.gains));
    let gate = check_stability(p, &tuned, &StabilityFloors::default());
    if json_out {
        println!(
            "{}",
            json!({"gradient": {"eq_3_51_corrected": corrected, "eq_3_49_as_printed": printed, "central_differences": differences},
                   "iterations": its, "gate_8_14_mm": gate.as_ref().map(|r| r.text()).map_err(|e| e.problem.clone())})
        );
    } else {
        println!("LQR gradient-like search (Eq. 3.45-3.53) on {name}'s gap loop, currents weighted {current_weight} per A^2:");
        println!("  dJ/d(kp, ki, kd) by Eq. 3.51 with ERRATA's Eq. 3.49: {corrected:.6?}");
        println!("  ... with Eq. 3.49 as printed:                      {printed:.6?}");
        println!("  ... by central differences of J:                   {differences:.6?}");
        println!(
            "  {:>4} {:>12} {:>10} {:>10} {:>8}",
            "it", "J", "kp", "ki", "kd"
        );
        for it in &its {
            println!(
                "  {:>4} {:>12.4} {:>10.1} {:>10.1} {:>8.2}",
                it.iteration, it.j, it.gains[0], it.gains[1], it.gains[2]
            );
        }
        match &gate {
            Ok(r) => print!(
                "  the tuned loop passes the gate over 8-14 mm:\n{}",
                r.text()
            ),
            Err(e) => println!("  the tuned loop is REFUSED by the gate: {}", e.problem),
        }
    }
    if let Some(path) = out {
        let text = toml::to_string(&tuned).map_err(|e| e.to_string())?;
        std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(true)
}
