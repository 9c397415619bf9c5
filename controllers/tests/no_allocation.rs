//! `step` allocates nothing: all state is created by the constructor.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use maglev_calibration::{BogieParams, MagnetModel};
use maglev_controllers::{
    build_controller, gain_file_path, GainFile, Measurements, Setpoints, CONFIGURATIONS,
};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn no_configuration_allocates_in_step() {
    let p = BogieParams::odu_bogie().unwrap();
    let magnet = MagnetModel::new(&p.magnet);
    for name in CONFIGURATIONS {
        let path = gain_file_path(name);
        let gains = GainFile::load(&path, &p).unwrap().value;
        let mut c = build_controller(&p, &gains, &path).unwrap();
        let b = magnet.flux_density_t(12.33, 0.01, 0.0);
        let mut m = Measurements::at([0.019; 6], [b; 6]);
        let sp = Setpoints::common_gap(0.010);
        c.reset(&m, &sp);
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        for k in 0..1000 {
            m.gap_m[k % 6] = 0.0185;
            m.gap_valid[3] = k % 7 != 0;
            m.flux_valid[2] = k % 5 != 0;
            std::hint::black_box(c.step(&m, &sp));
        }
        assert_eq!(
            ALLOCATIONS.load(Ordering::SeqCst) - before,
            0,
            "{name} allocated in step"
        );
    }
}
