//! The figures of the crate's README, each beside the dissertation's
//! statement it checks: the 2-DOF pair's pole-zero maps (Fig. 3.3, 3.7),
//! its RGA over frequency (Eq. 3.21-3.23, 3.36-3.37, Fig. 3.8-3.13), its
//! MIMO root loci (Fig. 3.5, 3.17), and the root loci of the whole bogie
//! over a gain on its outer loops.

use std::path::Path;

use maglev_calibration::BogieParams;
use maglev_controllers::analysis::loop_model;
use maglev_controllers::analysis::sensor_delay_samples;
use maglev_controllers::GainFile;

use crate::lti::C64;
use crate::measures::{locus_gains, log_space, rga_over_frequency, root_loci};
use crate::pair::{Pair, PairConfig, PairScheme};
use crate::plot::{
    figure, Curve, FrequencyPanel, Marker, Panel, SPlanePanel, BLUE_, GREEN_, GREY_, ORANGE_, RED_,
};
use crate::poles::{coordinate_name, poles};

/// The decentralized pair's stagger: the dissertation's zero (Sec. 3.3.1)
/// less a micrometre, where the lateral row of G (proportional to the
/// stagger at y = 0) still has a direction.
pub const DECENTRALIZED_STAGGER_M: f64 = 1e-6;
/// The flexible pair's secondary mass: one tenth of the primary (Sec. 3.3.3).
pub const SECONDARY_FRACTION: f64 = 1.0 / 11.0;

/// The four pairs of the dissertation's comparison: (label, scheme, pair).
pub fn pairs(params: &BogieParams, lateral_m: f64) -> Vec<(String, PairScheme, Pair)> {
    let centralized_stagger = params.stagger.delta_over_nominal_gap * params.gap.nominal_m;
    let mut v = Vec::new();
    for (scheme, name, stagger) in [
        (
            PairScheme::Decentralized,
            "decentralized",
            DECENTRALIZED_STAGGER_M,
        ),
        (PairScheme::Centralized, "centralized", centralized_stagger),
    ] {
        for flexible in [false, true] {
            let mut c = PairConfig::dissertation(params, stagger);
            c.lateral_m = lateral_m;
            if flexible {
                c = c.flexible(SECONDARY_FRACTION);
            }
            let label = format!("{name}, {}", if flexible { "flexible" } else { "rigid" });
            v.push((label, scheme, Pair::new(params, c)));
        }
    }
    v
}

/// PD gains (per unit mass) of the pair's loops: heave at 40 rad/s and
/// lateral at 25 rad/s, zeta 0.7 and 0.8 on the design model (a unit mass
/// with the loop's spring: the negative one for the decentralized heave,
/// none once T3 cancels it, the passive guidance for the lateral loop).
pub fn pair_pd(pair: &Pair, scheme: PairScheme) -> ([f64; 2], [f64; 2]) {
    let ss = pair.model(scheme, true);
    let (wh, zh, wl, zl) = (40.0, 0.7, 25.0, 0.8);
    let heave_spring = match scheme {
        PairScheme::Decentralized => ss.a[(1, 0)],
        PairScheme::Centralized => 0.0,
    };
    (
        [wh * wh + heave_spring, 2.0 * zh * wh],
        [wl * wl + ss.a[(3, 2)], 2.0 * zl * wl],
    )
}

fn pair_splane(title: String, open: Vec<C64>, zeros: Vec<C64>) -> SPlanePanel {
    SPlanePanel {
        title,
        series: vec![
            ("poles".into(), open, Marker::Cross(BLUE_)),
            ("transmission zeros".into(), zeros, Marker::Circle(RED_)),
        ],
        re: (-60.0, 60.0),
        im: (-100.0, 100.0),
    }
}

/// Fig. 3.3 and 3.7: the pair's open-loop poles and transmission zeros.
pub fn pair_pole_zero(params: &BogieParams, out: &Path) -> Result<(), String> {
    let panels = pairs(params, 0.0)
        .into_iter()
        .map(|(label, scheme, pair)| {
            let ss = pair.model(scheme, false);
            Panel::SPlane(pair_splane(
                format!("{label} (coils at -735 rad/s)"),
                ss.poles_s(),
                ss.transmission_zeros(),
            ))
        })
        .collect::<Vec<_>>();
    figure(out, &panels, 2)
}

/// Fig. 3.8-3.13: |RGA(jw)| of the pair, at y = 0 and at a 2 mm offset.
pub fn pair_rga(params: &BogieParams, out: &Path) -> Result<(), String> {
    let w = log_space(0.1, 1e4, 300);
    let colors = [BLUE_, ORANGE_];
    let mut panels = Vec::new();
    for scheme_name in ["decentralized", "centralized"] {
        let mut curves = Vec::new();
        for (dashed, lateral_m) in [(false, 0.0), (true, 0.002)] {
            for (k, (label, scheme, pair)) in pairs(params, lateral_m)
                .into_iter()
                .filter(|(l, _, _)| l.starts_with(scheme_name))
                .enumerate()
            {
                let r = rga_over_frequency(&pair.model(scheme, false), &w);
                let kind = label.split(", ").nth(1).unwrap_or("").to_string();
                let at = if dashed { " at y = 2 mm" } else { "" };
                curves.push(Curve {
                    label: format!("|λ11| {kind}{at}"),
                    points: r.iter().map(|q| (q.0, q.1)).collect(),
                    color: colors[k],
                    dashed,
                });
                curves.push(Curve {
                    label: format!("|λ12| {kind}{at}"),
                    points: r.iter().map(|q| (q.0, q.2)).collect(),
                    color: if k == 0 { GREEN_ } else { RED_ },
                    dashed,
                });
            }
        }
        panels.push(Panel::Frequency(FrequencyPanel {
            title: format!("RGA of the {scheme_name} pair"),
            y_desc: "|RGA element|".into(),
            y: (1e-3, 1e3),
            curves,
        }));
    }
    figure(out, &panels, 2)
}

/// The pair's root loci (Fig. 3.5, 3.17): gain scalar 0 to 3 on the PD
/// loops; open-loop poles x, design gain (k = 1) squares.
pub fn pair_loci_panels(params: &BogieParams) -> Vec<Panel> {
    pairs(params, 0.0)
        .into_iter()
        .map(|(label, scheme, pair)| {
            let ss = pair.model(scheme, true);
            let (h, l) = pair_pd(&pair, scheme);
            let k = pair.pd_feedback(scheme, h, l);
            let loci = root_loci(&ss.a, &ss.b, &k, &ss.c, &locus_gains(3.0, 90));
            let all: Vec<C64> = loci.iter().flat_map(|(_, e)| e.iter().cloned()).collect();
            let at = |g: f64| {
                root_loci(&ss.a, &ss.b, &k, &ss.c, &[g])
                    .pop()
                    .map(|x| x.1)
                    .unwrap_or_default()
            };
            let zeros = pair.model(scheme, false).transmission_zeros();
            Panel::SPlane(SPlanePanel {
                title: label,
                series: vec![
                    ("loci, k = 0..3".into(), all, Marker::Dot(GREY_)),
                    ("open loop (k = 0)".into(), at(0.0), Marker::Cross(BLUE_)),
                    (
                        "design gain (k = 1)".into(),
                        at(1.0),
                        Marker::Square(GREEN_),
                    ),
                    ("transmission zeros".into(), zeros, Marker::Circle(RED_)),
                ],
                re: (-150.0, 60.0),
                im: (-120.0, 120.0),
            })
        })
        .collect()
}

pub fn pair_root_loci(params: &BogieParams, out: &Path) -> Result<(), String> {
    figure(out, &pair_loci_panels(params), 2)
}

/// The bogie's poles over a gain `k` on its outer loops (flux loops as
/// they are): (k, pole, its coordinate's name), poles below `band_rad_s`.
pub fn bogie_loci(
    params: &BogieParams,
    gains: &GainFile,
    ks: &[f64],
    band_rad_s: f64,
) -> Result<Vec<(f64, C64, String)>, String> {
    let mut model = loop_model(
        params,
        gains,
        params.gap.nominal_m,
        sensor_delay_samples(params),
    )?;
    let m0 = model.m.clone();
    let mut out = Vec::new();
    for &k in ks {
        model.m = m0.clone();
        model.m = model.with_outer_gain(k);
        for p in poles(params, &model, band_rad_s) {
            out.push((k, p.s, coordinate_name(params, p.coordinate)));
        }
    }
    Ok(out)
}

/// The bogie's MIMO root loci, six magnets decentralized against
/// centralized, the lateral and yaw poles in colour.
pub fn bogie_root_loci(params: &BogieParams, out: &Path) -> Result<(), String> {
    let ks: Vec<f64> = (0..=30).map(|i| i as f64 / 20.0).collect();
    let mut panels = Vec::new();
    for name in ["six-decentralized", "six-centralized"] {
        let gains = GainFile::shipped(name, params).map_err(|e| e.to_string())?;
        let loci = bogie_loci(params, &gains, &ks, 400.0)?;
        let pick = |lateral: bool, k: Option<f64>| -> Vec<C64> {
            loci.iter()
                .filter(|(g, _, c)| {
                    let at_k = match k {
                        None => true,
                        Some(k) => (k - g).abs() < 1e-9,
                    };
                    (c == "lateral" || c == "yaw") == lateral && at_k
                })
                .map(|x| x.1)
                .collect()
        };
        panels.push(Panel::SPlane(SPlanePanel {
            title: format!("{name}: outer loops x k, k = 0..1.5"),
            series: vec![
                ("other poles".into(), pick(false, None), Marker::Dot(GREY_)),
                (
                    "lateral and yaw poles".into(),
                    pick(true, None),
                    Marker::Dot(ORANGE_),
                ),
                (
                    "k = 1 (lateral, yaw)".into(),
                    pick(true, Some(1.0)),
                    Marker::Square(RED_),
                ),
            ],
            re: (-60.0, 5.0),
            im: (0.0, 40.0),
        }));
    }
    figure(out, &panels, 2)
}

/// A function that writes one figure.
type Figure = fn(&BogieParams, &Path) -> Result<(), String>;

/// Writes every README figure into `dir`, as `extension` (`svg`, `png`).
pub fn write_all(params: &BogieParams, dir: &Path, extension: &str) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let jobs: [(&str, Figure); 4] = [
        ("pair-pole-zero", pair_pole_zero),
        ("pair-rga", pair_rga),
        ("pair-root-loci", pair_root_loci),
        ("bogie-root-loci", bogie_root_loci),
    ];
    let mut written = Vec::new();
    for (name, job) in jobs {
        let file = format!("{name}.{extension}");
        job(params, &dir.join(&file))?;
        written.push(file.to_string());
    }
    Ok(written)
}
