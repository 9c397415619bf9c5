//! Every file the lab edits, mutated 10,000 times each (a value replaced by
//! a nasty one, a line dropped or doubled, the text cut short, bytes
//! flipped): loading and validating never panics, and a refusal names the
//! file. The files: the parameter file, the channel map, a gain file, a
//! procedure, the daemon's config, a sensor calibration, an open-loop
//! scenario, a fault schedule, and a gauge-block sweep (CSV). (The MCAP
//! log and the API's request lines have theirs in `maglevd::logread` and
//! `maglevd::api::protocol`.)

use std::path::{Path, PathBuf};

use maglev_calibration::fit::{fit_polynomial, parse_sweep_csv, FitLimits, SweepPoint};
use maglev_calibration::sensor_cal::{
    CalibrationLimits, GapRecord, RecordHeader, SensorCalibration,
};
use maglev_calibration::{BogieParams, FileError};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

const CASES: u32 = 10_000;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

/// Values a careless or hostile hand types.
const NASTY: [&str; 22] = [
    "nan",
    "inf",
    "-inf",
    "0",
    "-0.0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "10",
    "1000",
    "18446744073709551616",
    "\"\"",
    "\"x\"",
    "true",
    "[]",
    "[1.0]",
    "{}",
    "0.0105",
    "\"../../../etc/passwd\"",
    "[nan, nan]",
    "-9999999",
];

/// One edit of a text.
#[derive(Debug, Clone)]
enum Edit {
    /// Line `k`'s value (after its first `=`) becomes a nasty one.
    Value(usize, usize),
    Drop(usize),
    Double(usize),
    Cut(usize),
    Flip(usize, u8),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        4 => (any::<usize>(), 0..NASTY.len()).prop_map(|(k, v)| Edit::Value(k, v)),
        1 => any::<usize>().prop_map(Edit::Drop),
        1 => any::<usize>().prop_map(Edit::Double),
        1 => any::<usize>().prop_map(Edit::Cut),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(k, b)| Edit::Flip(k, b)),
    ];
    prop::collection::vec(edit, 1..4)
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut out_bytes: Option<Vec<u8>> = None;
    for e in edits {
        let n = lines.len().max(1);
        match *e {
            Edit::Value(k, v) => {
                // Only lines that give a value: `key = value`.
                let with: Vec<usize> = (0..lines.len())
                    .filter(|&i| lines[i].contains('='))
                    .collect();
                if let Some(&i) = with.get(k % with.len().max(1)) {
                    let key = lines[i].split('=').next().unwrap_or("").to_string();
                    lines[i] = format!("{key}= {}", NASTY[v]);
                }
            }
            Edit::Drop(k) => {
                if !lines.is_empty() {
                    lines.remove(k % n);
                }
            }
            Edit::Double(k) => {
                if !lines.is_empty() {
                    let l = lines[k % n].clone();
                    lines.insert(k % n, l);
                }
            }
            Edit::Cut(k) => {
                let mut b = lines.join("\n").into_bytes();
                b.truncate(k % (b.len() + 1));
                out_bytes = Some(b);
            }
            Edit::Flip(k, x) => {
                let mut b = out_bytes
                    .take()
                    .unwrap_or_else(|| lines.join("\n").into_bytes());
                if !b.is_empty() {
                    let i = k % b.len();
                    b[i] ^= x;
                }
                out_bytes = Some(b);
            }
        }
    }
    match out_bytes {
        Some(b) => String::from_utf8_lossy(&b).into_owned(),
        None => lines.join("\n"),
    }
}

/// Runs `check` on 10,000 mutations of `text` written to `file` (for the
/// loaders that read a path); every refusal must name a file (this one,
/// or one it names: a procedure's gain file) and say what is wrong.
fn fuzz(text: &str, file: &Path, check: impl Fn(&Path, &str) -> Result<(), FileError>) {
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    });
    let refused = std::cell::Cell::new(0u32);
    runner
        .run(&edits(), |e| {
            let mutated = apply(text, &e);
            std::fs::write(file, &mutated).unwrap();
            if let Err(err) = check(file, &mutated) {
                refused.set(refused.get() + 1);
                prop_assert!(!err.file.as_os_str().is_empty(), "{}", err);
                prop_assert!(!err.problem.is_empty());
            }
            Ok(())
        })
        .unwrap();
    println!(
        "{}: {} of {CASES} mutations refused, none panicked",
        file.display(),
        refused.get()
    );
}

/// A folder for the mutated files: in memory where the machine has
/// /dev/shm (10,000 writes to a disk's overlay take tens of seconds).
fn scratch() -> tempfile::TempDir {
    tempfile::tempdir_in("/dev/shm")
        .or_else(|_| tempfile::tempdir())
        .unwrap()
}

fn shipped(rel: &str) -> String {
    std::fs::read_to_string(repo().join(rel)).unwrap()
}

fn params() -> BogieParams {
    BogieParams::odu_bogie().unwrap()
}

#[test]
fn the_parameter_file_mutated_never_panics_its_loader() {
    let dir = scratch();
    fuzz(
        &shipped("calibration/bogie/odu-bogie.toml"),
        &dir.path().join("odu-bogie.toml"),
        |f, t| BogieParams::from_toml_str(t, f).map(|_| ()),
    );
}

#[test]
fn the_channel_map_mutated_never_panics_its_loader() {
    let dir = scratch();
    fuzz(
        &shipped("calibration/channels/lab-ni-pcimio.toml"),
        &dir.path().join("map.toml"),
        |f, t| maglev_drivers::ChannelMap::from_toml_str(t, f).map(|_| ()),
    );
}

#[test]
fn a_gain_file_mutated_never_panics_its_loader() {
    let dir = scratch();
    let p = params();
    let text = shipped("calibration/gains/six-centralized.toml");
    fuzz(&text, &dir.path().join("six-centralized.toml"), |f, _| {
        maglev_controllers::gains::GainFile::load(f, &p).map(|_| ())
    });
}

#[test]
fn a_procedure_mutated_never_panics_its_loader() {
    let dir = scratch();
    let p = params();
    let gains = repo().join("calibration/gains");
    let text = shipped("calibration/procedures/six-decentralized.toml")
        .replace("\"../gains/", &format!("\"{}/", gains.display()));
    fuzz(&text, &dir.path().join("procedure.toml"), |f, _| {
        maglevd::Procedure::load(f, &p, true).map(|_| ())
    });
}

#[test]
fn the_daemons_config_mutated_never_panics_its_loader() {
    let dir = scratch();
    let p = params();
    let text = shipped("daemon/maglevd.toml");
    fuzz(&text, &dir.path().join("maglevd.toml"), |f, _| {
        let (c, _) = maglevd::config::Config::load(f)?;
        let _ = c.weakened_safety();
        c.check_against_params(f, &p)
    });
}

#[test]
fn a_sensor_calibration_mutated_never_panics_its_loader() {
    let dir = scratch();
    let points: Vec<SweepPoint> = (1..=24)
        .map(|k| {
            let g = k as f64 * 1e-3;
            SweepPoint {
                reference_si: g,
                volts: 400.0 * g + 0.05 * (g * 1e3 - 12.0).powi(2) / 144.0,
            }
        })
        .collect();
    let fit = fit_polynomial(
        &points,
        &FitLimits {
            max_order: 5,
            min_points: 8,
            residual_max_si: 20e-6,
        },
    )
    .unwrap();
    let cal = SensorCalibration {
        limits: CalibrationLimits::nominal([-10.0, 10.0]),
        gap: vec![GapRecord::from_fit(
            RecordHeader {
                signal: "gap_1".into(),
                serial: "EC-001".into(),
                date: "2024-02-29".into(),
                method: "gauge blocks".into(),
            },
            &fit,
        )],
        linear: vec![],
    };
    let text = toml::to_string(&cal).unwrap();
    fuzz(&text, &dir.path().join("cal.toml"), |f, t| {
        SensorCalibration::from_toml_str(t, f).map(|_| ())
    });
}

#[test]
fn an_open_loop_scenario_mutated_never_panics_its_loader() {
    let dir = scratch();
    let p = params();
    fuzz(
        &shipped("sim-backend/scenarios/free-fall.toml"),
        &dir.path().join("scenario.toml"),
        |f, _| {
            let s = maglev_sim::scenario::Scenario::load(f)?;
            s.check_against(f, &p)
        },
    );
}

#[test]
fn a_fault_schedule_mutated_never_panics_its_loader() {
    let dir = scratch();
    fuzz(
        &shipped("calibration/faults/hall-drift-and-estop.toml"),
        &dir.path().join("faults.toml"),
        |f, _| maglev_sim::FaultSchedule::load(f).map(|_| ()),
    );
}

#[test]
fn a_sweep_csv_mutated_never_panics_its_reader() {
    let mut text = String::from("reference_m,volts # gauge blocks\n");
    for k in 1..=24 {
        text += &format!("{},{}\n", k as f64 * 1e-3, 0.4 * k as f64);
    }
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&edits(), |e| {
            let mutated = apply(&text.replace(',', " = "), &e).replace(" = ", ",");
            if let Ok(points) = parse_sweep_csv(&mutated, "m") {
                let _ = fit_polynomial(
                    &points,
                    &FitLimits {
                        max_order: 5,
                        min_points: 8,
                        residual_max_si: 20e-6,
                    },
                );
            }
            Ok(())
        })
        .unwrap();
}
