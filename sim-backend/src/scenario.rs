//! Open-loop scenarios: the plant driven by constant or scripted coil
//! currents or amplifier commands, with disturbances, written to CSV. This is
//! how the physics is checked apart from any controller (format in README.md).

use std::io::Write;
use std::path::Path;

use maglev_calibration::{parse_toml, BogieParams, Checker, FileError};
use serde::{Deserialize, Serialize};

use crate::disturbance::Disturbances;
use crate::girder::{GirderTruth, MAX_GIRDER_HEAVE_MODES, MAX_GIRDER_SIDE_MODES};
use crate::model::{BogieModel, StaggerLayout, MAGNETS};
use crate::plant::{Drive, InitialState, Plant, PlantConfig, PlantInputs};
use crate::track::TrackConfig;

/// One change of the inputs at a given time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputStep {
    pub time_s: f64,
    /// Coil currents (ideal current drive) or current commands (amplifier drive), A.
    pub current_a: [f64; MAGNETS],
    #[serde(default = "all_enabled")]
    pub amplifier_enabled: bool,
}

fn all_enabled() -> bool {
    true
}

fn default_substeps() -> usize {
    1
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub duration_s: f64,
    pub output_rate_hz: f64,
    pub drive: Drive,
    pub stagger: StaggerLayout,
    #[serde(default = "default_substeps")]
    pub substeps: usize,
    pub initial: InitialState,
    /// The inputs from t = 0, then each step in time order.
    pub inputs: Vec<InputStep>,
    #[serde(default)]
    pub disturbances: Disturbances,
    /// The bogie runs along the girder (chapter 5): its speed, how far, and
    /// the track's options. Without it the rail is the bench's, rigid.
    #[serde(default)]
    pub track: Option<TrackConfig>,
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, FileError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| FileError::whole_file(path, format!("cannot read the file: {e}")))?;
        let scenario: Self = parse_toml(&text, path)?;
        scenario.validate(path)?;
        Ok(scenario)
    }

    pub fn validate(&self, file: &Path) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        c.positive("duration_s", self.duration_s);
        c.positive("output_rate_hz", self.output_rate_hz);
        c.require(
            (1..=64).contains(&self.substeps),
            "substeps",
            self.substeps,
            "must be from 1 to 64",
        );
        c.require(
            self.inputs.first().is_some_and(|s| s.time_s == 0.0),
            "inputs",
            self.inputs
                .first()
                .map_or("none".to_string(), |s| format!("first at {} s", s.time_s)),
            "the first input step must be at time_s = 0",
        );
        for (k, step) in self.inputs.iter().enumerate() {
            c.require(
                step.current_a.iter().all(|i| i.is_finite()),
                &format!("inputs[{k}].current_a"),
                format!("{:?}", step.current_a),
                "must be finite",
            );
            if k > 0 {
                c.require(
                    step.time_s > self.inputs[k - 1].time_s,
                    &format!("inputs[{k}].time_s"),
                    step.time_s,
                    "input steps must be in increasing time order",
                );
            }
        }
        if let Some(track) = &self.track {
            track.check(&mut c, "track");
        }
        if let InitialState::Levitated { gap_m, .. } = self.initial {
            c.require(
                gap_m > 0.0 && gap_m.is_finite(),
                "initial.gap_m",
                gap_m,
                "must be a positive gap",
            );
        }
        c.finish()
    }
}

impl Scenario {
    /// The checks that need the bogie: a levitated start must put every
    /// gap between the rail (0) and the skids (`gap.resting_m`), and the
    /// bogie's lateral offset inside the lasers' range. A gap in
    /// millimetres typed as metres (10 for 0.010) is refused here, not
    /// simulated into a CSV that diverges.
    pub fn check_against(&self, file: &Path, params: &BogieParams) -> Result<(), FileError> {
        let mut c = Checker::new(file);
        if let InitialState::Levitated {
            gap_m, lateral_m, ..
        } = self.initial
        {
            let resting = params.gap.resting_m;
            c.require(
                gap_m > 0.0 && gap_m <= resting,
                "initial.gap_m",
                gap_m,
                &format!(
                    "must be a gap the bogie can be at: above 0 (the rail) and at most gap.resting_m = {resting} m (on its skids)"
                ),
            );
            let [lo, hi] = params.sensors.lateral_sensor.range_m;
            c.require(
                lateral_m.is_finite() && (lo..=hi).contains(&lateral_m),
                "initial.lateral_m",
                lateral_m,
                &format!("must be inside the lateral lasers' range {lo} .. {hi} m"),
            );
        }
        c.finish()
    }
}

/// The CSV header: unit-suffixed names; on a girder, its columns after the
/// bogie's (see README.md, "On the girder").
pub fn csv_header_for(scenario: &Scenario) -> String {
    let mut header = csv_header();
    if let Some(track) = &scenario.track {
        header.push_str(",position_m,speed_m_s,beam");
        for slot in ["even", "odd"] {
            for n in 1..=MAX_GIRDER_HEAVE_MODES {
                header.push_str(&format!(",{slot}_heave_{n}_m_sqrt_m"));
            }
            if track.roll_lateral {
                for n in 1..=MAX_GIRDER_SIDE_MODES {
                    header.push_str(&format!(",{slot}_lateral_{n}_m_sqrt_m"));
                }
                for n in 1..=MAX_GIRDER_SIDE_MODES {
                    header.push_str(&format!(",{slot}_roll_{n}_rad_sqrt_m"));
                }
            }
        }
        for name in ["deflection", "rail"] {
            header.extend((1..=MAGNETS).map(|i| format!(",{name}_{i}_m")));
        }
        if track.roll_lateral {
            header.extend((1..=MAGNETS).map(|i| format!(",rail_lateral_{i}_m")));
            header.push_str(",crosswind_n");
        }
    }
    header
}

/// The CSV header of the bogie's columns: unit-suffixed names.
pub fn csv_header() -> String {
    let mut cols: Vec<String> = [
        "time_s",
        "heave_m",
        "lateral_m",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for name in ["gap", "current", "force_z", "force_y", "b"] {
        let unit = match name {
            "gap" => "m",
            "current" => "a",
            "b" => "t",
            _ => "n",
        };
        cols.extend((1..=MAGNETS).map(|i| format!("{name}_{i}_{unit}")));
    }
    cols.push("rail_contacts".to_string());
    cols.join(",")
}

/// Runs `scenario` on the bogie of `params` and writes one CSV row per output
/// interval (and one at t = 0). Returns the number of rows written.
pub fn run_open_loop(
    params: &BogieParams,
    scenario: &Scenario,
    out: &mut impl Write,
) -> std::io::Result<usize> {
    let model = BogieModel::new(params, scenario.stagger)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
    let period_s = 1.0 / params.sensors.sample_rate_hz;
    let mut plant = Plant::new(
        model,
        PlantConfig {
            drive: scenario.drive,
            substeps: scenario.substeps,
            period_s,
            initial: scenario.initial,
            disturbances: Disturbances {
                track: scenario.track,
                ..scenario.disturbances
            },
        },
    );
    writeln!(out, "{}", csv_header_for(scenario))?;
    let periods = (scenario.duration_s / period_s).round() as u64;
    let every = ((1.0 / scenario.output_rate_hz) / period_s)
        .round()
        .max(1.0) as u64;
    let mut next_step = 0;
    let mut rows = 0;
    for k in 0..=periods {
        let t = k as f64 * period_s;
        while next_step < scenario.inputs.len()
            && scenario.inputs[next_step].time_s <= t + 0.5 * period_s
        {
            let step = &scenario.inputs[next_step];
            plant.set_inputs(&PlantInputs {
                current_command_a: step.current_a,
                amplifier_enabled: [step.amplifier_enabled; MAGNETS],
            });
            next_step += 1;
        }
        if k % every == 0 {
            write_row(out, &plant, scenario.track.as_ref())?;
            rows += 1;
            if !plant.truth().magnets.iter().all(|m| m.gap_m.is_finite()) {
                return Err(std::io::Error::other(format!(
                    "the simulation diverged at {:.6} s (a gap is not finite)",
                    plant.truth().time_s
                )));
            }
        }
        if k < periods {
            plant.advance();
        }
    }
    Ok(rows)
}

fn write_row(
    out: &mut impl Write,
    plant: &Plant,
    track: Option<&TrackConfig>,
) -> std::io::Result<()> {
    let t = plant.truth();
    let p = &t.position;
    write!(
        out,
        "{:.6},{:e},{:e},{:e},{:e},{:e}",
        t.time_s, p.heave, p.lateral, p.roll, p.pitch, p.yaw
    )?;
    for m in &t.magnets {
        write!(out, ",{:e}", m.gap_m)?;
    }
    for m in &t.magnets {
        write!(out, ",{:e}", m.current_a)?;
    }
    for m in &t.magnets {
        write!(out, ",{:e}", m.force_z_n)?;
    }
    for m in &t.magnets {
        write!(out, ",{:e}", m.force_y_n)?;
    }
    for m in &t.magnets {
        write!(out, ",{:e}", m.flux_density_t)?;
    }
    let contacts: u32 = plant.contacts().rail_contacts.iter().sum();
    write!(out, ",{contacts}")?;
    if let (Some(track), Some(g)) = (track, &t.girder) {
        write_girder(out, g, track.roll_lateral)?;
    }
    writeln!(out)
}

fn write_girder(out: &mut impl Write, g: &GirderTruth, roll_lateral: bool) -> std::io::Result<()> {
    write!(out, ",{:.6},{},{}", g.position_m, g.speed_m_s, g.beam)?;
    for slot in 0..2 {
        for q in &g.heave[slot] {
            write!(out, ",{q:e}")?;
        }
        if roll_lateral {
            for q in &g.side[slot] {
                write!(out, ",{q:e}")?;
            }
        }
    }
    for v in g.deflection_m.iter().chain(&g.rail_m) {
        write!(out, ",{v:e}")?;
    }
    if roll_lateral {
        for v in &g.rail_lateral_m {
            write!(out, ",{v:e}")?;
        }
        write!(out, ",{:e}", g.crosswind_n)?;
    }
    Ok(())
}
