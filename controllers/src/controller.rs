//! The one trait every levitation controller implements, and the signal
//! front end they share (filters on the gaps, lasers and Hall sensors).

use crate::filters::{FilterSpec, SignalFilter};
use crate::geometry::Mode;
use crate::pid::LoopTap;
use crate::types::{Commands, Measurements, Setpoints, LATERALS, MAGNETS};

/// A loop of a controller, as the analysis breaks it (`visit_loops`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum LoopId {
    /// The decentralized gap loop of the magnet at this 0-based index.
    Gap(usize),
    /// A centralized modal loop.
    Mode(Mode),
    /// The flux inner loop of the magnet at this 0-based index.
    Flux(usize),
}

impl LoopId {
    /// Whether this is an outer (gap or modal) loop, not a flux inner loop.
    pub fn is_outer(self) -> bool {
        !matches!(self, LoopId::Flux(_))
    }
}

impl std::fmt::Display for LoopId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LoopId::Gap(i) => write!(f, "gap loop of magnet {}", i + 1),
            LoopId::Mode(m) => write!(f, "{} loop", m.name()),
            LoopId::Flux(i) => write!(f, "flux loop of magnet {}", i + 1),
        }
    }
}

/// A levitation controller: decentralized or centralized, with or without
/// the flux inner loop. All state is created by the constructor; `step`
/// neither allocates nor fails.
pub trait Controller: Send {
    /// Starts from rest at the measurements: filters settled on them, loop
    /// references at the measured values (so the references ramp from
    /// there to the setpoints, Sec. 4.6.3), integrators empty.
    fn reset(&mut self, m: &Measurements, sp: &Setpoints);
    /// One control period: the current commands for these measurements.
    fn step(&mut self, m: &Measurements, sp: &Setpoints) -> Commands;
    /// Which magnets this controller drives.
    fn active(&self) -> [bool; MAGNETS];
    /// Whether the flux inner loop is on.
    fn has_flux_loop(&self) -> bool;
    /// Part of magnet `i` (0-based) is lost for the rest of the run
    /// ([`Loss`]); the controller goes on without it from the next step.
    /// No allocation: what it needs is worked out at construction.
    fn lose(&mut self, i: usize, loss: Loss);
    /// The flux inner loop off for the rest of the run: each magnet's
    /// current comes from the force law alone. No allocation.
    fn drop_flux_loop(&mut self);
    /// Visits every state variable in a fixed order. The linear analysis
    /// uses it to linearize the very code that runs (`analysis`).
    fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64));
    /// Visits the break point of every loop (outer loops, then flux loops,
    /// in a fixed order): the analysis reads each loop's output there and
    /// injects a signal, to take the margins of one loop with the others
    /// closed and the root loci over a gain on the outer loops.
    fn visit_loops(&mut self, f: &mut dyn FnMut(LoopId, &mut LoopTap));
}

/// What of a magnet a controller can no longer use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loss {
    /// Its coil or amplifier (dead, open, or de-energized by the
    /// interlocks): its command is zero and the others carry its share.
    Actuator,
    /// Its gap reading (out of band, stuck or indicted): held at its last
    /// value, and left out of any fit of the modes.
    GapReading,
    /// Its Hall reading: its flux inner loop, if any, is off.
    FluxReading,
}

/// The filter chains of every measured signal the laws use.
#[derive(Debug, Clone)]
pub(crate) struct FrontEnd {
    gap: [SignalFilter; MAGNETS],
    lateral: [SignalFilter; LATERALS],
    flux: [SignalFilter; MAGNETS],
    /// Filtered gap (m), lateral reading (m) and flux (Wb, Eq. 2.56).
    pub gap_m: [f64; MAGNETS],
    pub lateral_m: [f64; LATERALS],
    pub flux_wb: [f64; MAGNETS],
    pole_area_m2: f64,
}

impl FrontEnd {
    pub fn new(
        gap: &FilterSpec,
        lateral: &FilterSpec,
        flux: &FilterSpec,
        pole_area_m2: f64,
        sample_s: f64,
    ) -> Self {
        Self {
            gap: [SignalFilter::new(gap, sample_s); MAGNETS],
            lateral: [SignalFilter::new(lateral, sample_s); LATERALS],
            flux: [SignalFilter::new(flux, sample_s); MAGNETS],
            gap_m: [0.0; MAGNETS],
            lateral_m: [0.0; LATERALS],
            flux_wb: [0.0; MAGNETS],
            pole_area_m2,
        }
    }

    pub fn reset(&mut self, m: &Measurements) {
        for i in 0..MAGNETS {
            let phi = m.flux_density_t[i] * self.pole_area_m2;
            let g = if m.gap_valid[i] && m.gap_m[i].is_finite() {
                m.gap_m[i]
            } else {
                self.gap_m[i]
            };
            let p = if m.flux_valid[i] && phi.is_finite() {
                phi
            } else {
                self.flux_wb[i]
            };
            self.gap[i].settle(g);
            self.flux[i].settle(p);
            self.gap_m[i] = g;
            self.flux_wb[i] = p;
        }
        for l in 0..LATERALS {
            let y = if m.lateral_valid[l] && m.lateral_m[l].is_finite() {
                m.lateral_m[l]
            } else {
                self.lateral_m[l]
            };
            self.lateral[l].settle(y);
            self.lateral_m[l] = y;
        }
    }

    pub fn step(&mut self, m: &Measurements) {
        for i in 0..MAGNETS {
            self.gap_m[i] = self.gap[i].step(m.gap_m[i], m.gap_valid[i]);
            self.flux_wb[i] =
                self.flux[i].step(m.flux_density_t[i] * self.pole_area_m2, m.flux_valid[i]);
        }
        for l in 0..LATERALS {
            self.lateral_m[l] = self.lateral[l].step(m.lateral_m[l], m.lateral_valid[l]);
        }
    }

    pub fn visit_state(&mut self, f: &mut dyn FnMut(&mut f64)) {
        for s in self
            .gap
            .iter_mut()
            .chain(self.lateral.iter_mut())
            .chain(self.flux.iter_mut())
        {
            s.visit_state(f);
        }
        // The held outputs are states too: an invalid sample repeats them.
        for v in self
            .gap_m
            .iter_mut()
            .chain(self.lateral_m.iter_mut())
            .chain(self.flux_wb.iter_mut())
        {
            f(v);
        }
    }
}
