//! Checks that the pose filter's predict/update path never touches the heap once built.

use benthic::estimate::{
    Channel, EstimatorConfig, EstimatorKind, PoseFilter, PositionSource, UpdateOutcome,
};
use benthic::model::{BodyRates, Pose};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only this test's thread is counted: the harness allocates on its own threads.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// `seconds` of 50 Hz odometry + heading, 1 Hz INS position, a USBL fix every 6 s arriving 5 s
/// late, and some bad inputs. Returns the number of accepted updates.
fn drive(f: &mut PoseFilter, from_s: u64, seconds: u64) -> u64 {
    let rates = BodyRates {
        speed_mps: 1.0,
        yaw_rate_rad_s: 0.05,
    };
    let mut accepted = 0;
    for k in from_s * 50 + 1..=(from_s + seconds) * 50 {
        let t = Duration::from_millis(k * 20);
        f.predict_to(t, rates);
        let truth = f.pose();
        let mut count =
            |o: UpdateOutcome| accepted += u64::from(matches!(o, UpdateOutcome::Accepted { .. }));
        count(f.update_heading(t, truth.heading_rad + 0.001, 0.01));
        if k % 50 == 0 {
            count(f.update_position(PositionSource::Ins, t, truth.x_m + 0.05, truth.y_m, 0.1));
            f.update_position(PositionSource::Ins, t, f64::NAN, 0.0, 0.1);
            f.update_position(PositionSource::Ins, t, truth.x_m + 10.0, truth.y_m, 0.1);
        }
        if k % 300 == 0 {
            count(f.update_position(
                PositionSource::Usbl,
                t - Duration::from_secs(5),
                truth.x_m - 5.0,
                truth.y_m,
                5.0,
            ));
            f.update_position(PositionSource::Usbl, Duration::ZERO, 0.0, 0.0, 5.0);
        }
    }
    accepted
}

#[test]
fn predict_and_update_do_not_allocate() {
    for kind in [EstimatorKind::Kalman, EstimatorKind::Adaptive] {
        let cfg = EstimatorConfig::default();
        let mut f = PoseFilter::new(kind, &cfg, Pose::default(), None, Duration::ZERO).unwrap();
        // Warm up past the history length so the ring is in its steady state.
        drive(&mut f, 0, 30);
        ALLOCATIONS.store(0, Ordering::Relaxed);
        COUNTING.with(|c| c.set(true));
        let accepted = drive(&mut f, 30, 120);
        COUNTING.with(|c| c.set(false));
        assert_eq!(
            ALLOCATIONS.load(Ordering::Relaxed),
            0,
            "{kind:?}: heap allocations in the hot path"
        );
        assert!(accepted > 6000, "{kind:?}: {accepted}");
        assert!(f.stats().usbl.delayed >= 19, "{:?}", f.stats());
        assert!(f.measurement_noise(Channel::Usbl).is_some());
        assert!(f.history_len() <= f.history_capacity());
    }
}
