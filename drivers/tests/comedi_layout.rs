//! The hand-written bindings (src/comedi/ffi.rs) match Debian's comedilib.h:
//! a C probe (tests/comedi/probe.c) compiled against the header prints every
//! size, offset and constant, and each one is compared with Rust's.

#[path = "comedi/common.rs"]
mod common;

use std::collections::BTreeMap;
use std::mem::{align_of, offset_of, size_of};
use std::path::Path;
use std::process::Command;

use maglev_drivers::comedi::ffi::*;

fn probe() -> Option<BTreeMap<String, i64>> {
    if !Path::new("/usr/include/comedilib.h").exists() {
        common::skip("/usr/include/comedilib.h is missing (apt-get install libcomedi-dev)");
        return None;
    }
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/comedi/probe.c");
    let exe = Path::new(env!("CARGO_TARGET_TMPDIR")).join("comedi-layout-probe");
    let built = Command::new(&cc)
        .arg("-std=c11")
        .arg("-o")
        .arg(&exe)
        .arg(&src)
        .output();
    match built {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "the C probe does not compile against comedilib.h: {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => {
            common::skip(&format!("no C compiler `{cc}`: {e}"));
            return None;
        }
    }
    let out = Command::new(&exe).output().expect("run the probe");
    assert!(out.status.success());
    Some(
        String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| {
                let (k, v) = l.rsplit_once(' ').unwrap();
                (k.to_string(), v.parse().unwrap())
            })
            .collect(),
    )
}

#[test]
fn struct_layouts_and_constants_match_comedilib_h() {
    let Some(c) = probe() else { return };
    let mut checked = 0;
    let mut check = |name: &str, rust: i64| {
        let want = *c
            .get(name)
            .unwrap_or_else(|| panic!("the probe prints no {name}"));
        assert_eq!(
            rust, want,
            "{name}: Rust has {rust}, comedilib.h has {want}"
        );
        checked += 1;
    };
    macro_rules! s {
        ($t:ident) => {
            check(concat!("sizeof_", stringify!($t)), size_of::<$t>() as i64)
        };
    }
    macro_rules! a {
        ($t:ident) => {
            check(concat!("alignof_", stringify!($t)), align_of::<$t>() as i64)
        };
    }
    macro_rules! o {
        ($t:ident, $f:ident) => {
            check(
                concat!("offsetof_", stringify!($t), "_", stringify!($f)),
                offset_of!($t, $f) as i64,
            )
        };
    }
    macro_rules! k {
        ($c:ident) => {
            check(stringify!($c), $c as i64)
        };
    }
    s!(lsampl_t);
    s!(sampl_t);
    s!(comedi_range);
    a!(comedi_range);
    o!(comedi_range, min);
    o!(comedi_range, max);
    o!(comedi_range, unit);
    s!(comedi_insn);
    a!(comedi_insn);
    o!(comedi_insn, insn);
    o!(comedi_insn, n);
    o!(comedi_insn, data);
    o!(comedi_insn, subdev);
    o!(comedi_insn, chanspec);
    o!(comedi_insn, unused);
    s!(comedi_insnlist);
    o!(comedi_insnlist, n_insns);
    o!(comedi_insnlist, insns);
    s!(comedi_cmd);
    a!(comedi_cmd);
    o!(comedi_cmd, subdev);
    o!(comedi_cmd, flags);
    o!(comedi_cmd, start_src);
    o!(comedi_cmd, start_arg);
    o!(comedi_cmd, scan_begin_src);
    o!(comedi_cmd, scan_begin_arg);
    o!(comedi_cmd, convert_src);
    o!(comedi_cmd, convert_arg);
    o!(comedi_cmd, scan_end_src);
    o!(comedi_cmd, scan_end_arg);
    o!(comedi_cmd, stop_src);
    o!(comedi_cmd, stop_arg);
    o!(comedi_cmd, chanlist);
    o!(comedi_cmd, chanlist_len);
    o!(comedi_cmd, data);
    o!(comedi_cmd, data_len);
    s!(comedi_polynomial_t);
    o!(comedi_polynomial_t, coefficients);
    o!(comedi_polynomial_t, expansion_origin);
    o!(comedi_polynomial_t, order);
    k!(COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS);
    k!(COMEDI_OOR_NUMBER);
    k!(COMEDI_OOR_NAN);
    k!(COMEDI_TO_PHYSICAL);
    k!(COMEDI_FROM_PHYSICAL);
    k!(INSN_MASK_WRITE);
    k!(INSN_MASK_READ);
    k!(INSN_MASK_SPECIAL);
    k!(INSN_READ);
    k!(INSN_WRITE);
    k!(INSN_BITS);
    k!(INSN_CONFIG);
    k!(INSN_GTOD);
    k!(AREF_GROUND);
    k!(AREF_COMMON);
    k!(AREF_DIFF);
    k!(AREF_OTHER);
    k!(COMEDI_SUBD_UNUSED);
    k!(COMEDI_SUBD_AI);
    k!(COMEDI_SUBD_AO);
    k!(COMEDI_SUBD_DI);
    k!(COMEDI_SUBD_DO);
    k!(COMEDI_SUBD_DIO);
    k!(COMEDI_SUBD_COUNTER);
    k!(COMEDI_SUBD_TIMER);
    k!(COMEDI_SUBD_MEMORY);
    k!(COMEDI_SUBD_CALIB);
    k!(COMEDI_SUBD_PROC);
    k!(COMEDI_SUBD_SERIAL);
    k!(COMEDI_SUBD_PWM);
    k!(COMEDI_INPUT);
    k!(COMEDI_OUTPUT);
    k!(SDF_BUSY);
    k!(SDF_MAXDATA);
    k!(SDF_RANGETYPE);
    k!(SDF_CMD);
    k!(SDF_SOFT_CALIBRATED);
    k!(SDF_CMD_WRITE);
    k!(SDF_CMD_READ);
    k!(SDF_READABLE);
    k!(SDF_WRITABLE);
    k!(SDF_GROUND);
    k!(SDF_COMMON);
    k!(SDF_DIFF);
    k!(SDF_OTHER);
    k!(SDF_RUNNING);
    k!(SDF_LSAMPL);
    k!(TRIG_NONE);
    k!(TRIG_NOW);
    k!(TRIG_FOLLOW);
    k!(TRIG_TIME);
    k!(TRIG_TIMER);
    k!(TRIG_COUNT);
    k!(TRIG_EXT);
    k!(TRIG_INT);
    k!(CMDF_PRIORITY);
    k!(CMDF_WAKE_EOS);
    check("UNIT_volt", UNIT_VOLT as i64);
    check("UNIT_mA", UNIT_MA as i64);
    check("UNIT_none", UNIT_NONE as i64);
    check("CR_PACK(5, 3, AREF_DIFF)", cr_pack(5, 3, AREF_DIFF) as i64);
    check(
        "CR_PACK(0xffff, 0xff, AREF_OTHER)",
        cr_pack(0xffff, 0xff, AREF_OTHER) as i64,
    );
    check(
        "CR_PACK(17, 0, AREF_GROUND)",
        cr_pack(17, 0, AREF_GROUND) as i64,
    );
    assert_eq!(checked, c.len(), "every value the probe prints is checked");
    println!("{checked} sizes, offsets and constants agree with comedilib.h");
}

#[test]
fn every_bound_symbol_resolves_in_libcomedi() {
    // Comedilib::load_from resolves every function the backend calls.
    if let Some(lib) = common::lib() {
        println!("loaded {}", lib.path().display());
    }
}
