//! Cost of one controller step for every configuration; the goal is at most
//! 2 us for the six-magnet centralized controller with flux feedback.

use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, Criterion};
use maglev_calibration::{BogieParams, MagnetModel};
use maglev_controllers::{
    build_controller, gain_file_path, Controller, GainFile, Measurements, Setpoints, CONFIGURATIONS,
};

const GOAL_NS: f64 = 2000.0;

/// A controller at its operating point, with a measurement that wobbles a
/// little so no branch is taken for free.
fn setup(name: &str) -> (Box<dyn Controller>, Measurements, Setpoints) {
    let p = BogieParams::odu_bogie().expect("parameters");
    let path = gain_file_path(name);
    let gains = GainFile::load(&path, &p).expect("gain file").value;
    let mut c = build_controller(&p, &gains, &path).expect("controller");
    let magnet = MagnetModel::new(&p.magnet);
    let b = magnet.flux_density_t(12.33, p.gap.nominal_m, 0.0);
    let m = Measurements::at([p.gap.nominal_m; 6], [b; 6]);
    let sp = Setpoints::common_gap(p.gap.nominal_m);
    c.reset(&m, &sp);
    (c, m, sp)
}

fn wobble(m: &mut Measurements, k: u64) {
    let d = if k & 1 == 0 { 1e-6 } else { -1e-6 };
    m.gap_m[0] = 0.010 + d;
    m.lateral_m[0] = d;
}

fn bench_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("controller_step");
    for name in CONFIGURATIONS {
        let (mut ctrl, mut m, sp) = setup(name);
        let mut k = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                wobble(&mut m, k);
                black_box(ctrl.step(black_box(&m), black_box(&sp)))
            })
        });
    }
    group.finish();
}

/// A plain timing loop, so the figures print beside their goal.
fn summary() {
    println!("\none controller step (mean of 200000 after 20000 warm-up), goal <= {GOAL_NS:.0} ns for six-centralized-flux:");
    for name in CONFIGURATIONS {
        let (mut ctrl, mut m, sp) = setup(name);
        for k in 0..20_000 {
            wobble(&mut m, k);
            black_box(ctrl.step(&m, &sp));
        }
        let n = 200_000u64;
        let start = Instant::now();
        for k in 0..n {
            wobble(&mut m, k);
            black_box(ctrl.step(black_box(&m), black_box(&sp)));
        }
        let ns = start.elapsed().as_nanos() as f64 / n as f64;
        let verdict = if name == "six-centralized-flux" {
            if ns <= GOAL_NS {
                "  (goal met)"
            } else {
                "  (GOAL MISSED)"
            }
        } else {
            ""
        };
        println!("  {name:<26} {ns:>8.1} ns{verdict}");
    }
}

criterion_group!(benches, bench_steps);

fn main() {
    benches();
    criterion::Criterion::default()
        .configure_from_args()
        .final_summary();
    summary();
}
