//! The server's software e-stop latch, apart from everything else the
//! server keeps: any connection's task trips it the moment it has read an
//! `estop` line (before its admission, see [`super::admission`]), without
//! waiting for the session task, a queue or another client. The latch
//! starts set (`boot`: the daemon starts faulted, SAFETY.md), an `estop`
//! sets it again, and only the operator's `acknowledge` (through the
//! session, which checks control) clears it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use tokio::sync::watch;

use crate::run::RunControl;

/// What set the latch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatchedBy {
    /// The server started: after a crash the bench may have tripped.
    Boot,
    /// A client's `estop`.
    EStop,
}

impl LatchedBy {
    pub fn name(self) -> &'static str {
        match self {
            Self::Boot => "boot",
            Self::EStop => "estop",
        }
    }
}

/// The latch as clients see it (`status`, and the `latch` stream line).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Latch {
    /// `None`: clear (acknowledged).
    pub latched_by: Option<LatchedBy>,
}

impl Latch {
    pub fn latched(&self) -> bool {
        self.latched_by.is_some()
    }
}

/// The latch and the run it stops.
pub struct EStop {
    latched: AtomicBool,
    /// Every change, for the telemetry subscribers ([`super::telemetry::Hub`]).
    state: watch::Sender<Latch>,
    /// The run in progress, once its files are read; the latch is read
    /// after it is set (and set before it is read), so an e-stop and a run
    /// starting at the same time always meet.
    run: Mutex<Option<Arc<RunControl>>>,
}

impl EStop {
    /// Latched at boot.
    pub fn new() -> Self {
        let boot = Latch {
            latched_by: Some(LatchedBy::Boot),
        };
        Self {
            latched: AtomicBool::new(true),
            state: watch::channel(boot).0,
            run: Mutex::new(None),
        }
    }

    fn run_slot(&self) -> std::sync::MutexGuard<'_, Option<Arc<RunControl>>> {
        self.run.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The software e-stop: latches, and stops a run in progress at once
    /// (`Command::EStop`, safe-off). Returns whether a run was stopped.
    pub fn trip(&self) -> bool {
        self.latched.store(true, Ordering::SeqCst);
        let stopped = match self.run_slot().as_ref() {
            Some(c) => {
                c.estop();
                true
            }
            None => false,
        };
        self.state.send_replace(Latch {
            latched_by: Some(LatchedBy::EStop),
        });
        stopped
    }

    /// The operator's acknowledgement (the session checks control first):
    /// clears the latch and relays `Command::Acknowledge` to a run.
    pub fn acknowledge(&self) {
        self.latched.store(false, Ordering::SeqCst);
        if let Some(c) = self.run_slot().as_ref() {
            c.acknowledge();
        }
        self.state.send_replace(Latch { latched_by: None });
    }

    pub fn latch(&self) -> Latch {
        *self.state.borrow()
    }

    pub fn latched(&self) -> bool {
        self.latched.load(Ordering::SeqCst)
    }

    /// Every change from now on (and the present state).
    pub fn watch(&self) -> watch::Receiver<Latch> {
        self.state.subscribe()
    }

    /// A run's control from its start to its end; a latch set while its
    /// files were read stops it at once.
    pub fn set_run(&self, control: Option<Arc<RunControl>>) {
        let mut slot = self.run_slot();
        *slot = control;
        if let Some(c) = slot.as_ref() {
            // `start` is refused while latched: latched now means an
            // e-stop came while the run's files were read.
            if self.latched.load(Ordering::SeqCst) {
                c.estop();
            }
        }
    }
}

impl Default for EStop {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_latch_starts_set_by_boot_trips_a_run_and_clears_only_on_acknowledge() {
        let e = EStop::new();
        assert_eq!(e.latch().latched_by, Some(LatchedBy::Boot));
        assert!(e.latched());
        assert!(!e.trip(), "no run to stop");
        assert_eq!(e.latch().latched_by, Some(LatchedBy::EStop));
        e.acknowledge();
        assert!(!e.latched());
        let run = Arc::new(RunControl::default());
        e.set_run(Some(Arc::clone(&run)));
        assert!(e.trip(), "the run is stopped");
        assert!(run.estop_requested());
    }

    #[test]
    fn a_run_installed_while_latched_by_an_estop_is_stopped_at_once() {
        let e = EStop::new();
        e.acknowledge();
        e.trip();
        let run = Arc::new(RunControl::default());
        e.set_run(Some(Arc::clone(&run)));
        assert!(run.estop_requested());
    }
}
