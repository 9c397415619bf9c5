//! maglev-tui (issue 8): the operator's terminal screen for `maglevd serve`
//! and the replay of its MCAP logs. [`app`] holds the state (pure, the same
//! for live and replay), [`views`] draw it, [`keys`] map the keys,
//! [`live`] talks to the server, [`replay`] reads a log, [`console`] is the
//! terminal loop. See the crate's README for the keys.

pub mod app;
pub mod console;
pub mod keys;
pub mod live;
pub mod replay;
pub mod views;
