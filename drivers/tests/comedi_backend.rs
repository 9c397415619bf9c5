//! The comedi backend without boards: a machine without libcomedi or without
//! the device gets one clear sentence, never a panic; a map without the
//! safety lines is refused for a real bogie; the preflight refuses an I/O
//! round trip that does not fit the period; conversions refuse bad input.

#[path = "comedi/common.rs"]
mod common;

use std::path::Path;

use maglev_drivers::channel_map::lab_channel_map_path;
use maglev_drivers::comedi::{
    hw_check, missing_device_nodes, safe_frame, ComediDaq, ComediError, Comedilib, Conversion,
    HwCheckOptions, LinearRange, OpenOptions, Polynomial, RoundTrip,
};
use maglev_drivers::{ChannelMap, MapMode};

const LAB: &str = include_str!("../../calibration/channels/lab-ni-pcimio.toml");
const BENCH: &str = include_str!("../../calibration/channels/comedi-test-vm.toml");

fn bench_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/channels/comedi-test-vm.toml")
}

#[track_caller]
fn one_sentence(e: &dyn std::fmt::Display) -> String {
    let s = e.to_string();
    assert!(!s.contains('\n'), "one line: {s}");
    assert!(s.ends_with('.'), "ends as a sentence: {s}");
    assert!(s.len() < 400, "short: {s}");
    s
}

#[test]
fn a_missing_libcomedi_names_the_package_to_install() {
    let e = Comedilib::load_from(Path::new("/nonexistent/libcomedi.so.0")).unwrap_err();
    assert!(matches!(e, ComediError::LibraryMissing { .. }), "{e:?}");
    let s = one_sentence(&e);
    assert!(
        s.contains("libcomedi0") && s.contains("apt-get install"),
        "{s}"
    );
    assert!(s.contains("/nonexistent/libcomedi.so.0"), "{s}");
}

fn lab_with_missing_node() -> ChannelMap {
    let text = LAB.replace("/dev/comedi0", "/nonexistent/comedi0");
    ChannelMap::from_toml_str(&text, Path::new("map.toml")).unwrap()
}

#[test]
fn a_missing_device_node_is_named_by_open_and_hw_check() {
    let map = lab_with_missing_node();
    assert_eq!(
        missing_device_nodes(&map)[0].1,
        Path::new("/nonexistent/comedi0")
    );
    let open = ComediDaq::open(&map, OpenOptions::default()).unwrap_err();
    let check = hw_check(&map, HwCheckOptions::default()).unwrap_err();
    for e in [open, check] {
        let s = one_sentence(&e);
        match e {
            ComediError::DeviceNodeMissing {
                ref device,
                ref path,
                ref driver,
            } => {
                assert_eq!(driver, "ni_pcimio");
                assert!(s.contains("modprobe ni_pcimio"), "{s}");
                assert_eq!(device, "ai");
                assert_eq!(path, Path::new("/nonexistent/comedi0"));
                assert!(
                    s.contains("/nonexistent/comedi0") && s.contains("`ai`"),
                    "{s}"
                );
            }
            ComediError::LibraryMissing { .. } => {
                common::skip(&format!("libcomedi is absent, so open stops earlier: {s}"))
            }
            other => panic!("unexpected error: {other}"),
        }
    }
}

#[test]
fn the_comedi_test_map_loads_only_in_bench_mode() {
    let e = ChannelMap::from_toml_str(BENCH, Path::new("bench.toml")).unwrap_err();
    assert!(e.to_string().contains("e_stop"), "{e}");
    let map = ChannelMap::load_with(&bench_path(), MapMode::Bench)
        .unwrap()
        .value;
    assert_eq!(map.file.devices.len(), 4);
    assert_eq!(
        map.unmapped_lines,
        ["e_stop", "amplifier_fault", "amplifier_enable", "heartbeat"]
    );
    // The stand-in lines sit on free bits and read as not asserted.
    assert_eq!(map.index.estop.bit, 31);
    assert_eq!(map.index.amplifier_fault.bit, 30);
    assert_eq!(map.index.amplifier_enable.bit, 31);
    assert_eq!(map.index.heartbeat.bit, 30);
    assert!(!map.index.estop.is_asserted(0));
    // Every current monitor shares its board and channel with its command (the loopback).
    for m in 0..6 {
        let i = &map.file.analog_inputs[map.index.current_monitor[m]];
        let o = &map.file.analog_outputs[map.index.current_command[m]];
        assert_eq!((&i.device, i.channel), (&o.device, o.channel));
    }
    let refused = map.require_safety_lines().unwrap_err();
    let s = one_sentence(&refused);
    assert!(
        s.contains("e_stop") && s.contains("heartbeat") && s.contains("bench mode"),
        "{s}"
    );
}

#[test]
fn a_real_bogie_is_never_opened_without_its_safety_lines() {
    let map = ChannelMap::load_with(&bench_path(), MapMode::Bench)
        .unwrap()
        .value;
    // Refused before libcomedi is even loaded, so this holds on any machine.
    let e = ComediDaq::open(&map, OpenOptions::default()).unwrap_err();
    assert!(matches!(e, ComediError::SafetyLinesMissing { .. }), "{e:?}");
    one_sentence(&e);
    let r = hw_check(&map, HwCheckOptions::default());
    match r {
        Ok(report) => assert!(
            !report.passed()
                && report
                    .problems
                    .iter()
                    .any(|p| matches!(p, ComediError::SafetyLinesMissing { .. }))
        ),
        Err(e) => {
            one_sentence(&e);
        }
    }
}

#[test]
fn the_lab_map_has_every_safety_line_in_both_modes() {
    let lab = ChannelMap::lab().unwrap();
    assert!(lab.unmapped_lines.is_empty());
    lab.require_safety_lines().unwrap();
    let bench = ChannelMap::load_with(&lab_channel_map_path(), MapMode::Bench)
        .unwrap()
        .value;
    assert_eq!(bench, lab);
}

#[test]
fn the_safe_frame_deasserts_every_output_line() {
    let lab = ChannelMap::lab().unwrap();
    let f = safe_frame(&lab);
    assert_eq!(f.ao_v, [0.0; 8]);
    assert!(!lab.index.amplifier_enable.is_asserted(f.do_bits));
    assert!(!lab.index.heartbeat.is_asserted(f.do_bits));
    // An active-low enable is driven high to be off.
    let text = LAB.replacen(
        "signal = \"amplifier_enable\"\ndevice = \"ao\"\nsubdevice = 2\nchannel = 0\nactive_high = true",
        "signal = \"amplifier_enable\"\ndevice = \"ao\"\nsubdevice = 2\nchannel = 0\nactive_high = false",
        1,
    );
    let low = ChannelMap::from_toml_str(&text, Path::new("m.toml")).unwrap();
    let f = safe_frame(&low);
    assert_eq!(f.do_bits & 1, 1);
    assert!(!low.index.amplifier_enable.is_asserted(f.do_bits));
}

#[test]
fn preflight_refuses_a_round_trip_that_does_not_fit_the_period() {
    let mut rd: Vec<u64> = (0..1000).map(|i| 10_000 + i).collect();
    let mut wr = rd.clone();
    let mut tk: Vec<u64> = (0..1000u64)
        .map(|i| if i < 980 { 20_000 } else { 70_000 })
        .collect();
    let rt = RoundTrip::from_samples(&mut rd, &mut wr, &mut tk, 2);
    assert_eq!(rt.ticks, 1000);
    assert_eq!(rt.p50_us, 20.0);
    assert_eq!(rt.p99_us, 70.0);
    assert_eq!(rt.max_us, 70.0);
    assert!(rt.fits(100e-6, 0.8));
    assert!(!rt.fits(100e-6, 0.5));
    let e = rt.preflight(100e-6, 0.5).unwrap_err();
    let s = one_sentence(&e);
    assert!(
        s.contains("70.0 us") && s.contains("100.0 us") && s.contains("refusing to arm"),
        "{s}"
    );
    // The max must fit the whole period.
    let mut tk: Vec<u64> = (0..1000u64)
        .map(|i| if i == 0 { 150_000 } else { 10_000 })
        .collect();
    let rt = RoundTrip::from_samples(&mut rd, &mut wr, &mut tk, 2);
    assert!(!rt.fits(100e-6, 0.5));
    assert!(rt.to_string().contains("p99 10.0 us"));
}

#[test]
fn conversions_refuse_bad_input_without_panicking() {
    let r = LinearRange {
        min: -10.0,
        max: 10.0,
        maxdata: 4095,
    };
    assert_eq!(r.from_phys(f64::NAN), None);
    assert_eq!(r.from_phys(f64::INFINITY), None);
    assert_eq!(r.from_phys(-11.0), Some(0));
    assert_eq!(r.from_phys(11.0), Some(4095));
    assert_eq!(r.to_phys(0), -10.0);
    assert_eq!(r.to_phys(4095), 10.0);
    assert!(LinearRange { maxdata: 0, ..r }.to_phys(1).is_nan());
    let p = Polynomial {
        coefficients: [1.0, 2.0, 0.0, 0.0],
        expansion_origin: 0.0,
        order: 9,
    };
    assert!(p.to_physical(3).is_nan());
    assert_eq!(p.from_physical(1.0, 4095), Some(0));
    let q = Polynomial {
        coefficients: [2048.0, 204.75, 0.0, 0.0],
        expansion_origin: 0.0,
        order: 1,
    };
    let c = Conversion::SoftCal { poly: q, range: r };
    assert_eq!(c.to_code(-100.0), Some(0));
    assert_eq!(c.to_code(100.0), Some(4095));
    assert_eq!(c.to_code(f64::NAN), None);
    assert!(c.is_soft_calibrated());
}

#[test]
fn every_error_is_one_sentence() {
    let errors = [
        ComediError::NoChannel {
            signal: "gap_1".into(),
            device: "ai".into(),
            subdevice: 0,
            channel: 70,
            n_channels: 64,
        },
        ComediError::NoRange {
            signal: "gap_1".into(),
            device: "ai".into(),
            subdevice: 0,
            channel: 0,
            range: 9,
            n_ranges: 4,
        },
        ComediError::RangeMismatch {
            signal: "gap_1".into(),
            device: "ai".into(),
            subdevice: 0,
            channel: 0,
            range: 0,
            map_min: -10.0,
            map_max: 10.0,
            board_min: -5.0,
            board_max: 5.0,
            unit: "V",
        },
        ComediError::SubdeviceType {
            signal: "e_stop".into(),
            device: "ai".into(),
            subdevice: 0,
            expected: "a digital input or digital I/O subdevice",
            found: "an analog input subdevice",
        },
        ComediError::DriverMismatch {
            device: "ai".into(),
            path: "/dev/comedi0".into(),
            expected: "ni_pcimio".into(),
            found: "comedi_test".into(),
        },
        ComediError::BadMaxdata {
            signal: "gap_1".into(),
            device: "ai".into(),
            subdevice: 0,
            channel: 0,
            maxdata: 1000,
        },
        ComediError::Io {
            what: "comedi_dio_config(channel 0, output)".into(),
            device: "ao".into(),
            subdevice: 2,
            reason: "Invalid argument".into(),
        },
    ];
    for e in &errors {
        one_sentence(e);
    }
    let s = errors[2].to_string();
    assert!(
        s.contains("gap_1")
            && s.contains("`ai`")
            && s.contains("subdevice 0")
            && s.contains("channel 0")
            && s.contains("-5"),
        "{s}"
    );
}
