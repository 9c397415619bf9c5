//! Discrete closed-loop stability of every configuration.
//!
//! - The plant of [`linear`](crate::linear) is sampled with a zero-order
//!   hold at the control period (`exp` of the augmented matrix).
//! - The sensors' anti-alias filter is modelled by its group delay at zero
//!   frequency, rounded to whole samples (an n-pole Butterworth at `f_c`
//!   delays by `sum_k sin((2k-1) pi / 2n) / (2 pi f_c)`: 3 samples for the
//!   8-pole, 2.5 kHz filter at 10 kHz).
//! - The controller is linearized by central differences of its own `step`
//!   over its own state (`Controller::visit_state`), so the analysis checks
//!   the code that runs, not a transcription of it.
//! - The closed loop's eigenvalues come from nalgebra's Schur decomposition.

use std::f64::consts::PI;

use maglev_calibration::{BogieParams, MagnetModel};
use nalgebra::{Complex, DMatrix};

use crate::controller::Controller;
use crate::gains::{build_controller, GainFile};
use crate::geometry::Geometry;
use crate::linear::{NonlinearBogie, OperatingPoint, OUTPUTS, STATES};
use crate::types::{Measurements, Setpoints, LATERALS, MAGNETS};

/// Zero-order-hold discretization of `x' = A x + B u` at period `ts`.
pub fn discretize(a: &DMatrix<f64>, b: &DMatrix<f64>, ts: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = b.ncols();
    let mut big = DMatrix::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * ts));
    big.view_mut((0, n), (n, m)).copy_from(&(b * ts));
    let e = big.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    )
}

/// The anti-alias filter's group delay in whole samples (module doc).
pub fn sensor_delay_samples(params: &BogieParams) -> usize {
    let aa = &params.sensors.anti_alias_filter;
    let n = aa.order as f64;
    let sum: f64 = (1..=aa.order)
        .map(|k| ((2 * k - 1) as f64 * PI / (2.0 * n)).sin())
        .sum();
    let delay_s = sum / (2.0 * PI * aa.cutoff_hz);
    (delay_s * params.sensors.sample_rate_hz).round() as usize
}

/// A controller linearized at its operating point:
/// `x_c+ = Ac x_c + Bc y`, `u = Cc x_c + Dc y`.
pub struct LinearController {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    /// How far one step from the operating state moved the state (should be ~0).
    pub fixed_point_error: f64,
}

fn measurements_from(y: &[f64]) -> Measurements {
    let mut gap = [0.0; MAGNETS];
    let mut b = [0.0; MAGNETS];
    gap.copy_from_slice(&y[..MAGNETS]);
    b.copy_from_slice(&y[MAGNETS + LATERALS..]);
    let mut m = Measurements::at(gap, b);
    m.lateral_m.copy_from_slice(&y[MAGNETS..MAGNETS + LATERALS]);
    m
}

fn read_state(c: &mut dyn Controller) -> Vec<f64> {
    let mut v = Vec::new();
    c.visit_state(&mut |x| v.push(*x));
    v
}

fn write_state(c: &mut dyn Controller, v: &[f64]) {
    let mut k = 0;
    c.visit_state(&mut |x| {
        *x = v[k];
        k += 1;
    });
}

/// Linearizes `ctrl` at the plant's operating point `op` with the setpoint
/// at the operating gap.
pub fn linearize_controller(ctrl: &mut dyn Controller, op: &OperatingPoint) -> LinearController {
    let mut y0 = vec![op.gap_m; OUTPUTS];
    y0[MAGNETS..MAGNETS + LATERALS].fill(0.0);
    y0[MAGNETS + LATERALS..].copy_from_slice(&op.flux_density_t);
    let sp = Setpoints::common_gap(op.gap_m);
    ctrl.reset(&measurements_from(&y0), &sp);
    let x0 = read_state(ctrl);
    let n = x0.len();
    let step = |ctrl: &mut dyn Controller, x: &[f64], y: &[f64]| {
        write_state(ctrl, x);
        let u = ctrl.step(&measurements_from(y), &sp);
        (read_state(ctrl), u.current_command_a)
    };
    let (x1, _) = step(ctrl, &x0, &y0);
    let fixed_point_error = x0
        .iter()
        .zip(&x1)
        .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
        .fold(0.0, f64::max);
    let mut a = DMatrix::zeros(n, n);
    let mut c = DMatrix::zeros(MAGNETS, n);
    for j in 0..n {
        let h = 1e-7 * x0[j].abs().max(1.0);
        let mut xp = x0.clone();
        let mut xm = x0.clone();
        xp[j] += h;
        xm[j] -= h;
        let (sp_, up) = step(ctrl, &xp, &y0);
        let (sm, um) = step(ctrl, &xm, &y0);
        for r in 0..n {
            a[(r, j)] = (sp_[r] - sm[r]) / (2.0 * h);
        }
        for r in 0..MAGNETS {
            c[(r, j)] = (up[r] - um[r]) / (2.0 * h);
        }
    }
    let mut b = DMatrix::zeros(n, OUTPUTS);
    let mut d = DMatrix::zeros(MAGNETS, OUTPUTS);
    for j in 0..OUTPUTS {
        let h = 1e-7 * y0[j].abs().max(1e-2);
        let mut yp = y0.clone();
        let mut ym = y0.clone();
        yp[j] += h;
        ym[j] -= h;
        let (sp_, up) = step(ctrl, &x0, &yp);
        let (sm, um) = step(ctrl, &x0, &ym);
        for r in 0..n {
            b[(r, j)] = (sp_[r] - sm[r]) / (2.0 * h);
        }
        for r in 0..MAGNETS {
            d[(r, j)] = (up[r] - um[r]) / (2.0 * h);
        }
    }
    write_state(ctrl, &x0);
    LinearController {
        a,
        b,
        c,
        d,
        fixed_point_error,
    }
}

/// The closed loop of one configuration at one operating gap.
pub struct ClosedLoop {
    pub gap_m: f64,
    pub eigenvalues: Vec<Complex<f64>>,
    pub states: usize,
    pub fixed_point_error: f64,
}

impl ClosedLoop {
    /// The largest eigenvalue modulus.
    pub fn spectral_radius(&self) -> f64 {
        self.eigenvalues
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max)
    }

    /// `1 - max |lambda|`: how far inside the unit circle the loop is.
    pub fn margin(&self) -> f64 {
        1.0 - self.spectral_radius()
    }

    /// The continuous-time equivalents `ln(lambda) / Ts` of the eigenvalues
    /// that are not (numerically) at the origin.
    pub fn s_plane(&self, sample_s: f64) -> Vec<Complex<f64>> {
        self.eigenvalues
            .iter()
            .filter(|e| e.norm() > 1e-6)
            .map(|e| e.ln() / sample_s)
            .collect()
    }
}

/// Builds the discrete closed loop of `gains` on the bogie at `gap_m` and
/// returns its eigenvalues.
pub fn closed_loop(
    params: &BogieParams,
    gains: &GainFile,
    gap_m: f64,
    delay: usize,
) -> Result<ClosedLoop, String> {
    let origin = std::path::Path::new("<gains>");
    let mut ctrl = build_controller(params, gains, origin).map_err(|e| e.to_string())?;
    let geometry = Geometry::new(params, &gains.magnets, gains.stagger)?;
    let bogie = NonlinearBogie::new(params, geometry, gap_m)?;
    let op = bogie.operating_point();
    let (a, b, c) = bogie.linearize(&op);
    let ts = 1.0 / params.sensors.sample_rate_hz;
    let (ad, bd) = discretize(&a, &b, ts);
    let lc = linearize_controller(ctrl.as_mut(), &op);
    let np = STATES;
    let nw = OUTPUTS * delay;
    let nc = lc.a.nrows();
    let n = np + nw + nc;
    let mut m = DMatrix::zeros(n, n);
    // The measurement the controller sees: C x (no delay) or the last delay stage.
    let meas = |m: &mut DMatrix<f64>, row0: usize, gain: &DMatrix<f64>| {
        // Adds gain * y_meas to rows row0.. of m.
        if delay == 0 {
            let g = gain * &c;
            let mut v = m.view_mut((row0, 0), (gain.nrows(), np));
            v += g;
        } else {
            let col0 = np + OUTPUTS * (delay - 1);
            let mut v = m.view_mut((row0, col0), (gain.nrows(), OUTPUTS));
            v += gain;
        }
    };
    m.view_mut((0, 0), (np, np)).copy_from(&ad);
    meas(&mut m, 0, &(&bd * &lc.d));
    m.view_mut((0, np + nw), (np, nc)).copy_from(&(&bd * &lc.c));
    if delay > 0 {
        m.view_mut((np, 0), (OUTPUTS, np)).copy_from(&c);
        for k in 1..delay {
            let r = np + OUTPUTS * k;
            let col = np + OUTPUTS * (k - 1);
            m.view_mut((r, col), (OUTPUTS, OUTPUTS))
                .fill_with_identity();
        }
    }
    m.view_mut((np + nw, np + nw), (nc, nc)).copy_from(&lc.a);
    meas(&mut m, np + nw, &lc.b);
    let eigenvalues = m.complex_eigenvalues().iter().cloned().collect();
    Ok(ClosedLoop {
        gap_m,
        eigenvalues,
        states: n,
        fixed_point_error: lc.fixed_point_error,
    })
}

/// How far the closed-loop poles move between two operating points: the
/// Hausdorff distance in the s-plane (rad/s) between the pole sets, over
/// the poles below `band_rad_s` (each matched against every pole of the
/// other set, so a pole near the band edge cannot make a jump).
pub fn pole_set_distance(a: &[Complex<f64>], b: &[Complex<f64>], band_rad_s: f64) -> f64 {
    let one_way = |p: &[Complex<f64>], q: &[Complex<f64>]| {
        p.iter()
            .filter(|s| s.norm() < band_rad_s)
            .map(|s| {
                q.iter()
                    .map(|t| (s - t).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max)
    };
    one_way(a, b).max(one_way(b, a))
}

/// Gain and phase margins of one magnet's flux inner loop at `gap_m`,
/// broken at the current command: PI (forward-Euler integrator) times the
/// flux filter times the sensor delay times the ZOH-sampled plant
/// `k_phi_I K_A / (L s + K_A + R)` (Phi per current command at fixed gap).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopMargins {
    pub crossover_rad_s: f64,
    pub phase_margin_deg: f64,
    /// Gain margin (dB); infinite when the phase never reaches -180 deg.
    pub gain_margin_db: f64,
}

pub fn flux_loop_margins(
    params: &BogieParams,
    gains: &GainFile,
    gap_m: f64,
    delay: usize,
) -> Option<LoopMargins> {
    let f = gains.flux_loop?;
    let magnet = MagnetModel::new(&params.magnet);
    let ts = 1.0 / params.sensors.sample_rate_hz;
    let geometry = Geometry::new(params, &gains.magnets, gains.stagger).ok()?;
    let i = geometry.active_indices().next()?;
    let s = geometry.stagger_m[i];
    let k_phi_i = magnet.flux_wb(magnet.flux_density_t(1.0, gap_m, s));
    let l = magnet.inductance_h(gap_m, s);
    let (ka, r) = (
        params.amplifier.gain_v_per_a,
        params.magnet.coil_resistance_ohm,
    );
    let alpha = (ka + r) / l;
    let p = (-alpha * ts).exp();
    let dc = k_phi_i * ka / (ka + r);
    let filter = gains.filters.flux.spec();
    let lp = filter
        .lowpass_hz
        .map(|fc| crate::filters::Biquad::lowpass(fc, ts));
    let notch = filter
        .notch
        .map(|(fc, q)| crate::filters::Biquad::notch(fc, q, ts));
    let response = |w: f64| -> Complex<f64> {
        let z = Complex::from_polar(1.0, w * ts);
        let plant = dc * (1.0 - p) / (z - p);
        let pi = f.kp_a_per_wb + f.ki_a_per_wb_s * ts / (z - 1.0);
        let mut h = plant * pi * z.powi(-(delay as i32));
        if let Some(b) = &lp {
            h *= b.response(w * ts);
        }
        if let Some(b) = &notch {
            h *= b.response(w * ts);
        }
        h
    };
    let n = 20_000;
    let (w_lo, w_hi) = (1.0_f64, PI / ts * 0.999);
    let mut crossover = None;
    let mut gain_margin_db = f64::INFINITY;
    let mut prev: Option<(f64, Complex<f64>, f64)> = None;
    for k in 0..=n {
        let w = w_lo * (w_hi / w_lo).powf(k as f64 / n as f64);
        let h = response(w);
        let arg = h.arg();
        let unwrapped;
        if let Some((_, hp, ap)) = prev {
            let mut d = arg - hp.arg();
            while d > PI {
                d -= 2.0 * PI;
            }
            while d < -PI {
                d += 2.0 * PI;
            }
            unwrapped = ap + d;
            if crossover.is_none() && hp.norm() >= 1.0 && h.norm() < 1.0 {
                crossover = Some((w, unwrapped));
            }
            if ap > -PI && unwrapped <= -PI && gain_margin_db.is_infinite() {
                gain_margin_db = -20.0 * h.norm().log10();
            }
        } else {
            unwrapped = arg;
        }
        prev = Some((w, h, unwrapped));
    }
    let (wc, phase) = crossover?;
    Some(LoopMargins {
        crossover_rad_s: wc,
        phase_margin_deg: 180.0 + phase.to_degrees(),
        gain_margin_db,
    })
}

/// The band of the suspension's poles (rigid and flexible modes of the
/// bogie, Sec. 4.3): what "the operating point moves the poles" is about
/// (Sec. 2.7.3: with flux feedback the mechanical poles no longer depend on
/// k_z). The electrical poles above it move with the inductance `L(z)`
/// under every scheme.
pub const SUSPENSION_BAND_HZ: f64 = 50.0;

/// The largest [`pole_set_distance`] (suspension band) between the closed
/// loop at `nominal_gap_m` and at each of `gaps_m`.
pub fn pole_spread(
    params: &BogieParams,
    gains: &GainFile,
    nominal_gap_m: f64,
    gaps_m: &[f64],
    delay: usize,
) -> Result<f64, String> {
    let ts = 1.0 / params.sensors.sample_rate_hz;
    let band = 2.0 * PI * SUSPENSION_BAND_HZ;
    let nominal = closed_loop(params, gains, nominal_gap_m, delay)?.s_plane(ts);
    let mut worst: f64 = 0.0;
    for &g in gaps_m {
        let other = closed_loop(params, gains, g, delay)?.s_plane(ts);
        worst = worst.max(pole_set_distance(&nominal, &other, band));
    }
    Ok(worst)
}
