//! Levitation controllers for the ODU bogie (issue 3). Not written yet: this
//! crate holds no logic until the controllers land.
