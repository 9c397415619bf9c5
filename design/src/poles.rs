//! The poles of a configuration's whole discrete closed loop
//! (`maglev_controllers::analysis::LoopModel`) in the s-plane, each with
//! the plant coordinate its eigenvector moves most: what the targets of
//! a gain file are declared on and checked against.

use maglev_calibration::BogieParams;
use maglev_controllers::eigen::eigenpairs;
use maglev_controllers::gate::{coordinate_names, dominant_coordinate};
use nalgebra::Complex;

use maglev_controllers::analysis::LoopModel;

/// One closed-loop pole.
#[derive(Debug, Clone, PartialEq)]
pub struct Pole {
    /// The discrete eigenvalue.
    pub z: Complex<f64>,
    /// Its continuous equivalent `ln z / Ts` (rad/s).
    pub s: Complex<f64>,
    /// The plant coordinate (`linear` order) its eigenvector moves most.
    pub coordinate: usize,
}

impl Pole {
    /// Natural frequency |s| (rad/s).
    pub fn wn_rad_s(&self) -> f64 {
        self.s.norm()
    }

    /// Damping ratio `-Re s / |s|`.
    pub fn zeta(&self) -> f64 {
        -self.s.re / self.s.norm()
    }

    pub fn is_real(&self) -> bool {
        self.s.im.abs() < 1e-6 * self.s.norm().max(1.0)
    }
}

/// The poles of `model` on or above the real axis with |s| below
/// `band_rad_s`, slowest first.
pub fn poles(params: &BogieParams, model: &LoopModel, band_rad_s: f64) -> Vec<Pole> {
    let mut out: Vec<Pole> = eigenpairs(&model.m)
        .into_iter()
        .filter(|(z, _)| z.norm() > 1e-9 && z.im >= 0.0)
        .map(|(z, v)| (z, z.ln() / model.sample_s, v))
        .filter(|(_, s, _)| s.norm() < band_rad_s)
        .map(|(z, s, v)| Pole {
            z,
            s,
            coordinate: dominant_coordinate(params, &v),
        })
        .collect();
    out.sort_by(|a, b| a.s.norm().total_cmp(&b.s.norm()));
    out
}

/// The coordinate's name (`heave`, `twist`, `lateral`, ...).
pub fn coordinate_name(params: &BogieParams, coordinate: usize) -> String {
    coordinate_names(params)
        .get(coordinate)
        .cloned()
        .unwrap_or_default()
}
