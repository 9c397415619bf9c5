//! maglevd (issue 4). Not written yet: this crate holds no logic until the
//! real-time loop lands.
