//! ISO 2631-1's weightings as the simulator's ride-quality figures use them:
//! the digital W_k and W_d filters against the standard's tabulated weights,
//! and the weighted RMS and the amplitude spectrum on signals whose answers
//! are known.

use maglev_sim::ride_quality::{amplitude_spectrum, weighted_rms, RideQuality, Weighting};

/// ISO 2631-1:1997, Table 3 (principal frequency weightings, one-third
/// octave bands), the weights x 1000: (band centre Hz, W_k, W_d), over the
/// comfort range 0.5-80 Hz. (The standard computes them from Annex A's
/// transfer functions; e.g. the Virtins note on human-vibration weightings
/// gives the same figures in dB: W_k -6.33 dB at 1 Hz, -0.29 at 4 Hz, +0.31
/// at 8 Hz; W_d +0.10 dB at 1 Hz, -11.93 at 8 Hz.)
const ISO_2631_1_TABLE_3: [(f64, f64, f64); 23] = [
    (0.5, 418.0, 853.0),
    (0.63, 459.0, 944.0),
    (0.8, 477.0, 992.0),
    (1.0, 482.0, 1011.0),
    (1.25, 484.0, 1008.0),
    (1.6, 494.0, 968.0),
    (2.0, 531.0, 890.0),
    (2.5, 631.0, 776.0),
    (3.15, 804.0, 642.0),
    (4.0, 967.0, 512.0),
    (5.0, 1039.0, 409.0),
    (6.3, 1054.0, 323.0),
    (8.0, 1036.0, 253.0),
    (10.0, 988.0, 202.0),
    (12.5, 902.0, 161.0),
    (16.0, 768.0, 125.0),
    (20.0, 636.0, 100.0),
    (25.0, 513.0, 80.0),
    (31.5, 405.0, 63.2),
    (40.0, 314.0, 49.4),
    (50.0, 246.0, 38.8),
    (63.0, 186.0, 29.5),
    (80.0, 132.0, 21.1),
];

const RATE_HZ: f64 = 10_000.0;

fn db(x: f64) -> f64 {
    20.0 * x.log10()
}

#[test]
fn the_wk_and_wd_filters_match_iso_2631_1_table_3_within_half_a_decibel() {
    let mut worst: [f64; 2] = [0.0; 2];
    for (f, wk, wd) in ISO_2631_1_TABLE_3 {
        for (k, (w, table)) in [(Weighting::Wk, wk), (Weighting::Wd, wd)]
            .into_iter()
            .enumerate()
        {
            let digital = w.filter(RATE_HZ).gain(f, RATE_HZ);
            let error_db = db(digital) - db(table / 1000.0);
            println!(
                "{w:?} {f:6.2} Hz: table {:7.1}, filter {:7.1} ({error_db:+.3} dB)",
                table,
                1000.0 * digital
            );
            assert!(error_db.abs() < 0.5, "{w:?} at {f} Hz: {error_db:+.3} dB");
            worst[k] = worst[k].max(error_db.abs());
        }
    }
    println!(
        "largest deviation from ISO 2631-1 Table 3: W_k {:.3} dB, W_d {:.3} dB (limit 0.5 dB)",
        worst[0], worst[1]
    );
}

#[test]
fn a_sine_weights_to_its_rms_times_the_weight_and_shows_as_one_line() {
    let (f, a) = (4.0, 0.2);
    let n = (10.0 * RATE_HZ) as usize;
    let x: Vec<f64> = (0..n)
        .map(|k| a * (2.0 * std::f64::consts::PI * f * k as f64 / RATE_HZ).sin())
        .collect();
    let rms = weighted_rms(Weighting::Wk, &x, RATE_HZ);
    let want = a / 2f64.sqrt() * Weighting::Wk.analog_gain(f);
    assert!((rms / want - 1.0).abs() < 1e-3, "{rms} vs {want}");
    let spectrum = amplitude_spectrum(&x, RATE_HZ);
    let top = spectrum
        .iter()
        .copied()
        .fold((0.0, 0.0), |b, l| if l.1 > b.1 { l } else { b });
    assert!(
        (top.0 - f).abs() < 1e-9 && (top.1 - a).abs() < 1e-9,
        "{top:?}"
    );
    let rq = RideQuality::of(&x, &vec![0.0; n], RATE_HZ, 0.315);
    assert!((rq.peak_m_s2() - a).abs() < 1e-9);
    assert_eq!(rq.comfort, "not uncomfortable");
}
