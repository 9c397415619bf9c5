//! From a magnet's lift-force command to its amplifier's current command:
//! the force law inverted exactly (Eq. 2.20, `current_for_lift_a`), with
//! or without the flux inner loop (Sec. 2.7.3, 4.6.2, 4.7.2).
//!
//! Without flux feedback the current is commanded open loop through the
//! force law, divided by the amplifier's static gain `K_A / (K_A + R)`
//! (Eq. 2.6-2.7: in steady state `I = K_A Ic / (K_A + R)`).
//!
//! With flux feedback the force is commanded as a flux: the flux the force
//! law and Eq. 4.25 give for that force at the evaluation gap, `Phi_c = A
//! B(I_f, z, y)` with `I_f` the current of the force law. A PI loop on the
//! measured flux (Hall B times the pole area, Eq. 2.56 / 4.25) adds to the
//! feed-forward current: `Ic = I_f (K_A+R)/K_A + PI(Phi_c - Phi)`.
//!
//! Why this and not Eq. 2.61-2.64 (ERRATA.md): the printed law feeds back
//! the gap term of the flux with the wrong sign. From the physics: the force
//! at a constant flux depends on the gap only through the fringing factor,
//! `F = c B^2 / (b^2 rho)` at y = 0 (Eq. 2.20 with 4.25), so `dF/dz` at
//! constant flux is `-F rho'/rho`, about -41 kN/m per magnet at 10 mm
//! against -700 kN/m at constant current. A loop that holds the flux
//! removes about 94 % of the negative spring. Its plant, from current
//! command to flux at a fixed gap, is `k_phi_I K_A / (L s + K_A + R)`;
//! the PI's zero is put on that pole (`ki / kp = (K_A + R) / L`) so the
//! loop is an integrator with crossover `kp k_phi_I K_A / L`. The margins
//! of the sampled loop, with the anti-alias filter's delay, are computed by
//! `analysis::flux_loop_margins` and printed by `maglev-stability`.

use maglev_calibration::MagnetModel;

use crate::pid::{LoopTap, Pid, PidGains};

/// Gains of the flux inner loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FluxLoopGains {
    pub kp_a_per_wb: f64,
    pub ki_a_per_wb_s: f64,
}

/// One magnet's actuator stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuator {
    magnet: MagnetModel,
    /// (K_A + R) / K_A: the inverse of the amplifier's static gain.
    amp_static_inverse: f64,
    current_limit_a: f64,
    flux_loop: Option<Pid>,
}

impl Actuator {
    pub fn new(
        magnet: MagnetModel,
        amp_gain_v_per_a: f64,
        coil_resistance_ohm: f64,
        current_limit_a: f64,
        flux: Option<FluxLoopGains>,
        sample_s: f64,
    ) -> Self {
        let flux_loop = flux.map(|g| {
            Pid::new(
                PidGains {
                    kp: g.kp_a_per_wb,
                    ki: g.ki_a_per_wb_s,
                    kd: 0.0,
                    derivative_filter_s: 0.0,
                    output_min: -current_limit_a,
                    output_max: current_limit_a,
                    setpoint_rate_per_s: f64::INFINITY,
                },
                sample_s,
            )
        });
        Self {
            magnet,
            amp_static_inverse: (amp_gain_v_per_a + coil_resistance_ohm) / amp_gain_v_per_a,
            current_limit_a,
            flux_loop,
        }
    }

    pub fn has_flux_loop(&self) -> bool {
        self.flux_loop.is_some()
    }

    /// The inner loop off: the current from the force law alone.
    pub fn drop_flux_loop(&mut self) {
        self.flux_loop = None;
    }

    /// Starts the inner loop from rest at the measured flux.
    pub fn reset(&mut self, flux_wb: f64) {
        if let Some(pi) = &mut self.flux_loop {
            pi.reset(flux_wb, flux_wb, 0.0);
        }
    }

    /// The current command (A) for lift force `force_n` with the force law
    /// evaluated at `gap_m` and lateral offset `lateral_m`; `flux_wb` is the
    /// measured flux (used only with the inner loop).
    pub fn current_command_a(
        &mut self,
        force_n: f64,
        gap_m: f64,
        lateral_m: f64,
        flux_wb: f64,
    ) -> f64 {
        let current_a = self.magnet.current_for_lift_a(force_n, gap_m, lateral_m);
        let mut command = current_a * self.amp_static_inverse;
        if let Some(pi) = &mut self.flux_loop {
            let flux_command_wb = self
                .magnet
                .flux_wb(self.magnet.flux_density_t(current_a, gap_m, lateral_m));
            // The PI acts on (measured - command); more flux needs less
            // current. Its limits are those of the final command, so it
            // cannot wind up while the command sits at 0 or at the limit.
            let (lo, hi) = (command - self.current_limit_a, command);
            command -= pi.step_within(flux_wb, flux_command_wb, lo, hi);
        }
        if command.is_finite() {
            command.clamp(0.0, self.current_limit_a)
        } else {
            0.0
        }
    }

    pub fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        if let Some(pi) = &mut self.flux_loop {
            pi.visit_state(f);
        }
    }

    /// The flux loop's break point, if there is a flux loop.
    pub fn flux_tap(&mut self) -> Option<&mut LoopTap> {
        self.flux_loop.as_mut().map(Pid::tap)
    }
}
