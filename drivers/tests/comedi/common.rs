//! Shared by the comedi tests: skip with a printed reason when libcomedi
//! (or its header, or a C compiler) is absent, unless MAGLEV_REQUIRE_COMEDI=1
//! (CI), which turns the skip into a failure.

#![allow(dead_code)]

use std::sync::Arc;

use maglev_drivers::comedi::Comedilib;

pub fn required() -> bool {
    std::env::var("MAGLEV_REQUIRE_COMEDI").is_ok_and(|v| v == "1")
}

/// Prints why the test is skipped, or panics when CI requires it to run.
pub fn skip(why: &str) {
    if required() {
        panic!("MAGLEV_REQUIRE_COMEDI=1 but {why}");
    }
    // Straight to the stderr handle, which libtest does not capture, so the
    // reason shows in a plain `cargo test` run.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED (set MAGLEV_REQUIRE_COMEDI=1 to make this fail): {why}"
    );
}

/// libcomedi, or `None` (after [`skip`]) when it cannot be loaded.
pub fn lib() -> Option<Arc<Comedilib>> {
    match Comedilib::shared() {
        Ok(l) => Some(l),
        Err(e) => {
            skip(&format!("libcomedi is not available: {e}"));
            None
        }
    }
}
