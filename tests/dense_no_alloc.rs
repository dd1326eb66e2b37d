//! Checks that the dense interior-point solver never touches the heap once built: cold and
//! warm solves of a QP of the (20,10) MPC's size.

use benthic::control::dense::{DenseIpm, DenseQp, IpmSettings, IpmStatus, RowMatrix, Start};
use nalgebra::{DMatrix, DVector};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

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

#[test]
fn dense_solves_do_not_allocate() {
    // n = 21, m = 88: box rows on every variable plus dense rows, b feasible at z0 = 0
    let (n, m) = (21, 88);
    let g = DMatrix::from_fn(n, n, |r, c| ((r * 7 + c * 3) % 11) as f64 / 11.0 - 0.5);
    let p = &g * g.transpose() + DMatrix::identity(n, n);
    let q = DVector::from_fn(n, |i, _| (i as f64 * 0.7).sin() * 5.0);
    let a = DMatrix::from_fn(m, n, |r, c| {
        if r < 2 * n {
            if r % n == c {
                if r < n { 1.0 } else { -1.0 }
            } else {
                0.0
            }
        } else {
            ((r * 5 + c * 13) % 17) as f64 / 17.0 - 0.5
        }
    });
    let b = DVector::from_fn(m, |i, _| if i < 2 * n { 0.3 } else { 0.2 });
    let qp = DenseQp {
        p,
        q,
        a: RowMatrix::from_dense(&a),
        b,
    };
    let mut ipm = DenseIpm::new(n, m, IpmSettings::default());
    let z = DVector::zeros(n);
    let l = DVector::from_element(m, 0.5);
    COUNTING.with(|c| c.set(true));
    let cold = ipm.solve(&qp, Start::Cold);
    let warm = ipm.solve(
        &qp,
        Start::Warm {
            z: &z,
            lambda: Some(&l),
        },
    );
    COUNTING.with(|c| c.set(false));
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed), 0);
    assert_eq!(cold.status, IpmStatus::Optimal, "{cold:?}");
    assert_eq!(warm.status, IpmStatus::Optimal, "{warm:?}");
}
