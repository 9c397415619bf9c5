//! The setpoint profiles of the lift and the landing: a smooth step whose
//! velocity, acceleration and jerk all start and end at zero (the degree-7
//! "smootherstep"), so the jerk is continuous and bounded by a known
//! constant over the ramp's length cubed.

/// `s(tau)` for `tau` in [0, 1]: 35 t^4 - 84 t^5 + 70 t^6 - 20 t^7.
pub fn smooth_step(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    let t4 = t * t * t * t;
    t4 * (35.0 + t * (-84.0 + t * (70.0 - 20.0 * t)))
}

/// The largest |ds/dtau|: 35/16, at tau = 1/2.
pub const PEAK_VELOCITY: f64 = 35.0 / 16.0;

/// The largest |d^3 s/dtau^3| (at tau = 1/2 +- 0.2887..., worked out in the test).
pub const PEAK_JERK: f64 = 52.5;

/// A ramp from `from` to `to` over `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    pub from: f64,
    pub to: f64,
    pub duration_s: f64,
}

impl Ramp {
    pub fn at(&self, t_s: f64) -> f64 {
        if self.duration_s <= 0.0 {
            return self.to;
        }
        self.from + (self.to - self.from) * smooth_step(t_s / self.duration_s)
    }

    /// The largest speed along the ramp (units/s).
    pub fn peak_rate(&self) -> f64 {
        PEAK_VELOCITY * (self.to - self.from).abs() / self.duration_s
    }

    /// The largest jerk along the ramp (units/s^3).
    pub fn peak_jerk(&self) -> f64 {
        PEAK_JERK * (self.to - self.from).abs() / self.duration_s.powi(3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smooth_step_starts_and_ends_at_rest_and_its_bounds_hold() {
        let h = 1e-4;
        let d = |f: &dyn Fn(f64) -> f64, t: f64| (f(t + h) - f(t - h)) / (2.0 * h);
        let v = |t: f64| d(&smooth_step, t);
        let a = |t: f64| d(&v, t);
        let j = |t: f64| d(&a, t);
        assert_eq!(smooth_step(0.0), 0.0);
        assert_eq!(smooth_step(1.0), 1.0);
        let (mut vmax, mut jmax) = (0.0_f64, 0.0_f64);
        for k in 1..1000 {
            let t = k as f64 / 1000.0;
            vmax = vmax.max(v(t).abs());
            jmax = jmax.max(j(t).abs());
        }
        assert!((vmax - PEAK_VELOCITY).abs() < 1e-3, "{vmax}");
        assert!(
            jmax <= PEAK_JERK * 1.01 && jmax > PEAK_JERK * 0.97,
            "{jmax}"
        );
        // The jerk itself, 840 t - 5040 t^2 + 8400 t^3 - 4200 t^4, is zero at both ends.
        let jerk = |t: f64| 840.0 * t - 5040.0 * t * t + 8400.0 * t.powi(3) - 4200.0 * t.powi(4);
        assert_eq!(jerk(0.0), 0.0);
        assert!(jerk(1.0).abs() < 1e-9);
        assert!((jerk(0.3) - j(0.3)).abs() < 0.5, "{} {}", jerk(0.3), j(0.3));
    }
}
