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

use crate::controller::{Controller, LoopId};
use crate::eigen::Resolvent;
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
/// `x_c+ = Ac x_c + Bc y + Bw w`, `u = Cc x_c + Dc y + Dw w`, and the loops'
/// outputs at their break points `v = Cv x_c + Dv y + Ev w`, where `w` are
/// the injections at the loops' break points (`Controller::visit_loops`).
pub struct LinearController {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    /// The loops, in `visit_loops` order (the columns of `bw`, `dw`, `ev`
    /// and the rows of `cv`, `dv`, `ev`).
    pub loops: Vec<LoopId>,
    pub bw: DMatrix<f64>,
    pub dw: DMatrix<f64>,
    pub cv: DMatrix<f64>,
    pub dv: DMatrix<f64>,
    pub ev: DMatrix<f64>,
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

fn loop_ids(c: &mut dyn Controller) -> Vec<LoopId> {
    let mut v = Vec::new();
    c.visit_loops(&mut |id, _| v.push(id));
    v
}

fn write_injections(c: &mut dyn Controller, w: &[f64]) {
    let mut k = 0;
    c.visit_loops(&mut |_, tap| {
        tap.injection = w[k];
        k += 1;
    });
}

fn read_loop_outputs(c: &mut dyn Controller) -> Vec<f64> {
    let mut v = Vec::new();
    c.visit_loops(&mut |_, tap| v.push(tap.output));
    v
}

/// Linearizes `ctrl` at the plant's operating point `op` with the setpoint
/// at the operating gap, by central differences of its own `step` in its
/// state, its measurements and its loops' injections.
pub fn linearize_controller(ctrl: &mut dyn Controller, op: &OperatingPoint) -> LinearController {
    let mut y0 = vec![op.gap_m; OUTPUTS];
    y0[MAGNETS..MAGNETS + LATERALS].fill(0.0);
    y0[MAGNETS + LATERALS..].copy_from_slice(&op.flux_density_t);
    let sp = Setpoints::common_gap(op.gap_m);
    ctrl.reset(&measurements_from(&y0), &sp);
    let x0 = read_state(ctrl);
    let loops = loop_ids(ctrl);
    let (n, nl) = (x0.len(), loops.len());
    let w0 = vec![0.0; nl];
    // One step from (x, y, w): the next state, the commands, the loops' outputs.
    let step = |ctrl: &mut dyn Controller, x: &[f64], y: &[f64], w: &[f64]| {
        write_state(ctrl, x);
        write_injections(ctrl, w);
        let u = ctrl.step(&measurements_from(y), &sp);
        (
            read_state(ctrl),
            u.current_command_a,
            read_loop_outputs(ctrl),
        )
    };
    let (x1, _, _) = step(ctrl, &x0, &y0, &w0);
    let fixed_point_error = x0
        .iter()
        .zip(&x1)
        .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
        .fold(0.0, f64::max);
    // Column j of each Jacobian from a central difference in one variable.
    let mut columns =
        |count: usize,
         h_of: &dyn Fn(usize) -> f64,
         perturb: &dyn Fn(usize, f64) -> (Vec<f64>, Vec<f64>, Vec<f64>)| {
            let mut dx = DMatrix::zeros(n, count);
            let mut du = DMatrix::zeros(MAGNETS, count);
            let mut dv = DMatrix::zeros(nl, count);
            for j in 0..count {
                let h = h_of(j);
                let (xp, yp, wp) = perturb(j, h);
                let (xm, ym, wm) = perturb(j, -h);
                let (sp_, up, vp) = step(ctrl, &xp, &yp, &wp);
                let (sm, um, vm) = step(ctrl, &xm, &ym, &wm);
                for r in 0..n {
                    dx[(r, j)] = (sp_[r] - sm[r]) / (2.0 * h);
                }
                for r in 0..MAGNETS {
                    du[(r, j)] = (up[r] - um[r]) / (2.0 * h);
                }
                for r in 0..nl {
                    dv[(r, j)] = (vp[r] - vm[r]) / (2.0 * h);
                }
            }
            (dx, du, dv)
        };
    let along = |base: &[f64], j: usize, h: f64| {
        let mut v = base.to_vec();
        v[j] += h;
        v
    };
    let (a, c, cv) = columns(n, &|j| 1e-7 * x0[j].abs().max(1.0), &|j, h| {
        (along(&x0, j, h), y0.clone(), w0.clone())
    });
    let (b, d, dv) = columns(OUTPUTS, &|j| 1e-7 * y0[j].abs().max(1e-2), &|j, h| {
        (x0.clone(), along(&y0, j, h), w0.clone())
    });
    // Injections are in the loops' own units (accelerations, amperes).
    let (bw, dw, ev) = columns(nl, &|_| 1e-4, &|j, h| {
        (x0.clone(), y0.clone(), along(&w0, j, h))
    });
    write_state(ctrl, &x0);
    write_injections(ctrl, &w0);
    LinearController {
        a,
        b,
        c,
        d,
        loops,
        bw,
        dw,
        cv,
        dv,
        ev,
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

/// The discrete closed loop of a configuration at one operating gap, with
/// its loops' break points as inputs and outputs:
/// `X+ = M X + Bw w`, `v = Cv X + Dv w`. The state `X` is the ZOH-sampled
/// plant (the first [`STATES`]), the sensor delay line, and the
/// controller's state. With `w = 0` every loop is closed as it runs.
pub struct LoopModel {
    pub gap_m: f64,
    pub sample_s: f64,
    pub m: DMatrix<f64>,
    pub bw: DMatrix<f64>,
    pub cv: DMatrix<f64>,
    pub dv: DMatrix<f64>,
    pub loops: Vec<LoopId>,
    pub fixed_point_error: f64,
    /// The rails moving down together by `r` (case 4's track gap
    /// variation): its two columns enter the state as `r` and `r'` (the
    /// magnets' forces, the back-EMF and the sensors see the gap less r).
    pub rail: DMatrix<f64>,
    /// The six true gaps less r: `gaps X - r`.
    pub gaps: DMatrix<f64>,
}

/// The bogie of a gain file linearized at `gap_m`: its geometry's
/// nonlinear model and its operating point there.
pub fn plant_at(
    params: &BogieParams,
    gains: &GainFile,
    gap_m: f64,
) -> Result<(NonlinearBogie, OperatingPoint), String> {
    let geometry = Geometry::new(params, &gains.magnets, gains.stagger)?;
    let bogie = NonlinearBogie::new(params, geometry, gap_m)?;
    let op = bogie.operating_point();
    Ok((bogie, op))
}

/// Builds the [`LoopModel`] of `gains` on the bogie at `gap_m`, with the
/// measurements `delay` samples late.
pub fn loop_model(
    params: &BogieParams,
    gains: &GainFile,
    gap_m: f64,
    delay: usize,
) -> Result<LoopModel, String> {
    let origin = std::path::Path::new("<gains>");
    let mut ctrl = build_controller(params, gains, origin).map_err(|e| e.to_string())?;
    let (bogie, op) = plant_at(params, gains, gap_m)?;
    let (a, b, c) = bogie.linearize(&op);
    let ts = 1.0 / params.sensors.sample_rate_hz;
    let (ad, bd) = discretize(&a, &b, ts);
    let lc = linearize_controller(ctrl.as_mut(), &op);
    let np = STATES;
    let nw = OUTPUTS * delay;
    let nc = lc.a.nrows();
    let nl = lc.loops.len();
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
    let mut bw = DMatrix::zeros(n, nl);
    bw.view_mut((0, 0), (np, nl)).copy_from(&(&bd * &lc.dw));
    bw.view_mut((np + nw, 0), (nc, nl)).copy_from(&lc.bw);
    let mut cv = DMatrix::zeros(nl, n);
    meas(&mut cv, 0, &lc.dv);
    cv.view_mut((0, np + nw), (nl, nc)).copy_from(&lc.cv);
    // The rail: every gap less r, so the plant sees -A's heave-position
    // column (the forces' gap dependence) and -A's heave-rate column but
    // its kinematic 1 (the back-EMF's gap rate); the sensors -C's column.
    let mut rail_c = DMatrix::zeros(np, 2);
    rail_c.set_column(0, &(-a.column(0)));
    rail_c.set_column(1, &(-a.column(crate::linear::COORDS)));
    rail_c[(0, 1)] = 0.0;
    let (_, rail_d) = discretize(&a, &rail_c, ts);
    let mut rail = DMatrix::zeros(n, 2);
    rail.view_mut((0, 0), (np, 2)).copy_from(&rail_d);
    let sensed = -c.column(0);
    if delay == 0 {
        let into_controller = &lc.b * &sensed;
        rail.view_mut((np + nw, 0), (nc, 1))
            .copy_from(&into_controller);
        let into_plant = &bd * &lc.d * &sensed;
        let mut col = rail.view_mut((0, 0), (np, 1));
        col += into_plant;
    } else {
        rail.view_mut((np, 0), (OUTPUTS, 1)).copy_from(&sensed);
    }
    let mut gaps = DMatrix::zeros(MAGNETS, n);
    gaps.view_mut((0, 0), (MAGNETS, np))
        .copy_from(&c.view((0, 0), (MAGNETS, np)));
    Ok(LoopModel {
        gap_m,
        sample_s: ts,
        m,
        bw,
        cv,
        dv: lc.ev,
        loops: lc.loops,
        fixed_point_error: lc.fixed_point_error,
        rail,
        gaps,
    })
}

impl LoopModel {
    pub fn states(&self) -> usize {
        self.m.nrows()
    }

    /// The closed loop as it runs (every injection zero).
    pub fn closed_loop(&self) -> ClosedLoop {
        ClosedLoop {
            gap_m: self.gap_m,
            eigenvalues: self.m.complex_eigenvalues().iter().cloned().collect(),
            states: self.states(),
            fixed_point_error: self.fixed_point_error,
        }
    }

    /// The closed-loop matrix with every outer (gap or modal) loop's output
    /// scaled by `k` and the flux loops as they are: `k = 1` is the loop as
    /// it runs, `k = 0` the plant with only the inner loops (Eq. 2.45's
    /// `A - k B K C`, for the MIMO root loci of Sec. 2.5).
    pub fn with_outer_gain(&self, k: f64) -> DMatrix<f64> {
        let outer: Vec<usize> = (0..self.loops.len())
            .filter(|&j| self.loops[j].is_outer())
            .collect();
        let mut m = self.m.clone();
        for &j in &outer {
            // The outer loops' outputs do not depend on each other's
            // injections within a tick (Dv among them is zero), so
            // w = (k - 1) v is exact.
            m += (k - 1.0) * self.bw.column(j) * self.cv.row(j);
        }
        m
    }

    /// Every loop's negative-feedback loop gain `G_j(z)` with the other
    /// loops closed, at the frequencies `w_rad_s`: row per frequency.
    /// `T(z) = Cv (zI - M)^-1 Bw + Dv` is the closed loop from injection to
    /// loop output; opening loop j (its output replaced by `u_j`) gives
    /// `v_j = T_jj / (1 + T_jj) u_j`, and it closes as `u_j = v_j`, so
    /// `G_j = -T_jj / (1 + T_jj)` and the critical point is `G_j = -1`.
    pub fn loop_gains(&self, w_rad_s: &[f64]) -> Vec<Vec<Complex<f64>>> {
        let res = Resolvent::new(&self.m, &self.bw, &self.cv);
        w_rad_s
            .iter()
            .map(|w| {
                let z = Complex::from_polar(1.0, w * self.sample_s);
                let t = res.at(z);
                (0..self.loops.len())
                    .map(|j| {
                        let tjj = t[(j, j)] + self.dv[(j, j)];
                        -tjj / (Complex::new(1.0, 0.0) + tjj)
                    })
                    .collect()
            })
            .collect()
    }

    /// The frequencies the margins are searched over: the log grid, and
    /// around every lightly damped closed-loop pole (zeta < 0.2) a few
    /// points across its half-power band, so a resonance that crosses
    /// |G| = 1 between two grid points is not missed.
    pub fn margin_frequencies(&self) -> Vec<f64> {
        let mut w = frequency_grid(self.sample_s);
        let (lo, hi) = (w[0], w[w.len() - 1]);
        for e in self.m.complex_eigenvalues().iter() {
            if e.norm() < 1e-6 || e.im <= 0.0 {
                continue;
            }
            let s = e.ln() / self.sample_s;
            let (wn, zeta) = (s.norm(), -s.re / s.norm());
            if zeta < 0.2 {
                for k in -4..=4 {
                    let f = s.im + 0.5 * zeta * wn * k as f64;
                    if f > lo && f < hi {
                        w.push(f);
                    }
                }
            }
        }
        w.sort_by(f64::total_cmp);
        w.dedup();
        w
    }

    /// Each magnet's gap error (true gap less nominal) per unit of a
    /// sinusoidal rail motion at `w_rad_s`, in steady state (complex
    /// amplitudes; the rail's own motion included).
    pub fn rail_response(&self, w_rad_s: f64) -> Vec<Complex<f64>> {
        let res = Resolvent::new(&self.m, &self.rail, &self.gaps);
        let z = Complex::from_polar(1.0, w_rad_s * self.sample_s);
        let t = res.at(z);
        (0..MAGNETS)
            .map(|i| t[(i, 0)] + Complex::new(0.0, w_rad_s) * t[(i, 1)] - 1.0)
            .collect()
    }

    /// The loop-at-a-time margins of every loop, with the other loops closed.
    pub fn margins(&self) -> Vec<(LoopId, Option<LoopMargins>)> {
        let w = self.margin_frequencies();
        let g = self.loop_gains(&w);
        (0..self.loops.len())
            .map(|j| {
                let response: Vec<Complex<f64>> = g.iter().map(|row| row[j]).collect();
                (self.loops[j], margins_of_response(&w, &response))
            })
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
    Ok(loop_model(params, gains, gap_m, delay)?.closed_loop())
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

/// Gain and phase margins of one loop, from its negative-feedback loop
/// gain `G` on the unit circle (critical point -1): the smallest phase
/// rotation and the smallest gain changes, up and down, that put a
/// closed-loop pole on the unit circle. They hold whether or not the loop
/// is stable when opened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopMargins {
    /// Where |G| = 1 with the smallest phase margin.
    pub crossover_rad_s: f64,
    pub phase_margin_deg: f64,
    /// How far the gain may rise (dB); infinite when no crossing of the
    /// negative real axis inside -1 exists.
    pub gain_margin_db: f64,
    /// How far the gain may fall (dB, negative); minus infinity when it may
    /// fall to zero (a loop that is stable when opened).
    pub lower_gain_margin_db: f64,
}

/// The log-spaced frequencies the margins are searched over: 0.1 rad/s to
/// just below the Nyquist frequency.
pub fn frequency_grid(sample_s: f64) -> Vec<f64> {
    let n = 240;
    let (lo, hi) = (0.1_f64, PI / sample_s * 0.999);
    (0..=n)
        .map(|k| lo * (hi / lo).powf(k as f64 / n as f64))
        .collect()
}

/// The margins of a loop gain sampled at the frequencies `w` (ascending):
/// crossings between samples by linear interpolation of `G`. `None` when
/// |G| never crosses 1.
pub fn margins_of_response(w: &[f64], g: &[Complex<f64>]) -> Option<LoopMargins> {
    let mut best: Option<(f64, f64)> = None; // (phase margin deg, crossover)
    let mut upper = f64::INFINITY;
    let mut lower = f64::NEG_INFINITY;
    for k in 1..w.len().min(g.len()) {
        let (a, b) = (g[k - 1], g[k]);
        if !(a.norm().is_finite() && b.norm().is_finite()) {
            continue;
        }
        let (la, lb) = (a.norm().ln(), b.norm().ln());
        if la * lb <= 0.0 && la != lb {
            let t = la / (la - lb);
            let gc = a + (b - a) * t;
            let pm = 180.0 - gc.arg().abs().to_degrees();
            let wc = w[k - 1] * (w[k] / w[k - 1]).powf(t);
            match best {
                Some((p, _)) if p <= pm => {}
                _ => best = Some((pm, wc)),
            }
        }
        if a.im * b.im <= 0.0 && a.im != b.im {
            let t = a.im / (a.im - b.im);
            let re = a.re + (b.re - a.re) * t;
            if re < 0.0 {
                let db = -20.0 * (-re).log10();
                if db > 0.0 {
                    upper = upper.min(db);
                } else {
                    lower = lower.max(db);
                }
            }
        }
    }
    best.map(|(pm, wc)| LoopMargins {
        crossover_rad_s: wc,
        phase_margin_deg: pm,
        gain_margin_db: upper,
        lower_gain_margin_db: lower,
    })
}

/// Margins of one magnet's flux inner loop at `gap_m` on its own, broken at
/// the current command: PI (forward-Euler integrator) times the flux
/// filter times the sensor delay times the ZOH-sampled plant
/// `k_phi_I K_A / (L s + K_A + R)` (Phi per current command at fixed gap).
/// [`LoopModel::margins`] gives the same loop inside the whole bogie.
/// One magnet's flux-loop plant at a gap: the flux per ampere (`k_phi_I`,
/// Eq. 4.25 times the pole area) and the coil behind its amplifier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FluxPlant {
    pub wb_per_a: f64,
    pub inductance_h: f64,
    pub amp_gain_v_per_a: f64,
    pub resistance_ohm: f64,
}

impl FluxPlant {
    /// The amplifier-coil pole `(K_A + R) / L` (rad/s).
    pub fn coil_pole_rad_s(&self) -> f64 {
        (self.amp_gain_v_per_a + self.resistance_ohm) / self.inductance_h
    }
}

/// The flux-loop plant of the first active magnet of `geometry` at `gap_m`.
pub fn flux_plant(params: &BogieParams, geometry: &Geometry, gap_m: f64) -> Option<FluxPlant> {
    let magnet = MagnetModel::new(&params.magnet);
    let s = geometry.stagger_m[geometry.active_indices().next()?];
    Some(FluxPlant {
        wb_per_a: magnet.flux_wb(magnet.flux_density_t(1.0, gap_m, s)),
        inductance_h: magnet.inductance_h(gap_m, s),
        amp_gain_v_per_a: params.amplifier.gain_v_per_a,
        resistance_ohm: params.magnet.coil_resistance_ohm,
    })
}

pub fn flux_loop_margins(
    params: &BogieParams,
    gains: &GainFile,
    gap_m: f64,
    delay: usize,
) -> Option<LoopMargins> {
    let f = gains.flux_loop?;
    let ts = 1.0 / params.sensors.sample_rate_hz;
    let geometry = Geometry::new(params, &gains.magnets, gains.stagger).ok()?;
    let c = flux_plant(params, &geometry, gap_m)?;
    let (ka, r) = (c.amp_gain_v_per_a, c.resistance_ohm);
    let p = (-c.coil_pole_rad_s() * ts).exp();
    let dc = c.wb_per_a * ka / (ka + r);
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
    let w = frequency_grid(ts);
    let g: Vec<Complex<f64>> = w.iter().map(|&w| response(w)).collect();
    margins_of_response(&w, &g)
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
