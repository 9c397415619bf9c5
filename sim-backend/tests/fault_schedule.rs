//! Fault schedules read from files: kinds, sensors and times as written,
//! in time order; a magnet or sensor out of range is refused by field.

use maglev_sim::{FaultSchedule, InjectedFault, SensorKind};

#[test]
fn a_schedule_file_reads_back_in_time_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("faults.toml");
    std::fs::write(
        &path,
        r#"
[[faults]]
at_s = 5.0
kind = "amplifier_dead"
magnet = 2

[[faults]]
at_s = 4.0
kind = "sensor_drift"
sensor = "gap"
index = 3
v_per_s = 0.5

[[faults]]
at_s = 6.0
kind = "loop_stall"
duration_s = 0.02
"#,
    )
    .unwrap();
    let s = FaultSchedule::load(&path).expect("valid");
    assert_eq!(s.faults.len(), 3);
    assert_eq!(s.faults[0].at_s, 4.0);
    assert_eq!(
        s.faults[0].fault,
        InjectedFault::SensorDrift {
            sensor: SensorKind::Gap,
            index: 3,
            v_per_s: 0.5
        }
    );
    assert_eq!(
        s.faults[1].fault,
        InjectedFault::AmplifierDead { magnet: 2 }
    );
}

#[test]
fn a_magnet_out_of_range_is_refused_by_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("faults.toml");
    std::fs::write(
        &path,
        "[[faults]]\nat_s = 1.0\nkind = \"coil_open\"\nmagnet = 7\n",
    )
    .unwrap();
    let e = FaultSchedule::load(&path).expect_err("refused").to_string();
    assert!(e.contains("faults[0].magnet"), "{e}");
}
