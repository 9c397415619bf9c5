//! The disturbance cases of Sec. 3.5.3 and 4.6.4 / 4.7.1 on the simulated
//! bogie (six magnets): the wind gust, the lateral release (cases 2-a /
//! 2-b) and the track gap variation (cases 4-a / 4-b). Printed beside the
//! dissertation's figures; ERRATA.md explains why the lateral millimetres
//! need not match (the dissertation's own force law gives a softer,
//! undamped guidance), so the assertions are on direction and order.

mod common;

use common::{Profile, Rig};
use maglev_controllers::MAGNETS;
use maglev_sim::disturbance::{GapVariation, LateralRelease};
use maglev_sim::Disturbances;

/// Runs `config` lifted at 10 mm until `end_s`, calling `observe(t, rig)`
/// after every tick.
fn run(config: &str, d: Disturbances, end_s: f64, observe: &mut dyn FnMut(f64, &Rig)) {
    let mut rig = Rig::new(config, d, 11);
    let profile = Profile::standard(&rig.params, f64::INFINITY);
    let dt = 1.0 / rig.params.sensors.sample_rate_hz;
    for _ in 0..(end_s / dt).round() as usize {
        let t = rig.time_s;
        rig.tick(&profile.setpoints(t));
        observe(t, &rig);
    }
    assert_eq!(
        rig.rail_contacts(),
        0,
        "{config}: touched the rail at {:?} s",
        rig.first_rail_contact_s()
    );
}

struct Gust {
    peak_m: f64,
    /// Mean |y| over the last two seconds of the gust's plateau.
    residual_m: f64,
    /// Time from the gust's full amplitude until |y| stays below 10 % of the peak.
    removed_after_s: Option<f64>,
}

fn gust(config: &str) -> Gust {
    let p = common::params();
    let g = p.disturbances.wind_gust;
    let d = Disturbances {
        wind_gust: Some(g),
        ..Default::default()
    };
    let (mut peak, mut sum, mut n) = (0.0_f64, 0.0, 0.0);
    let mut samples = Vec::new();
    run(config, d, g.end_s, &mut |t, rig| {
        let y = rig.truth().position.lateral;
        if t > g.start_s {
            peak = peak.max(y.abs());
            samples.push((t, y.abs()));
        }
        if t > g.end_s - 2.0 - g.rise_s && t < g.end_s - g.rise_s {
            sum += y.abs();
            n += 1.0;
        }
    });
    let full = g.start_s + g.rise_s;
    let last_above = samples
        .iter()
        .filter(|(t, y)| *t < g.end_s - g.rise_s && *y > 0.1 * peak)
        .map(|(t, _)| *t)
        .fold(f64::NEG_INFINITY, f64::max);
    Gust {
        peak_m: peak,
        residual_m: sum / n,
        removed_after_s: (last_above < g.end_s - g.rise_s - 0.5)
            .then(|| (last_above - full).max(0.0)),
    }
}

#[test]
fn centralized_holds_the_gust_smaller_than_decentralized_and_removes_it() {
    let dec = gust("six-decentralized");
    let cen = gust("six-centralized");
    println!("wind gust 471 N (Sec. 3.5.3 / 4.8), six magnets:");
    println!(
        "  decentralized: peak {:.3} mm, residual {:.3} mm   (dissertation: 0.95 mm peak, 0.339 mm residual)",
        dec.peak_m * 1e3,
        dec.residual_m * 1e3
    );
    println!(
        "  centralized:   peak {:.3} mm, residual {:.4} mm, removed {:.2} s after the gust's full amplitude   (dissertation: removed within about 1 s)",
        cen.peak_m * 1e3,
        cen.residual_m * 1e3,
        cen.removed_after_s.unwrap_or(f64::NAN)
    );
    assert!(cen.peak_m < dec.peak_m);
    assert!(cen.residual_m < 0.1 * dec.residual_m);
    assert!(cen.removed_after_s.is_some_and(|s| s < 3.0));
}

/// The parameter file's lateral release (case 2): 2 mm held until 6 s.
fn lateral_release(p: &maglev_calibration::BogieParams) -> Disturbances {
    let r = &p.disturbances.lateral_release;
    Disturbances {
        lateral_release: Some(LateralRelease {
            offset_m: r.offset_m,
            release_s: r.release_s,
        }),
        ..Default::default()
    }
}

/// Peak-to-peak lateral displacement over the last second before `end_s`.
fn release(config: &str) -> (f64, f64) {
    let p = common::params();
    let r = &p.disturbances.lateral_release;
    let d = lateral_release(&p);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut lo10, mut hi10) = (f64::INFINITY, f64::NEG_INFINITY);
    run(config, d, r.end_s, &mut |t, rig| {
        let y = rig.truth().position.lateral;
        if t > r.end_s - 1.0 {
            lo = lo.min(y);
            hi = hi.max(y);
        }
        if t > r.release_s + 9.0 && t < r.release_s + 10.0 {
            lo10 = lo10.min(y);
            hi10 = hi10.max(y);
        }
    });
    (hi - lo, hi10 - lo10)
}

#[test]
fn centralized_damps_a_released_lateral_offset_faster_than_decentralized() {
    let (dec, dec10) = release("six-decentralized");
    let (cen, cen10) = release("six-centralized");
    println!("lateral offset 2 mm released at 6 s, peak-to-peak (cases 2-a / 2-b):");
    println!("  decentralized: {:.3} mm 10 s after release, {:.3} mm at 45 s   (dissertation: 0.45 mm at 45 s)", dec10 * 1e3, dec * 1e3);
    println!("  centralized:   {:.4} mm 10 s after release, {:.4} mm at 45 s   (dissertation: 0.022 mm at 45 s)", cen10 * 1e3, cen * 1e3);
    assert!(cen10 < dec10);
    assert!(cen < dec);
}

/// Gap-error RMS over the active magnets while the rail moves.
fn gap_variation_rms(config: &str) -> f64 {
    let p = common::params();
    let v = &p.disturbances.gap_variation;
    let start = 6.0;
    let d = Disturbances {
        gap_variation: Some(GapVariation {
            amplitude_m: v.amplitude_m,
            freq_hz: v.freq_hz,
            start_s: start,
            duration_s: v.duration_s,
        }),
        ..Default::default()
    };
    let (mut sum, mut n) = (0.0, 0.0);
    run(config, d, start + v.duration_s, &mut |t, rig| {
        if t > start {
            let active = rig.active();
            for i in (0..MAGNETS).filter(|&i| active[i]) {
                let e = rig.truth().magnets[i].gap_m - p.gap.nominal_m;
                sum += e * e;
                n += 1.0;
            }
        }
    });
    (sum / n).sqrt()
}

#[test]
fn flux_feedback_makes_no_scheme_worse_under_track_gap_variation() {
    println!("track gap variation (cases 4-a / 4-b), six magnets, gap-error RMS:");
    for (scheme, dissertation) in [("six-decentralized", 45.45), ("six-centralized", 48.5)] {
        let without = gap_variation_rms(scheme);
        let with = gap_variation_rms(&format!("{scheme}-flux"));
        println!(
            "  {scheme}: {:.4} mm without flux, {:.4} mm with: {:.1} % better   (dissertation: {dissertation} % better)",
            without * 1e3,
            with * 1e3,
            100.0 * (without - with) / without
        );
        assert!(
            with <= without,
            "{scheme}: {with} with flux, {without} without"
        );
    }
}

/// The largest gap error (m, against the nominal gap) of the magnets over
/// the 2 s after a lateral release, and the lowest coil current in the
/// second before it: six-centralized held at the 2 mm offset until
/// the release, telling the controller it is held when `signal` is true.
fn release_transient(signal: bool) -> (f64, f64) {
    let p = common::params();
    let r = &p.disturbances.lateral_release;
    let mut rig = Rig::new("six-centralized", lateral_release(&p), 11);
    let profile = Profile::standard(&rig.params, f64::INFINITY);
    let dt = 1.0 / rig.params.sensors.sample_rate_hz;
    let (mut worst, mut lowest) = (0.0_f64, f64::INFINITY);
    for _ in 0..((r.release_s + 2.0) / dt).round() as usize {
        let t = rig.time_s;
        let mut sp = profile.setpoints(t);
        sp.lateral_held = signal && t < r.release_s;
        rig.tick(&sp);
        let truth = rig.truth();
        if t > r.release_s - 1.0 && t < r.release_s {
            for m in truth.magnets.iter() {
                lowest = lowest.min(m.current_a);
            }
        }
        if t >= r.release_s {
            for m in truth.magnets.iter() {
                worst = worst.max((m.gap_m - p.gap.nominal_m).abs());
            }
        }
    }
    (worst, lowest)
}

#[test]
fn a_held_centralized_lateral_loop_does_not_wind_up_and_its_release_is_bumpless() {
    let (kick, starved) = release_transient(false);
    let (bumpless, calm) = release_transient(true);
    println!(
        "lateral release of 2 mm, six-centralized: gap transient {:.3} mm with the lateral loop \
         acting against the restraint (lowest coil current {:.2} A before the release), {:.3} mm \
         with it tracking until the release ({:.2} A)",
        kick * 1e3,
        starved,
        bumpless * 1e3,
        calm
    );
    assert!(
        bumpless <= 0.3e-3,
        "release transient {} mm",
        bumpless * 1e3
    );
    assert!(bumpless < kick);
}
