//! Decentralized control (Sec. 2.7.1, 3.3, 4.6): one PID per active magnet
//! on its own gap, no stagger (Sec. 3.3.1).
//!
//! Each magnet's PID (Eq. 4.24) outputs an acceleration per unit of the
//! mass that magnet carries (Sec. 4.6.4: each PID weighted by the mass
//! distribution): the lift command is `f_i = m_i (g + a_i)`, `a_i =
//! PID(gap_i - gap_c,i)`, with `m_i` the magnet's static mass share. The
//! force law turns it into a current (or a flux, with the inner loop) at
//! the *commanded* gap, which follows the setpoint ramp: the feed-forward
//! of the weight at the gap being commanded, so the lift from the skids
//! has no bump. The gap's measurement is not used inside that conversion:
//! the loop must overcome the magnet's negative spring with its own
//! proportional gain (`kp m_i > |dF/dz|`, Eq. 3.27's Routh condition in
//! the sign of this crate: the error is measured minus command, so a gap
//! that opens raises the lift, the dissertation's "positive feedback").

use crate::actuator::Actuator;
use crate::controller::{Controller, FrontEnd, LoopId, Loss};
use crate::geometry::Geometry;
use crate::pid::{LoopTap, Pid};
use crate::types::{Commands, Measurements, Setpoints, MAGNETS};

pub struct Decentralized {
    geometry: Geometry,
    front: FrontEnd,
    pids: [Pid; MAGNETS],
    actuators: [Actuator; MAGNETS],
}

impl Decentralized {
    pub(crate) fn new(geometry: Geometry, front: FrontEnd, pid: Pid, actuator: Actuator) -> Self {
        Self {
            geometry,
            front,
            pids: [pid; MAGNETS],
            actuators: [actuator; MAGNETS],
        }
    }
}

impl Controller for Decentralized {
    fn reset(&mut self, m: &Measurements, _sp: &Setpoints) {
        self.front.reset(m);
        for i in 0..MAGNETS {
            let g = self.front.gap_m[i];
            self.pids[i].reset(g, g, 0.0);
            self.actuators[i].reset(self.front.flux_wb[i]);
        }
    }

    fn step(&mut self, m: &Measurements, sp: &Setpoints) -> Commands {
        self.front.step(m);
        let mut out = Commands::default();
        let g = &self.geometry;
        for i in 0..MAGNETS {
            if !g.active[i] {
                continue;
            }
            let accel = self.pids[i].step(self.front.gap_m[i], sp.gap_m[i]);
            let force_n = g.mass_share_kg[i] * (g.gravity_m_s2 + accel);
            let gap_c = self.pids[i].effective_reference();
            out.current_command_a[i] = self.actuators[i].current_command_a(
                force_n,
                gap_c,
                g.stagger_m[i],
                self.front.flux_wb[i],
            );
        }
        out
    }

    fn active(&self) -> [bool; MAGNETS] {
        self.geometry.active
    }

    fn has_flux_loop(&self) -> bool {
        (0..MAGNETS).any(|i| self.geometry.active[i] && self.actuators[i].has_flux_loop())
    }

    /// Each PID acts on its own magnet alone, so a lost magnet is only
    /// switched off: its neighbours' gaps open under the extra load and
    /// their integrators take it up (Sec. 4.6's independence of the loops).
    /// The static shares stay as they were: stepping them to the shares of
    /// the magnets left (least norm) on top of what the integrators have
    /// already taken up in the trip's debounce lands the six-magnet files
    /// softer but struck the rail with the flux loop and with three of the
    /// four corners (measured, SAFETY.md "Losing a magnet").
    /// A lost gap reading is held: the magnet's PID then lowers it with
    /// the landing's setpoint. A lost Hall reading turns its flux loop off.
    fn lose(&mut self, i: usize, loss: Loss) {
        if i >= MAGNETS {
            return;
        }
        match loss {
            Loss::Actuator => self.geometry.active[i] = false,
            Loss::GapReading => {}
            Loss::FluxReading => self.actuators[i].drop_flux_loop(),
        }
    }

    fn drop_flux_loop(&mut self) {
        for a in &mut self.actuators {
            a.drop_flux_loop();
        }
    }

    fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        self.front.visit_state(f);
        for i in 0..MAGNETS {
            if self.geometry.active[i] {
                self.pids[i].visit_state(f);
                self.actuators[i].visit_state(f);
            }
        }
    }

    fn visit_loops(&mut self, f: &mut dyn FnMut(LoopId, &mut LoopTap)) {
        for i in self.geometry.active_indices() {
            f(LoopId::Gap(i), self.pids[i].tap());
        }
        for i in self.geometry.active_indices() {
            if let Some(tap) = self.actuators[i].flux_tap() {
                f(LoopId::Flux(i), tap);
            }
        }
    }
}
