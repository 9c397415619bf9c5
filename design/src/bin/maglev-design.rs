use maglev_calibration::BogieParams;
use maglev_controllers::CONFIGURATIONS;
fn main() {
    let p = BogieParams::odu_bogie().unwrap();
    for name in CONFIGURATIONS {
        let (text, pl) = maglev_design::place::design_shipped(&p, name).unwrap();
        eprintln!("{name}: {} iterations", pl.iterations);
        std::fs::write(maglev_controllers::gain_file_path(name), text).unwrap();
    }
}
