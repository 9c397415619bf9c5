//! maglev-tui (issue 8). Not written yet: this crate holds no logic until the
//! daemon's API lands.
