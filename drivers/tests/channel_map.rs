//! The lab's channel map loads and resolves every signal; bad maps are
//! refused naming the field; digital lines honour their active level.

use std::collections::BTreeSet;
use std::path::Path;

use maglev_calibration::{sha256_hex, FileError};
use maglev_drivers::channel_map::lab_channel_map_path;
use maglev_drivers::{ChannelMap, Line, LATERAL_SENSORS, MAGNETS};
use proptest::prelude::*;

const LAB: &str = include_str!("../../calibration/channels/lab-ni-pcimio.toml");
const ORIGIN: &str = "map.toml";

#[track_caller]
fn edited(from: &str, to: &str) -> String {
    assert_eq!(
        LAB.matches(from).count(),
        1,
        "the edit `{from}` must match the lab map exactly once"
    );
    LAB.replacen(from, to, 1)
}

/// The lab map without the entry that carries `signal`.
#[track_caller]
fn without_signal(signal: &str) -> String {
    let key = format!("signal = \"{signal}\"\n");
    let blocks: Vec<&str> = LAB.split("\n\n").collect();
    let kept: Vec<&str> = blocks
        .iter()
        .copied()
        .filter(|b| !b.contains(&key))
        .collect();
    assert_eq!(
        kept.len() + 1,
        blocks.len(),
        "exactly one entry carries {signal}"
    );
    kept.join("\n\n")
}

#[track_caller]
fn refused(text: &str) -> FileError {
    match ChannelMap::from_toml_str(text, Path::new(ORIGIN)) {
        Ok(_) => panic!("the edited map was accepted"),
        Err(e) => e,
    }
}

#[track_caller]
fn refuses(text: &str, field: &str, value: &str) -> FileError {
    let e = refused(text);
    assert_eq!(e.file, Path::new(ORIGIN), "{e}");
    assert_eq!(e.field, field, "{e}");
    assert_eq!(e.value, value, "{e}");
    let shown = e.to_string();
    assert!(shown.starts_with(ORIGIN), "{shown}");
    assert!(shown.contains(&format!("`{field}`")), "{shown}");
    assert!(shown.contains(value), "{shown}");
    e
}

/// The text of the analog entry for `signal` up to and including its channel line.
fn entry_head(signal: &str, device: &str, subdevice: u32, channel: u32) -> String {
    format!("signal = \"{signal}\"\ndevice = \"{device}\"\nsubdevice = {subdevice}\nchannel = {channel}\n")
}

#[test]
fn lab_map_loads_with_its_checksum() {
    let path = lab_channel_map_path();
    let loaded = ChannelMap::load(&path).expect("the lab channel map must load");
    assert_eq!(loaded.sha256_hex, sha256_hex(LAB.as_bytes()));
    assert_eq!(loaded.value, ChannelMap::lab().unwrap());
    assert_eq!(
        loaded.value,
        ChannelMap::from_toml_str(LAB, Path::new(ORIGIN)).unwrap()
    );
}

#[test]
fn lab_map_resolves_every_signal_to_its_own_entry() {
    let map = ChannelMap::lab().unwrap();
    let ix = map.index;
    let ai = |k: usize| map.file.analog_inputs[k].signal.as_str();
    for m in 0..MAGNETS {
        let n = m + 1;
        assert_eq!(ai(ix.gap[m]), format!("gap_{n}"));
        assert_eq!(ai(ix.hall[m]), format!("hall_{n}"));
        assert_eq!(ai(ix.accel[m]), format!("accel_{n}"));
        assert_eq!(ai(ix.current_monitor[m]), format!("current_monitor_{n}"));
        assert_eq!(
            map.file.analog_outputs[ix.current_command[m]].signal,
            format!("current_command_{n}")
        );
    }
    for s in 0..LATERAL_SENSORS {
        assert_eq!(ai(ix.lateral[s]), format!("lateral_{}", s + 1));
    }
    // Every analog input is used exactly once.
    let used: BTreeSet<usize> = ix
        .gap
        .iter()
        .chain(&ix.hall)
        .chain(&ix.accel)
        .chain(&ix.current_monitor)
        .chain(&ix.lateral)
        .copied()
        .collect();
    assert_eq!(used.len(), 4 * MAGNETS + LATERAL_SENSORS);
    assert_eq!(used, (0..map.file.analog_inputs.len()).collect());

    let di = |line: Line| map.file.digital_inputs[line.bit as usize].signal;
    let dout = |line: Line| map.file.digital_outputs[line.bit as usize].signal;
    assert_eq!(di(ix.estop).name(), "e_stop");
    assert_eq!(di(ix.amplifier_fault).name(), "amplifier_fault");
    assert_eq!(dout(ix.amplifier_enable).name(), "amplifier_enable");
    assert_eq!(dout(ix.heartbeat).name(), "heartbeat");
    // Fail-safe wiring: e-stop and fault read low when asserted, enable is high-active.
    assert!(!ix.estop.active_high);
    assert!(!ix.amplifier_fault.active_high);
    assert!(ix.amplifier_enable.active_high);
}

#[test]
fn two_entries_on_one_channel_are_refused() {
    let e = refuses(
        &edited(
            &entry_head("gap_2", "ai", 0, 1),
            &entry_head("gap_2", "ai", 0, 0),
        ),
        "analog_inputs[1]",
        "ai/0/0",
    );
    assert!(e.problem.contains("another entry"), "{e}");
    refuses(
        &edited(
            "signal = \"heartbeat\"\ndevice = \"ao\"\nsubdevice = 2\nchannel = 1",
            "signal = \"heartbeat\"\ndevice = \"ao\"\nsubdevice = 2\nchannel = 0",
        ),
        "digital_outputs[1]",
        "ao/2/0",
    );
}

#[test]
fn unknown_signal_names_are_refused() {
    for bad in ["gap_7", "gap_0", "gap_01", "gap_+6", "lateral_3", "gapp_6"] {
        refuses(
            &edited("signal = \"gap_6\"", &format!("signal = \"{bad}\"")),
            "analog_inputs[5].signal",
            bad,
        );
    }
    refuses(
        &edited(
            "signal = \"current_command_6\"",
            "signal = \"current_command_7\"",
        ),
        "analog_outputs[5].signal",
        "current_command_7",
    );
    // Digital signal names are an enum: serde refuses them with the path.
    let e = refused(&edited("signal = \"e_stop\"", "signal = \"estop\""));
    assert_eq!(e.field, "digital_inputs[0].signal", "{e}");
    assert!(e.to_string().contains("estop"), "{e}");
}

#[test]
fn missing_signal_is_refused_naming_it() {
    let e = refuses(&without_signal("gap_6"), "analog_inputs", "gap_6");
    assert!(e.problem.contains("missing"), "{e}");
    refuses(&without_signal("lateral_2"), "analog_inputs", "lateral_2");
    refuses(
        &without_signal("current_command_3"),
        "analog_outputs",
        "current_command_3",
    );
    refuses(&without_signal("e_stop"), "digital_inputs", "e_stop");
    refuses(&without_signal("heartbeat"), "digital_outputs", "heartbeat");
}

#[test]
fn signal_mapped_twice_is_refused() {
    let e = refuses(
        &edited("signal = \"gap_6\"", "signal = \"gap_5\""),
        "analog_inputs",
        "gap_5",
    );
    assert!(e.problem.contains("more than once"), "{e}");
}

#[test]
fn unknown_device_is_refused() {
    refuses(
        &edited(
            &entry_head("gap_3", "ai", 0, 2),
            &entry_head("gap_3", "aj", 0, 2),
        ),
        "analog_inputs[2].device",
        "aj",
    );
    refuses(
        &edited(
            "signal = \"amplifier_fault\"\ndevice = \"ai\"",
            "signal = \"amplifier_fault\"\ndevice = \"dio\"",
        ),
        "digital_inputs[1].device",
        "dio",
    );
}

#[test]
fn two_devices_of_one_name_are_refused() {
    refuses(
        &edited("name = \"ao\"", "name = \"ai\""),
        "devices[1].name",
        "ai",
    );
}

#[test]
fn reversed_range_is_refused() {
    let text = edited(
        &format!(
            "{}range = 0\nrange_v = [-10.0, 10.0]",
            entry_head("hall_1", "ai", 0, 8)
        ),
        &format!(
            "{}range = 0\nrange_v = [10.0, -10.0]",
            entry_head("hall_1", "ai", 0, 8)
        ),
    );
    refuses(&text, "analog_inputs[8].range_v", "[10, -10]");
}

#[test]
fn typo_and_bad_aref_are_refused_with_their_path() {
    let e = refused(&edited(
        &entry_head("gap_1", "ai", 0, 0),
        "signal = \"gap_1\"\ndevice = \"ai\"\nsubdevice = 0\nchanel = 0\n",
    ));
    assert_eq!(e.field, "analog_inputs[0].chanel", "{e}");
    let e = refused(&edited(
        "aref = \"ground\"\nserial = \"AM-001\"",
        "aref = \"single\"\nserial = \"AM-001\"",
    ));
    assert_eq!(e.field, "analog_outputs[0].aref", "{e}");
    assert!(e.to_string().contains("single"), "{e}");
}

#[test]
fn serial_numbers_are_optional() {
    let map =
        ChannelMap::from_toml_str(&edited("serial = \"EC-001\"\n", ""), Path::new(ORIGIN)).unwrap();
    assert_eq!(map.file.analog_inputs[0].serial, None);
    assert_eq!(map.file.analog_inputs[1].serial.as_deref(), Some("EC-002"));
}

#[test]
fn unreadable_map_is_refused_naming_the_file() {
    let path = std::env::temp_dir()
        .join(format!("maglev-drivers-no-such-dir-{}", std::process::id()))
        .join("no-such-map.toml");
    let e = ChannelMap::load(&path).unwrap_err();
    assert_eq!(e.file, path);
    assert_eq!(e.field, "");
    assert!(e.to_string().contains("no-such-map.toml"), "{e}");
    assert!(e.to_string().contains("cannot read the file"), "{e}");
}

#[test]
fn active_low_line_is_asserted_by_a_low_level_and_drives_low() {
    let line = Line {
        bit: 3,
        active_high: false,
    };
    assert!(line.is_asserted(0));
    assert!(line.is_asserted(!(1 << 3)));
    assert!(!line.is_asserted(1 << 3));
    let mut bits = u32::MAX;
    line.drive(&mut bits, true);
    assert_eq!(bits, !(1 << 3));
    line.drive(&mut bits, false);
    assert_eq!(bits, u32::MAX);
}

#[test]
fn active_high_line_is_asserted_by_a_high_level_and_drives_high() {
    let line = Line {
        bit: 31,
        active_high: true,
    };
    assert!(!line.is_asserted(0));
    assert!(line.is_asserted(1 << 31));
    assert!(!line.is_asserted(!(1 << 31)));
    let mut bits = 0;
    line.drive(&mut bits, true);
    assert_eq!(bits, 1 << 31);
    line.drive(&mut bits, false);
    assert_eq!(bits, 0);
}

proptest! {
    #[test]
    fn driving_a_line_sets_only_its_bit_and_reads_back(
        start in any::<u32>(),
        bit in 0u32..32,
        active_high in any::<bool>(),
        asserted in any::<bool>(),
    ) {
        let line = Line { bit, active_high };
        let mut bits = start;
        line.drive(&mut bits, asserted);
        prop_assert_eq!(line.is_asserted(bits), asserted);
        prop_assert_eq!(bits & !(1 << bit), start & !(1 << bit));
    }
}
