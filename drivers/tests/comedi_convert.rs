//! The project's raw <-> volts conversions agree with libcomedi's own:
//! `comedi_to_phys` for every code of a 12-bit and a 16-bit range (bit for
//! bit), `comedi_from_phys` at and around every code and at random volts,
//! and the soft-calibration polynomials with `comedi_to_physical` /
//! `comedi_from_physical`. Skipped (with the reason printed) without
//! libcomedi, unless MAGLEV_REQUIRE_COMEDI=1.

#[path = "comedi/common.rs"]
mod common;

use maglev_drivers::comedi::ffi::{
    comedi_polynomial_t, comedi_range, COMEDI_OOR_NAN, COMEDI_OOR_NUMBER, UNIT_VOLT,
};
use maglev_drivers::comedi::{Comedilib, LinearRange, Polynomial};
use proptest::prelude::*;

const RANGES: [[f64; 2]; 4] = [[-10.0, 10.0], [-5.0, 5.0], [0.0, 10.0], [-0.05, 0.05]];
const MAXDATA: [u32; 2] = [4095, 65535];

fn c_to_phys(lib: &Comedilib, code: u32, r: [f64; 2], maxdata: u32) -> f64 {
    let mut rg = comedi_range {
        min: r[0],
        max: r[1],
        unit: UNIT_VOLT,
    };
    // SAFETY: a valid range struct.
    unsafe { (lib.comedi_to_phys)(code, &mut rg, maxdata) }
}

fn c_from_phys(lib: &Comedilib, v: f64, r: [f64; 2], maxdata: u32) -> u32 {
    let mut rg = comedi_range {
        min: r[0],
        max: r[1],
        unit: UNIT_VOLT,
    };
    // SAFETY: a valid range struct.
    unsafe { (lib.comedi_from_phys)(v, &mut rg, maxdata) }
}

#[test]
fn to_phys_matches_comedi_to_phys_for_every_code_of_12_and_16_bit_ranges() {
    let Some(lib) = common::lib() else { return };
    let mut n = 0u64;
    for maxdata in MAXDATA {
        for r in RANGES {
            let ours = LinearRange {
                min: r[0],
                max: r[1],
                maxdata,
            };
            for code in 0..=maxdata {
                let c = c_to_phys(&lib, code, r, maxdata);
                let o = ours.to_phys(code);
                assert_eq!(
                    o.to_bits(),
                    c.to_bits(),
                    "code {code} of [{}, {}] / {maxdata}: ours {o}, comedi {c}",
                    r[0],
                    r[1]
                );
                n += 1;
            }
        }
    }
    // comedilib's default out-of-range rule gives NaN at the rails; the
    // backend sets COMEDI_OOR_NUMBER, which is what LinearRange follows.
    // SAFETY: plain setter; restored at once.
    unsafe {
        (lib.comedi_set_global_oor_behavior)(COMEDI_OOR_NAN);
        let rail = c_to_phys(&lib, 4095, [-10.0, 10.0], 4095);
        let inside = c_to_phys(&lib, 4094, [-10.0, 10.0], 4095);
        (lib.comedi_set_global_oor_behavior)(COMEDI_OOR_NUMBER);
        assert!(rail.is_nan() && inside.is_finite());
    }
    println!("{n} codes agree bit for bit with comedi_to_phys");
}

#[test]
fn from_phys_matches_comedi_from_phys_at_and_between_every_code() {
    let Some(lib) = common::lib() else { return };
    let mut n = 0u64;
    for maxdata in MAXDATA {
        for r in RANGES {
            let ours = LinearRange {
                min: r[0],
                max: r[1],
                maxdata,
            };
            let step = ours.step_v();
            for code in 0..=maxdata {
                let v0 = ours.to_phys(code);
                for v in [
                    v0,
                    v0 - 0.5 * step,
                    v0 + 0.5 * step,
                    v0 + 0.4999 * step,
                    v0 - 0.5001 * step,
                ] {
                    let c = c_from_phys(&lib, v, r, maxdata);
                    assert_eq!(
                        ours.from_phys(v),
                        Some(c),
                        "{v} V in [{}, {}] / {maxdata}",
                        r[0],
                        r[1]
                    );
                    n += 1;
                }
                // Every code survives the round trip.
                assert_eq!(ours.from_phys(v0), Some(code));
            }
            for v in [r[0] - 1.0, r[1] + 1.0, -1e300, 1e300] {
                assert_eq!(ours.from_phys(v), Some(c_from_phys(&lib, v, r, maxdata)));
            }
        }
    }
    println!("{n} volt values agree with comedi_from_phys");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn from_phys_matches_comedi_at_random_volts(v in -15.0f64..15.0, which in 0usize..8) {
        let Some(lib) = Comedilib::shared().ok() else { return Ok(()) };
        let r = RANGES[which % 4];
        let maxdata = MAXDATA[which / 4];
        let ours = LinearRange { min: r[0], max: r[1], maxdata };
        prop_assert_eq!(ours.from_phys(v), Some(c_from_phys(&lib, v, r, maxdata)));
    }

    #[test]
    fn polynomials_match_comedi_to_and_from_physical(
        c0 in -10.0f64..10.0, c1 in -1e-3f64..1e-3, c2 in -1e-9f64..1e-9, c3 in -1e-14f64..1e-14,
        origin in 0.0f64..65535.0, order in 0u32..4, code in 0u32..=65535, v in -12.0f64..12.0,
    ) {
        let Some(lib) = Comedilib::shared().ok() else { return Ok(()) };
        let p = Polynomial { coefficients: [c0, c1, c2, c3], expansion_origin: origin, order };
        let cp: comedi_polynomial_t = p.into();
        // SAFETY: a valid polynomial struct.
        let (to, from) = unsafe { ((lib.comedi_to_physical)(code, &cp), (lib.comedi_from_physical)(v, &cp)) };
        prop_assert_eq!(p.to_physical(code).to_bits(), to.to_bits());
        // A from-physical polynomial maps volts to codes: scale it so.
        let q = Polynomial { coefficients: [32768.0 + c0 * 100.0, 3276.8 + c1, c2, c3], expansion_origin: 0.0, order };
        let cq: comedi_polynomial_t = q.into();
        // SAFETY: as above.
        let from_q = unsafe { (lib.comedi_from_physical)(v, &cq) };
        let exact = {
            let (mut value, mut term) = (0.0f64, 1.0f64);
            for i in 0..=order as usize { value += q.coefficients[i] * term; term *= v; }
            value.round_ties_even()
        };
        let ours = q.from_physical(v, 65535).unwrap();
        if (0.0..=65535.0).contains(&exact) {
            // Inside the converter: the same code, ties to even as nearbyint.
            prop_assert_eq!(ours, from_q, "volts {} order {}", v, order);
        } else {
            // Outside, comedilib wraps (a negative value becomes a huge
            // code) and never clips; ours clips to 0..=maxdata.
            prop_assert_eq!(ours, if exact < 0.0 { 0 } else { 65535 });
        }
        let _ = from;
    }
}

#[test]
fn the_property_tests_do_not_silently_skip_in_ci() {
    // The proptest bodies above return early without libcomedi; this test
    // makes that absence visible (and fatal under MAGLEV_REQUIRE_COMEDI=1).
    let _ = common::lib();
}
