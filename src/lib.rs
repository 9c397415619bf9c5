//! The root package of the maglev bench workspace. It has no code of its own:
//! its `tests/` directory holds end-to-end tests that drive the workspace's
//! crates together against the simulated bogie.
