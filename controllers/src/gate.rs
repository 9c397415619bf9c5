//! The stability gate a gain file passes before it may run: its discrete
//! closed loop ([`analysis::loop_model`]) stable at every gap of the
//! operating range, and every loop's margins, taken one loop at a time with
//! the others closed, above configured floors. A refusal names the pole or
//! margin, the gap and the loop, and the gain-file field that sets that loop.

use std::f64::consts::PI;
use std::fmt::Write as _;

use maglev_calibration::{BogieParams, Checker};
use nalgebra::{Complex, DVector};
use serde::{Deserialize, Serialize};

use crate::analysis::{loop_model, sensor_delay_samples, LoopMargins, LoopModel};
use crate::controller::LoopId;
use crate::eigen::{left_eigenvector, right_eigenvector};
use crate::gains::GainFile;
use crate::linear::COORDS;

/// Where and how hard the gate looks (the daemon's `[stability]` table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StabilityFloors {
    /// The operating range of gaps (m) the loop must be stable over.
    pub min_gap_m: f64,
    pub max_gap_m: f64,
    /// The closed loop's poles are checked every `pole_step_m` over the range.
    pub pole_step_m: f64,
    /// The margins every `margin_step_m` (they move slowly with the gap; the
    /// ends of the range are always taken).
    pub margin_step_m: f64,
    /// Every loop's phase margin at least this (deg).
    pub min_phase_margin_deg: f64,
    /// Every loop's gain may rise by at least this, and (for a loop that
    /// must beat a negative spring) fall by at least this (dB).
    pub min_gain_margin_db: f64,
}

impl Default for StabilityFloors {
    fn default() -> Self {
        Self {
            min_gap_m: 0.008,
            max_gap_m: 0.014,
            pole_step_m: 0.0005,
            margin_step_m: 0.003,
            min_phase_margin_deg: 15.0,
            min_gain_margin_db: 4.0,
        }
    }
}

impl StabilityFloors {
    /// Validates the table; `prefix` is its name in the file.
    pub fn check(&self, c: &mut Checker, prefix: &str) {
        c.positive(&format!("{prefix}.min_gap_m"), self.min_gap_m);
        c.require(
            self.max_gap_m.is_finite() && self.max_gap_m >= self.min_gap_m,
            &format!("{prefix}.max_gap_m"),
            self.max_gap_m,
            "must be at least min_gap_m",
        );
        c.require(
            self.max_gap_m < 0.1,
            &format!("{prefix}.max_gap_m"),
            self.max_gap_m,
            "is a gap in metres: below 0.1",
        );
        for (name, v) in [
            ("pole_step_m", self.pole_step_m),
            ("margin_step_m", self.margin_step_m),
        ] {
            c.require(
                v.is_finite() && v >= 1e-5,
                &format!("{prefix}.{name}"),
                v,
                "must be at least 1e-5 m (10 um)",
            );
        }
        c.non_negative(
            &format!("{prefix}.min_phase_margin_deg"),
            self.min_phase_margin_deg,
        );
        c.require(
            self.min_phase_margin_deg < 90.0,
            &format!("{prefix}.min_phase_margin_deg"),
            self.min_phase_margin_deg,
            "must be below 90 deg",
        );
        c.non_negative(
            &format!("{prefix}.min_gain_margin_db"),
            self.min_gain_margin_db,
        );
    }

    /// The range from `min_gap_m` to `max_gap_m` in steps of `step_m`, both
    /// ends included.
    fn gaps(&self, step_m: f64) -> Vec<f64> {
        let span = self.max_gap_m - self.min_gap_m;
        let n = (span / step_m).ceil().max(0.0) as usize;
        (0..=n)
            .map(|k| self.min_gap_m + span * k as f64 / n.max(1) as f64)
            .collect()
    }
}

/// Why a gain file may not run.
#[derive(Debug, Clone, PartialEq)]
pub struct GateRefusal {
    /// The gain-file field that sets the loop named (`gap_loop`, `modes.pitch`, `flux_loop`).
    pub field: String,
    pub value: String,
    pub problem: String,
}

/// What the gate found on a file it passed.
#[derive(Debug, Clone, PartialEq)]
pub struct GateReport {
    /// The largest |lambda| over the range and where.
    pub spectral_radius: f64,
    pub spectral_radius_gap_m: f64,
    /// The smallest phase margin, upper and lower gain margin over the range:
    /// (value, loop, gap).
    pub phase_margin: (f64, LoopId, f64),
    pub gain_margin: (f64, LoopId, f64),
    pub lower_gain_margin: (f64, LoopId, f64),
}

impl GateReport {
    /// One line per finding, for `maglevd check` and `maglev-stability`.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let mm = |g: f64| g * 1e3;
        let _ = writeln!(
            s,
            "max |lambda| {:.6} (at {:.1} mm)",
            self.spectral_radius,
            mm(self.spectral_radius_gap_m)
        );
        let (pm, l, g) = self.phase_margin;
        let _ = writeln!(
            s,
            "smallest phase margin {pm:.1} deg ({l}, {:.1} mm)",
            mm(g)
        );
        let (gm, l, g) = self.gain_margin;
        let _ = writeln!(s, "smallest gain margin +{gm:.1} dB ({l}, {:.1} mm)", mm(g));
        let (gm, l, g) = self.lower_gain_margin;
        if gm.is_finite() {
            let _ = writeln!(
                s,
                "smallest downward gain margin {gm:.1} dB ({l}, {:.1} mm)",
                mm(g)
            );
        } else {
            let _ = writeln!(s, "every loop stays stable with its gain lowered to zero");
        }
        s
    }
}

/// The gain-file field that sets a loop's gains.
pub fn loop_field(id: LoopId) -> String {
    match id {
        LoopId::Gap(_) => "gap_loop".into(),
        LoopId::Mode(m) => format!("modes.{}", m.name()),
        LoopId::Flux(_) => "flux_loop".into(),
    }
}

/// The gains of a loop as the gain file writes them (the refusal's value).
fn loop_gains_text(gains: &GainFile, id: LoopId) -> String {
    let pid = match id {
        LoopId::Gap(_) => gains.gap_loop,
        LoopId::Mode(m) => gains
            .modes
            .as_ref()
            .and_then(|g| g.listed().into_iter().find(|(k, _)| *k == m))
            .map(|(_, g)| g),
        LoopId::Flux(_) => {
            return gains.flux_loop.map_or_else(String::new, |f| {
                format!(
                    "kp_a_per_wb = {}, ki_a_per_wb_s = {}",
                    f.kp_a_per_wb, f.ki_a_per_wb_s
                )
            })
        }
    };
    pid.map_or_else(String::new, |g| {
        format!(
            "kp_per_s2 = {}, ki_per_s3 = {}, kd_per_s = {}",
            g.kp_per_s2, g.ki_per_s3, g.kd_per_s
        )
    })
}

/// Names of the plant's generalized coordinates (`linear` order).
pub fn coordinate_names(params: &BogieParams) -> Vec<String> {
    let mut v = vec!["heave".to_string(), "roll".into(), "pitch".into()];
    v.extend(params.flexible_modes.modes.iter().map(|m| m.name.clone()));
    v.extend(["lateral".to_string(), "yaw".into()]);
    v
}

/// Each coordinate's largest gap or lateral displacement per unit (m per
/// unit), so the positions of an eigenvector compare in metres.
pub fn coordinate_reach(params: &BogieParams) -> [f64; COORDS] {
    let half_track = params.layout.half_track_m;
    let half_base = params.layout.half_base_m;
    let mut r = [
        1.0, half_track, half_base, 0.0, 0.0, 0.0, 0.0, 1.0, half_base,
    ];
    for (k, m) in params.flexible_modes.modes.iter().take(4).enumerate() {
        r[3 + k] = m.shape.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
    }
    r
}

/// The plant coordinate (index in `linear` order) an eigenvector of a
/// [`LoopModel`] moves most, its positions compared in metres at the
/// magnets ([`coordinate_reach`]).
pub fn dominant_coordinate(params: &BogieParams, v: &DVector<Complex<f64>>) -> usize {
    let reach = coordinate_reach(params);
    (0..COORDS)
        .max_by(|&a, &b| (v[a].norm() * reach[a]).total_cmp(&(v[b].norm() * reach[b])))
        .unwrap_or(0)
}

/// A closed-loop pole and what it belongs to: the loops whose gains move
/// it most (eigenvalue sensitivity `u^H b_j c_j v / u^H v`, every loop
/// within 10 % of the largest: symmetric loops share a pole) and the plant
/// coordinate its eigenvector moves most.
#[derive(Debug, Clone, PartialEq)]
pub struct PoleOrigin {
    pub lambda: Complex<f64>,
    pub loops: Vec<LoopId>,
    pub coordinate: String,
}

impl PoleOrigin {
    /// The loops in words: `gap loops of magnets 1, 2, 5, 6`, `pitch loop`.
    pub fn loops_text(&self) -> String {
        let magnets = |pick: &dyn Fn(LoopId) -> Option<usize>| -> Option<String> {
            let ids: Option<Vec<usize>> = self.loops.iter().map(|l| pick(*l)).collect();
            ids.filter(|v| v.len() > 1).map(|v| {
                v.iter()
                    .map(|i| (i + 1).to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            })
        };
        let gap = |l| {
            if let LoopId::Gap(i) = l {
                Some(i)
            } else {
                None
            }
        };
        let flux = |l| {
            if let LoopId::Flux(i) = l {
                Some(i)
            } else {
                None
            }
        };
        if let Some(list) = magnets(&gap) {
            format!("gap loops of magnets {list}")
        } else if let Some(list) = magnets(&flux) {
            format!("flux loops of magnets {list}")
        } else {
            self.loops
                .iter()
                .map(|l| l.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        }
    }
}

/// Where the pole `lambda` of `model` comes from.
pub fn pole_origin(params: &BogieParams, model: &LoopModel, lambda: Complex<f64>) -> PoleOrigin {
    let v = right_eigenvector(&model.m, lambda);
    let u = left_eigenvector(&model.m, lambda);
    let uv = u.dotc(&v);
    let cplx = |x: DVector<f64>| x.map(|a| Complex::new(a, 0.0));
    let sensitivity: Vec<f64> = (0..model.loops.len())
        .map(|j| {
            let ub = u.dotc(&cplx(model.bw.column(j).into_owned()));
            let cv = cplx(model.cv.row(j).transpose()).dot(&v);
            (ub * cv / uv).norm()
        })
        .collect();
    let largest = sensitivity.iter().cloned().fold(0.0, f64::max);
    let loops = (0..model.loops.len())
        .filter(|&j| largest > 0.0 && sensitivity[j] >= 0.9 * largest)
        .map(|j| model.loops[j])
        .collect();
    let coordinate = coordinate_names(params)[dominant_coordinate(params, &v)].clone();
    PoleOrigin {
        lambda,
        loops,
        coordinate,
    }
}

/// `z = ..., s = ...` of a discrete pole, in words.
pub fn describe_pole(lambda: Complex<f64>, sample_s: f64) -> String {
    let s = lambda.ln() / sample_s;
    let kind = if s.im.abs() < 1e-6 {
        "real".to_string()
    } else {
        format!("{:.2} Hz", s.im.abs() / (2.0 * PI))
    };
    format!(
        "z = {:.5}{:+.5}i (|z| = {:.5}; s = {:+.1} rad/s, {kind})",
        lambda.re,
        lambda.im,
        lambda.norm(),
        s.re
    )
}

/// Runs the gate on `gains`: poles over the range, then the margins.
pub fn check_stability(
    params: &BogieParams,
    gains: &GainFile,
    floors: &StabilityFloors,
) -> Result<GateReport, GateRefusal> {
    let delay = sensor_delay_samples(params);
    let model_at = |gap_m: f64| {
        loop_model(params, gains, gap_m, delay).map_err(|e| GateRefusal {
            field: "magnets".into(),
            value: format!("{:?}", gains.magnets),
            problem: format!("cannot be analysed at {:.1} mm: {e}", gap_m * 1e3),
        })
    };
    let mut radius = (0.0, floors.min_gap_m);
    for gap_m in floors.gaps(floors.pole_step_m) {
        let model = model_at(gap_m)?;
        let cl = model.closed_loop();
        // The largest |lambda|; of a conjugate pair, the one above the axis.
        let worst = cl
            .eigenvalues
            .iter()
            .copied()
            .max_by(|a, b| a.norm().total_cmp(&b.norm()).then(a.im.total_cmp(&b.im)));
        let Some(worst) = worst else { continue };
        if worst.norm() >= 1.0 {
            let origin = pole_origin(params, &model, worst);
            let (field, value) = origin.loops.first().map_or_else(
                || ("scheme".to_string(), format!("{:?}", gains.scheme)),
                |id| (loop_field(*id), loop_gains_text(gains, *id)),
            );
            let loop_name = origin.loops_text();
            return Err(GateRefusal {
                field,
                value,
                problem: format!(
                    "the discrete closed loop is unstable at a gap of {:.1} mm: pole {}, moved most \
                     by the {loop_name}, its eigenvector mostly {} (maglev-stability and \
                     maglev-design analyse it)",
                    gap_m * 1e3,
                    describe_pole(worst, model.sample_s),
                    origin.coordinate
                ),
            });
        }
        if worst.norm() > radius.0 {
            radius = (worst.norm(), gap_m);
        }
    }
    let first = LoopId::Gap(0);
    let mut pm = (f64::INFINITY, first, floors.min_gap_m);
    let mut gm = (f64::INFINITY, first, floors.min_gap_m);
    let mut lgm = (f64::NEG_INFINITY, first, floors.min_gap_m);
    for gap_m in floors.gaps(floors.margin_step_m) {
        let model = model_at(gap_m)?;
        for (id, m) in model.margins() {
            let refuse = |what: String| GateRefusal {
                field: loop_field(id),
                value: loop_gains_text(gains, id),
                problem: format!(
                    "the {id} at a gap of {:.1} mm {what} (the daemon config's [stability] floors)",
                    gap_m * 1e3
                ),
            };
            let Some(LoopMargins {
                crossover_rad_s,
                phase_margin_deg,
                gain_margin_db,
                lower_gain_margin_db,
            }) = m
            else {
                continue; // |G| never reaches 1: no phase to lose.
            };
            if phase_margin_deg < floors.min_phase_margin_deg {
                return Err(refuse(format!(
                    "has a phase margin of {phase_margin_deg:.1} deg at {crossover_rad_s:.0} rad/s, \
                     below min_phase_margin_deg = {}",
                    floors.min_phase_margin_deg
                )));
            }
            if gain_margin_db < floors.min_gain_margin_db {
                return Err(refuse(format!(
                    "has a gain margin of {gain_margin_db:.1} dB, below min_gain_margin_db = {}",
                    floors.min_gain_margin_db
                )));
            }
            if -lower_gain_margin_db < floors.min_gain_margin_db {
                return Err(refuse(format!(
                    "goes unstable with its gain {:.1} dB lower, within min_gain_margin_db = {}",
                    -lower_gain_margin_db, floors.min_gain_margin_db
                )));
            }
            if phase_margin_deg < pm.0 {
                pm = (phase_margin_deg, id, gap_m);
            }
            if gain_margin_db < gm.0 {
                gm = (gain_margin_db, id, gap_m);
            }
            if lower_gain_margin_db > lgm.0 {
                lgm = (lower_gain_margin_db, id, gap_m);
            }
        }
    }
    Ok(GateReport {
        spectral_radius: radius.0,
        spectral_radius_gap_m: radius.1,
        phase_margin: pm,
        gain_margin: gm,
        lower_gain_margin: lgm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gains::gain_file_path;

    /// A shipped file with its first kp set to `kp` (issue 25: 67 for 6700).
    fn with_kp(name: &str, kp: &str) -> GainFile {
        let text = std::fs::read_to_string(gain_file_path(name)).unwrap();
        let text = crate::gains::tests::with_first_kp(&text, kp);
        let p = BogieParams::odu_bogie().unwrap();
        let g: GainFile = maglev_calibration::parse_toml(&text, "t.toml".as_ref()).unwrap();
        g.validate(&p, "t.toml".as_ref()).unwrap();
        g
    }

    #[test]
    fn a_gap_loop_too_weak_for_the_negative_spring_is_refused_naming_pole_gap_and_loop() {
        let p = BogieParams::odu_bogie().unwrap();
        let g = with_kp("six-decentralized", "67.0");
        let e = check_stability(&p, &g, &StabilityFloors::default()).unwrap_err();
        println!("{}: {}", e.field, e.problem);
        assert_eq!(e.field, "gap_loop");
        assert!(
            e.problem.contains("unstable at a gap of 8.0 mm"),
            "{}",
            e.problem
        );
        assert!(
            e.problem.contains("gap loops of magnets 1, 2, 3, 4, 5, 6"),
            "{}",
            e.problem
        );
        assert!(e.problem.contains("mostly heave"), "{}", e.problem);
    }

    #[test]
    fn a_phase_margin_below_the_floor_is_refused_naming_the_loop() {
        let p = BogieParams::odu_bogie().unwrap();
        let g = GainFile::shipped("six-centralized", &p).unwrap();
        let floors = StabilityFloors {
            min_phase_margin_deg: 40.0,
            ..StabilityFloors::default()
        };
        let e = check_stability(&p, &g, &floors).unwrap_err();
        println!("{}: {}", e.field, e.problem);
        assert_eq!(e.field, "modes.pitch");
        assert!(e.problem.contains("phase margin"), "{}", e.problem);
    }
}
