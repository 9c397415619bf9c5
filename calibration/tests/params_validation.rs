//! The parameter file: the shipped one loads, and every validation rule
//! refuses a bad value with an error naming the file, the field and the value.
//!
//! Each bad file is the shipped text with one edit, so a test proves exactly
//! one rule.

use std::path::Path;

use maglev_calibration::params::default_params_path;
use maglev_calibration::{sha256_hex, BogieParams, FileError};

const SHIPPED: &str = include_str!("../bogie/odu-bogie.toml");
const ORIGIN: &str = "test.toml";

/// The shipped text with `from` (which must occur exactly once) replaced.
#[track_caller]
fn edited(from: &str, to: &str) -> String {
    assert_eq!(
        SHIPPED.matches(from).count(),
        1,
        "the edit `{from}` must match the shipped file exactly once"
    );
    SHIPPED.replacen(from, to, 1)
}

#[track_caller]
fn refused(text: &str) -> FileError {
    match BogieParams::from_toml_str(text, Path::new(ORIGIN)) {
        Ok(_) => panic!("the edited file was accepted"),
        Err(e) => e,
    }
}

/// Asserts that the edit is refused naming `field` and `value`, in the
/// error's fields and in its Display.
#[track_caller]
fn refuses(from: &str, to: &str, field: &str, value: &str) -> FileError {
    let e = refused(&edited(from, to));
    assert_eq!(e.file, Path::new(ORIGIN), "{e}");
    assert_eq!(e.field, field, "{e}");
    assert_eq!(e.value, value, "{e}");
    let shown = e.to_string();
    assert!(shown.starts_with(ORIGIN), "{shown}");
    assert!(shown.contains(&format!("`{field}`")), "{shown}");
    assert!(shown.contains(&format!("= {value}")), "{shown}");
    assert!(!e.problem.is_empty());
    e
}

/// Asserts that a serde-level refusal names `field` and that its Display
/// carries every one of `mentions` (the offending value, the key, the line).
#[track_caller]
fn refuses_parsing(text: &str, field: &str, mentions: &[&str]) {
    let e = refused(text);
    assert_eq!(e.file, Path::new(ORIGIN), "{e}");
    assert_eq!(e.field, field, "{e}");
    let shown = e.to_string();
    assert!(shown.starts_with(ORIGIN), "{shown}");
    for m in mentions {
        assert!(shown.contains(m), "`{m}` missing from: {shown}");
    }
}

#[test]
fn shipped_file_loads_validates_and_carries_its_checksum() {
    let path = default_params_path();
    let loaded = BogieParams::load(&path).expect("the shipped parameter file must load");
    assert_eq!(loaded.path, path);
    assert_eq!(loaded.sha256_hex, sha256_hex(SHIPPED.as_bytes()));
    let p = &loaded.value;
    assert_eq!(p.vehicle.mass_kg, 2267.0);
    assert_eq!(p.magnet.count, 6);
    assert_eq!(p.layout.magnets.len(), 6);
    assert_eq!(p.layout.four_magnet_set, vec![1, 2, 5, 6]);
    assert_eq!(p.flexible_modes.modes.len(), 4);
    let from_text = BogieParams::from_toml_str(SHIPPED, Path::new(ORIGIN)).unwrap();
    assert_eq!(&from_text, p);
    assert_eq!(BogieParams::odu_bogie().unwrap(), from_text);
}

#[test]
fn error_display_reads_file_field_value_problem() {
    let e = refuses(
        "nominal_m = 0.010",
        "nominal_m = 0.003",
        "gap.nominal_m",
        "0.003",
    );
    assert_eq!(
        e.to_string(),
        "test.toml: field `gap.nominal_m` = 0.003: must be greater than gap.min_safe_m"
    );
}

#[test]
fn non_positive_or_non_finite_mass_is_refused() {
    for bad in ["0.0", "-2267.0", "nan", "inf"] {
        let shown = match bad {
            "0.0" => "0",
            "-2267.0" => "-2267",
            "nan" => "NaN",
            _ => "inf",
        };
        refuses(
            "mass_kg = 2267.0",
            &format!("mass_kg = {bad}"),
            "vehicle.mass_kg",
            shown,
        );
    }
}

#[test]
fn non_positive_inertia_is_refused() {
    let inertia = "inertia_kg_m2 = { xx = 2955.0, yy = 3842.0, zz = 1207.0 }";
    refuses(
        inertia,
        "inertia_kg_m2 = { xx = 0.0, yy = 3842.0, zz = 1207.0 }",
        "vehicle.inertia_kg_m2.xx",
        "0",
    );
    refuses(
        inertia,
        "inertia_kg_m2 = { xx = 2955.0, yy = -3842.0, zz = 1207.0 }",
        "vehicle.inertia_kg_m2.yy",
        "-3842",
    );
    refuses(
        inertia,
        "inertia_kg_m2 = { xx = 2955.0, yy = 3842.0, zz = 0.0 }",
        "vehicle.inertia_kg_m2.zz",
        "0",
    );
}

#[test]
fn inertia_breaking_the_triangle_inequality_is_refused() {
    refuses(
        "inertia_kg_m2 = { xx = 2955.0, yy = 3842.0, zz = 1207.0 }",
        "inertia_kg_m2 = { xx = 2955.0, yy = 3842.0, zz = 9000.0 }",
        "vehicle.inertia_kg_m2",
        "{ xx = 2955, yy = 3842, zz = 9000 }",
    );
}

#[test]
fn other_non_positive_quantities_are_refused() {
    refuses("turns = 596", "turns = 0", "magnet.turns", "0");
    refuses(
        "coil_resistance_ohm = 1.83",
        "coil_resistance_ohm = -1.83",
        "magnet.coil_resistance_ohm",
        "-1.83",
    );
    refuses(
        "pole_width_m = 0.051",
        "pole_width_m = 0.0",
        "magnet.pole_width_m",
        "0",
    );
    refuses("count = 6", "count = 0", "magnet.count", "0");
    refuses(
        "sample_rate_hz = 10000.0",
        "sample_rate_hz = 0.0",
        "sensors.sample_rate_hz",
        "0",
    );
    refuses(
        "girder_speeds_m_s = [10.0, 20.0, 30.0]",
        "girder_speeds_m_s = [10.0, -20.0, 30.0]",
        "disturbances.girder_speeds_m_s[1]",
        "-20",
    );
    refuses("modes = 5 ", "modes = 0 ", "girder.modes", "0");
}

#[test]
fn a_girder_the_simulator_cannot_carry_or_a_joint_in_the_wrong_unit_is_refused() {
    refuses("modes = 5 ", "modes = 9 ", "girder.modes", "9");
    // A magnet must lie on one span at a time.
    refuses(
        "column_rigid_length_m = 2.0",
        "column_rigid_length_m = 0.2",
        "girder.column_rigid_length_m",
        "0.2",
    );
    // 0.2 mm typed as 0.2 m.
    refuses(
        "joint_step_rms_m = 0.0002",
        "joint_step_rms_m = 0.2",
        "girder.joint_step_rms_m",
        "0.2",
    );
    refuses("roll_modes = 3", "roll_modes = 5", "girder.roll_modes", "5");
    refuses(
        "torsional_rigidity_n_m2 = 1.15e8",
        "torsional_rigidity_n_m2 = -1.15e8",
        "girder.torsional_rigidity_n_m2",
        "-115000000",
    );
}

#[test]
fn gaps_out_of_order_min_safe_nominal_resting_max_safe_are_refused() {
    // Each limit must be strictly beyond the one before it.
    refuses(
        "nominal_m = 0.010",
        "nominal_m = 0.004",
        "gap.nominal_m",
        "0.004",
    );
    refuses(
        "resting_m = 0.019",
        "resting_m = 0.009",
        "gap.resting_m",
        "0.009",
    );
    refuses(
        "resting_m = 0.019",
        "resting_m = 0.010",
        "gap.resting_m",
        "0.01",
    );
    refuses(
        "max_safe_m = 0.022",
        "max_safe_m = 0.019",
        "gap.max_safe_m",
        "0.019",
    );
    refuses(
        "min_safe_m = 0.004",
        "min_safe_m = 0.0",
        "gap.min_safe_m",
        "0",
    );
    refuses(
        "min_safe_m = 0.004",
        "min_safe_m = 0.011",
        "gap.nominal_m",
        "0.01",
    );
}

#[test]
fn four_magnet_set_naming_an_unknown_magnet_is_refused() {
    refuses(
        "four_magnet_set = [1, 2, 5, 6]",
        "four_magnet_set = [1, 2, 5, 7]",
        "layout.four_magnet_set[3]",
        "7",
    );
    refuses(
        "four_magnet_set = [1, 2, 5, 6]",
        "four_magnet_set = [0, 2, 5, 6]",
        "layout.four_magnet_set[0]",
        "0",
    );
}

#[test]
fn four_magnet_set_naming_a_magnet_twice_is_refused() {
    let e = refuses(
        "four_magnet_set = [1, 2, 5, 6]",
        "four_magnet_set = [1, 2, 5, 1]",
        "layout.four_magnet_set[3]",
        "1",
    );
    assert!(e.problem.contains("twice"), "{e}");
}

#[test]
fn four_magnet_set_of_the_wrong_size_is_refused() {
    refuses(
        "four_magnet_set = [1, 2, 5, 6]",
        "four_magnet_set = [1, 2, 5]",
        "layout.four_magnet_set",
        "[1, 2, 5]",
    );
}

#[test]
fn four_magnet_set_on_one_rail_is_refused() {
    // Magnet 2 moved to the left rail between 1 and 3: 1, 2, 3, 5 are all on y > 0.
    let text = edited(
        "{ id = 2, x = 1.20, y = -0.65 }",
        "{ id = 2, x = 0.60, y = 0.65 }",
    );
    let text = text.replacen(
        "four_magnet_set = [1, 2, 5, 6]",
        "four_magnet_set = [1, 2, 3, 5]",
        1,
    );
    let e = refused(&text);
    assert_eq!(e.field, "layout.four_magnet_set", "{e}");
    assert_eq!(e.value, "[1, 2, 3, 5]", "{e}");
}

#[test]
fn magnet_ids_repeated_or_out_of_range_are_refused() {
    refuses(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 1, x = 0.00, y = 0.65 }",
        "layout.magnets[2].id",
        "1",
    );
    refuses(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 9, x = 0.00, y = 0.65 }",
        "layout.magnets[2].id",
        "9",
    );
}

#[test]
fn magnet_list_not_matching_magnet_count_is_refused() {
    refuses("count = 6", "count = 4", "layout.magnets", "6 entries");
}

#[test]
fn magnets_off_the_stations_of_half_base_and_half_track_are_refused() {
    refuses(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 3, x = 0.00, y = 0.60 }",
        "layout.magnets[2].y",
        "0.6",
    );
    refuses(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 3, x = 1.50, y = 0.65 }",
        "layout.magnets[2].x",
        "1.5",
    );
    refuses(
        "half_track_m = 0.65",
        "half_track_m = 0.70",
        "layout.magnets[0].y",
        "0.65",
    );
    // Every magnet inside +-1.3, but none at 1.3: half_base_m does not describe the layout.
    refuses(
        "half_base_m = 1.20",
        "half_base_m = 1.30",
        "layout.half_base_m",
        "1.3",
    );
    refuses(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 3, x = 0.00, y = 0.0 }",
        "layout.magnets[2]",
        "x = 0, y = 0",
    );
}

#[test]
fn two_magnets_at_one_place_are_refused() {
    refuses(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 3, x = 1.20, y = 0.65 }",
        "layout.magnets[2]",
        "x = 1.2, y = 0.65",
    );
}

#[test]
fn mode_shapes_of_the_wrong_length_are_refused() {
    let shape = "shape = [0.007, -0.007, -0.011, 0.011, 0.007, -0.007]";
    refuses(
        shape,
        "shape = [0.007, -0.007, -0.011, 0.011, 0.007]",
        "flexible_modes.modes[2].shape",
        "5 values",
    );
    refuses(
        shape,
        "shape = [0.007, -0.007, -0.011, 0.011, 0.007, -0.007, 0.0]",
        "flexible_modes.modes[2].shape",
        "7 values",
    );
}

#[test]
fn mode_shapes_with_non_finite_values_are_refused() {
    let e = refuses(
        "shape = [0.007, -0.007, -0.011, 0.011, 0.007, -0.007]",
        "shape = [0.007, -0.007, -0.011, nan, 0.007, -0.007]",
        "flexible_modes.modes[2].shape",
        "[0.007, -0.007, -0.011, NaN, 0.007, -0.007]",
    );
    assert!(e.problem.contains("finite"), "{e}");
}

#[test]
fn modes_sharing_a_name_are_refused() {
    refuses(
        "{ name = \"bending_2\",",
        "{ name = \"twist\",",
        "flexible_modes.modes[3].name",
        "twist",
    );
}

#[test]
fn anti_alias_cutoff_at_or_above_nyquist_is_refused() {
    for (bad, shown) in [("5000.0", "5000"), ("6000.0", "6000")] {
        let e = refuses(
            "cutoff_hz = 2500.0",
            &format!("cutoff_hz = {bad}"),
            "sensors.anti_alias_filter.cutoff_hz",
            shown,
        );
        assert!(e.problem.contains("Nyquist"), "{e}");
    }
    refuses(
        "order = 8",
        "order = 7",
        "sensors.anti_alias_filter.order",
        "7",
    );
}

#[test]
fn lateral_sensors_at_one_position_are_refused() {
    refuses(
        "x_m = [1.20, -1.20]",
        "x_m = [1.20, 1.20]",
        "sensors.lateral_sensor.x_m[1]",
        "1.2",
    );
}

#[test]
fn lateral_sensors_off_the_bogie_or_miscounted_are_refused() {
    refuses(
        "x_m = [1.20, -1.20]",
        "x_m = [3.00, -1.20]",
        "sensors.lateral_sensor.x_m[0]",
        "3",
    );
    refuses(
        "x_m = [1.20, -1.20]",
        "x_m = [1.20, nan]",
        "sensors.lateral_sensor.x_m[1]",
        "NaN",
    );
    refuses(
        "x_m = [1.20, -1.20]",
        "x_m = [1.20]",
        "sensors.lateral_sensor.x_m",
        "[1.2]",
    );
}

#[test]
fn sensor_intervals_reversed_or_too_short_are_refused() {
    refuses(
        "range_t = [-1.0, 1.0]",
        "range_t = [1.0, -1.0]",
        "sensors.hall_sensor.range_t",
        "[1, -1]",
    );
    refuses(
        "range_m = [0.0, 0.025]",
        "range_m = [0.0, 0.020]",
        "sensors.gap_sensor.range_m",
        "[0.0, 0.02]",
    );
    refuses(
        "range_m = [0.0, 0.025]",
        "range_m = [0.005, 0.025]",
        "sensors.gap_sensor.range_m",
        "[0.005, 0.025]",
    );
    refuses("adc_bits = 12", "adc_bits = 1", "sensors.adc_bits", "1");
}

#[test]
fn currents_beyond_what_the_amplifier_can_command_or_report_are_refused() {
    refuses(
        "max_peak_current_a = 35.0",
        "max_peak_current_a = 25.0",
        "magnet.max_peak_current_a",
        "25",
    );
    refuses(
        "command_full_scale_a = 40.0",
        "command_full_scale_a = 30.0",
        "amplifier.command_full_scale_a",
        "30",
    );
    refuses(
        "monitor_full_scale_a = 40.0",
        "monitor_full_scale_a = 30.0",
        "amplifier.monitor_full_scale_a",
        "30",
    );
}

#[test]
fn contact_floor_not_below_min_safe_gap_is_refused() {
    refuses(
        "force_floor_gap_m = 0.001",
        "force_floor_gap_m = 0.004",
        "contact.force_floor_gap_m",
        "0.004",
    );
}

#[test]
fn disturbance_ending_before_it_starts_is_refused() {
    refuses(
        "end_s = 20.0, shape",
        "end_s = 7.0, shape",
        "disturbances.wind_gust.end_s",
        "7",
    );
}

#[test]
fn the_first_of_several_problems_is_reported() {
    let text = edited("mass_kg = 2267.0", "mass_kg = -1.0");
    let text = text.replacen("cutoff_hz = 2500.0", "cutoff_hz = 6000.0", 1);
    assert_eq!(refused(&text).field, "vehicle.mass_kg");
}

/// `(line N)` for the 1-based line on which `needle` first occurs in `text`.
#[track_caller]
fn line_mention(text: &str, needle: &str) -> String {
    let at = text.find(needle).expect("the needle is in the text");
    format!("(line {})", text[..at].matches('\n').count() + 1)
}

#[test]
fn unknown_field_from_a_typo_is_refused_with_its_path_and_line() {
    let text = edited("nominal_m = 0.010", "nomnal_m = 0.010");
    refuses_parsing(
        &text,
        "gap.nomnal_m",
        &["unknown field `nomnal_m`", &line_mention(&text, "nomnal_m")],
    );
    let text = edited("cutoff_hz = 2500.0", "cutof_hz = 2500.0");
    refuses_parsing(
        &text,
        "sensors.anti_alias_filter.cutof_hz",
        &["unknown field `cutof_hz`", &line_mention(&text, "cutof_hz")],
    );
    let text = edited("[contact]", "[contakt]");
    refuses_parsing(
        &text,
        "contakt",
        &["unknown field `contakt`", &line_mention(&text, "[contakt]")],
    );
}

#[test]
fn missing_field_is_refused_naming_the_field() {
    // serde reports a missing field at the table that lacks it: the `[gap]` header.
    let text = edited("\nnominal_m = 0.010", "\n#");
    refuses_parsing(
        &text,
        "gap.nominal_m",
        &["missing field `nominal_m`", &line_mention(&text, "[gap]")],
    );
    refuses_parsing(
        &edited("[ride_quality]", "").replacen("comfortable_below_m_s2 = 0.315", "", 1),
        "ride_quality",
        &["missing field `ride_quality`"],
    );
}

#[test]
fn value_of_the_wrong_type_is_refused_naming_field_and_value() {
    let text = edited("nominal_m = 0.010", "nominal_m = \"ten\"");
    refuses_parsing(
        &text,
        "gap.nominal_m",
        &["\"ten\"", "expected f64", &line_mention(&text, "nominal_m")],
    );
    let text = edited(
        "{ id = 3, x = 0.00, y = 0.65 }",
        "{ id = 3, x = \"zero\", y = 0.65 }",
    );
    refuses_parsing(
        &text,
        "layout.magnets[2].x",
        &["\"zero\"", &line_mention(&text, "\"zero\"")],
    );
    refuses_parsing(
        &edited("count = 6", "count = 6.5"),
        "magnet.count",
        &["6.5"],
    );
    refuses_parsing(
        &edited(
            "inductance_model = \"eq2_9_times_eq2_31_lateral_factor\"",
            "inductance_model = \"eq2_31\"",
        ),
        "magnet.inductance_model",
        &["eq2_31"],
    );
}

#[test]
fn text_that_is_not_toml_is_refused_with_its_line() {
    let text = edited("mass_kg = 2267.0", "mass_kg = 2267.0 =");
    refuses_parsing(&text, "", &[&line_mention(&text, "mass_kg")]);
}

#[test]
fn unreadable_file_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-bogie.toml");
    let e = BogieParams::load(&missing).unwrap_err();
    assert_eq!(e.file, missing);
    assert_eq!(e.field, "");
    let shown = e.to_string();
    assert!(shown.contains("no-such-bogie.toml"), "{shown}");
    assert!(shown.contains("cannot read the file"), "{shown}");

    let not_utf8 = dir.path().join("latin1.toml");
    std::fs::write(&not_utf8, b"[vehicle]\nname = \"b\xe9b\xe9\"\n").unwrap();
    let e = BogieParams::load(&not_utf8).unwrap_err();
    assert_eq!(e.file, not_utf8);
    assert!(e.to_string().contains("cannot read the file"), "{e}");
}

#[test]
fn a_file_on_disk_is_validated_not_only_parsed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad-gap.toml");
    std::fs::write(&path, edited("nominal_m = 0.010", "nominal_m = 0.003")).unwrap();
    let e = BogieParams::load(&path).unwrap_err();
    assert_eq!(e.file, path);
    assert_eq!(e.field, "gap.nominal_m");
    assert_eq!(e.value, "0.003");
}

#[test]
fn non_positive_saturation_flux_density_is_refused() {
    refuses(
        "saturation_flux_density_t = 1.6",
        "saturation_flux_density_t = 0.0",
        "magnet.saturation_flux_density_t",
        "0",
    );
}

#[test]
fn gust_edges_longer_than_the_gust_are_refused() {
    refuses(
        "rise_s = 0.25",
        "rise_s = 7.0",
        "disturbances.wind_gust.rise_s",
        "7",
    );
    refuses(
        "rise_s = 0.25",
        "rise_s = 0.0",
        "disturbances.wind_gust.rise_s",
        "0",
    );
}
