//! The comedi backend against the real comedi kernel stack: boots Debian's
//! stock kernel in qemu with the comedi_test board and runs
//! `maglev-comedi-check vm-selftest` inside it (drivers/vm/run-comedi-vm.sh).
//! It needs root, Debian's archive and about 20 s, so it runs only when
//! MAGLEV_COMEDI_VM=1 (CI sets it) and says so when skipped.

use std::io::Write;
use std::path::Path;
use std::process::Command;

#[test]
fn the_backend_passes_its_selftest_on_the_comedi_test_board_in_a_vm() {
    if std::env::var("MAGLEV_COMEDI_VM").map_or(true, |v| v != "1") {
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED (set MAGLEV_COMEDI_VM=1 to boot the comedi VM test): it needs root and Debian's archive"
        );
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("vm/run-comedi-vm.sh");
    let out = Command::new("bash")
        .arg(&script)
        .args([
            "--bin",
            env!("CARGO_BIN_EXE_maglev-comedi-check"),
            "--timeout",
            "110",
        ])
        .output()
        .expect("bash runs the VM script");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let pass_line = stdout.lines().find(|l| l.contains("MAGLEV-COMEDI PASS"));
    let _ = writeln!(std::io::stderr(), "{}", pass_line.unwrap_or("no PASS line"));
    assert!(
        out.status.success() && pass_line.is_some(),
        "the comedi VM test failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
}
