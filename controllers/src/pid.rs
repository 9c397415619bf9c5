//! The discrete PID building block of every loop (Eq. 3.33, 4.24, 4.35).
//!
//! Discretization at the sample period `Ts` (tick k, error `e = y - r`,
//! measured minus reference, so a positive gain acts against the error in
//! the sense the caller gives it):
//!
//! - proportional: `P[k] = kp e[k]`;
//! - derivative on the measurement, not the error (a setpoint change causes
//!   no kick), through the first-order filter `kd s / (1 + Tf s)`
//!   discretized by backward Euler, which is stable and non-ringing for any
//!   `Tf >= 0`: `D[k] = (Tf D[k-1] + kd (y[k] - y[k-1])) / (Tf + Ts)`;
//! - integral by forward Euler, `I[k+1] = I[k] + ki Ts e[k]`, with
//!   anti-windup by conditional integration: the integrator does not move
//!   when the output is at a limit and the error would push it further, and
//!   it is itself held within the output limits;
//! - the output `u[k] = P[k] + I[k] + D[k]` is clamped to `[min, max]`;
//! - the reference passes through a rate limiter (`r_eff` moves towards
//!   the commanded `r` by at most `rate Ts` a tick), so a setpoint step
//!   becomes a ramp without a bump;
//! - a [`LoopTap`] after the clamp: the loop's break point for the
//!   analysis (`analysis::LoopModel`), which reads the output there and adds
//!   an injection (zero in operation).

/// The gains and limits of one PID.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Time constant of the derivative's low-pass (s).
    pub derivative_filter_s: f64,
    pub output_min: f64,
    pub output_max: f64,
    /// The fastest the effective reference may move (units per second).
    pub setpoint_rate_per_s: f64,
}

/// Where the analysis breaks a loop (the loop-at-a-time margins, the MIMO
/// root loci over a gain scalar): the loop's output as computed this tick,
/// and a signal added to it. In operation the injection stays zero.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopTap {
    /// The loop's output this tick, before the injection.
    pub output: f64,
    /// Added to the output (zero but in the analysis).
    pub injection: f64,
}

impl LoopTap {
    /// Records `output` and returns it with the injection added.
    #[inline]
    pub fn pass(&mut self, output: f64) -> f64 {
        self.output = output;
        output + self.injection
    }
}

/// A PID with its state; `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pid {
    gains: PidGains,
    sample_s: f64,
    integral: f64,
    derivative: f64,
    last_measurement: f64,
    reference: f64,
    tap: LoopTap,
}

impl Pid {
    pub fn new(gains: PidGains, sample_s: f64) -> Self {
        Self {
            gains,
            sample_s,
            integral: 0.0,
            derivative: 0.0,
            last_measurement: 0.0,
            reference: 0.0,
            tap: LoopTap::default(),
        }
    }

    /// Starts from rest at `measurement` with the reference at `reference`
    /// and the integrator at `integral` (bumpless hand-over when the caller
    /// passes the output it was giving before).
    pub fn reset(&mut self, measurement: f64, reference: f64, integral: f64) {
        self.last_measurement = measurement;
        self.reference = reference;
        self.derivative = 0.0;
        self.integral = integral.clamp(self.gains.output_min, self.gains.output_max);
    }

    /// One tick with the loop not acting (its plant held by something
    /// else): it follows the measurement `y` (reference at `y`, integrator
    /// and derivative empty) and outputs zero, so it stores no demand.
    pub fn track(&mut self, y: f64) -> f64 {
        self.reset(y, y, 0.0);
        self.tap.pass(0.0)
    }

    /// One tick: the measurement `y` and the commanded reference `r`.
    pub fn step(&mut self, y: f64, r: f64) -> f64 {
        self.step_within(y, r, self.gains.output_min, self.gains.output_max)
    }

    /// One tick with this tick's output limits `[lo, hi]` (inside the
    /// configured ones): for a loop whose output is summed with a
    /// feed-forward before a limit further on, so the anti-windup sees the
    /// limit that really acts.
    pub fn step_within(&mut self, y: f64, r: f64, lo: f64, hi: f64) -> f64 {
        let g = &self.gains;
        let lo = lo.max(g.output_min);
        let hi = hi.min(g.output_max).max(lo);
        let max_move = g.setpoint_rate_per_s * self.sample_s;
        self.reference += (r - self.reference).clamp(-max_move, max_move);
        let error = y - self.reference;
        self.derivative = (g.derivative_filter_s * self.derivative
            + g.kd * (y - self.last_measurement))
            / (g.derivative_filter_s + self.sample_s);
        self.last_measurement = y;
        let unclamped = g.kp * error + self.integral + self.derivative;
        let output = unclamped.clamp(lo, hi);
        let pushing_out = (unclamped > hi && error > 0.0) || (unclamped < lo && error < 0.0);
        if !pushing_out {
            self.integral = (self.integral + g.ki * self.sample_s * error).clamp(lo, hi);
        }
        self.tap.pass(output)
    }

    /// Takes `measurement` as the last one seen and moves the reference by
    /// the same step, so that a change in how the measurement is formed
    /// (a sensor left out of a fit) is neither a derivative kick nor an
    /// error step; the integrator keeps what it holds.
    pub fn rebase(&mut self, measurement: f64) {
        self.reference += measurement - self.last_measurement;
        self.last_measurement = measurement;
    }

    /// The reference the loop is following now (after the rate limit).
    pub fn effective_reference(&self) -> f64 {
        self.reference
    }

    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// The loop's break point (analysis only).
    pub fn tap(&mut self) -> &mut LoopTap {
        &mut self.tap
    }

    /// Visits every state variable in a fixed order (for linearization).
    pub fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        f(&mut self.integral);
        f(&mut self.derivative);
        f(&mut self.last_measurement);
        f(&mut self.reference);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gains() -> PidGains {
        PidGains {
            kp: 2.0,
            ki: 10.0,
            kd: 0.5,
            derivative_filter_s: 0.001,
            output_min: -5.0,
            output_max: 5.0,
            setpoint_rate_per_s: 1.0,
        }
    }

    #[test]
    fn setpoint_step_gives_no_derivative_kick_and_ramps() {
        let mut pid = Pid::new(gains(), 1e-3);
        pid.reset(0.0, 0.0, 0.0);
        let u = pid.step(0.0, 1.0);
        // The reference moved by rate * Ts only, and the derivative saw no change.
        assert!((pid.effective_reference() - 1e-3).abs() < 1e-15);
        assert!((u - 2.0 * (0.0 - 1e-3)).abs() < 1e-12, "u = {u}");
    }

    #[test]
    fn integrator_removes_a_constant_offset_in_a_first_order_loop() {
        // Plant y' = -y + u + d with d = 1; the loop drives y to r = 0
        // (the PID acts on y - r, so the plant input is -u).
        let mut pid = Pid::new(gains(), 1e-3);
        pid.reset(0.0, 0.0, 0.0);
        let mut y = 0.0;
        for _ in 0..20_000 {
            let u = pid.step(y, 0.0);
            y += 1e-3 * (-y - u + 1.0);
        }
        assert!(y.abs() < 1e-6, "y = {y}");
        assert!((pid.integral() - 1.0).abs() < 1e-4);
    }

    #[test]
    fn integrator_does_not_wind_up_while_saturated() {
        let mut pid = Pid::new(gains(), 1e-3);
        pid.reset(0.0, 0.0, 0.0);
        for _ in 0..10_000 {
            assert!(pid.step(10.0, 0.0) <= 5.0);
        }
        // Held at the limit, not beyond it: the error reversing brings the
        // output off the limit at once.
        assert!(pid.integral() <= 5.0);
        let u = pid.step(-1.0, 0.0);
        assert!(u < 5.0, "u = {u}");
    }

    #[test]
    fn derivative_filter_converges_to_kd_times_slope() {
        let mut pid = Pid::new(
            PidGains {
                kp: 0.0,
                ki: 0.0,
                ..gains()
            },
            1e-3,
        );
        pid.reset(0.0, 0.0, 0.0);
        let mut u = 0.0;
        for k in 1..=100 {
            u = pid.step(k as f64 * 1e-3, 0.0); // slope 1 per second
        }
        assert!((u - 0.5).abs() < 1e-9, "u = {u}");
    }
}
