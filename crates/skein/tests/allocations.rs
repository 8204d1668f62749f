//! The step allocates nothing in steady state: a counting global allocator around 100 steps of
//! a settled jam of 1000 agents (decentralized filter, the spatial grid and Verlet lists) and
//! of the paper's centralized run through its crossing.
//!
//! The steps run inside a two-thread rayon pool. Called from a thread outside any pool, each
//! parallel pass is handed to rayon's global injector, which allocates one block (1.5 kB) per
//! 63 jobs it takes in: rayon's cost, about one allocation in 15 steps, not the step's.

use skein::reference::Shape;
use skein::scenario::{CentreSpec, Scenario};
use skein::sim::{NoObserver, StepOutcome};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Counts allocations and reallocations while `COUNTING` is set.
struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations during `steps` steps of `sc` after `warm` steps, on a worker of a two-thread pool,
/// and the QPs solved in them.
fn allocations(sc: &Scenario, warm: u64, steps: u64) -> (u64, u64) {
    let sys = sc.build().expect("builds");
    let mut st = sys.initial_state();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a pool");
    pool.install(|| {
        for _ in 0..warm {
            assert_eq!(sys.step(&mut st, &mut NoObserver), StepOutcome::Continue);
        }
    });
    let before = sys.summary(&st).qp.solves;
    pool.install(|| {
        ALLOCATIONS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        for _ in 0..steps {
            sys.step(&mut st, &mut NoObserver);
        }
        COUNTING.store(false, Ordering::SeqCst);
    });
    (ALLOCATIONS.load(Ordering::SeqCst), sys.summary(&st).qp.solves - before)
}

/// One test, so that the two cases never count each other's allocations.
#[test]
fn steady_state_steps_allocate_nothing() {
    // A jam of 1000 agents: sphere-swap's filter (decentralized, D_s = 2 m, R = 4 m), the
    // agents on a jittered 3 m lattice and their formation the same lattice shrunk to 1.5 m
    // spacing, so that they press against one another and most agents' rows bind at every
    // step. Warmed up until the jam has settled.
    let mut crowd = skein::builtin::sphere_swap(1000);
    let (p, _, _) = skein::builtin::jittered_swarm(1000, 3.0, 1);
    for (a, p) in crowd.agents.iter_mut().zip(&p) {
        a.p = [p.x, p.y, p.z + 2.0];
    }
    crowd.phases.truncate(1);
    crowd.phases[0].shape = Shape::Offsets { offsets: p.iter().map(|q| [q.x * 0.5, q.y * 0.5, q.z * 0.5]).collect() };
    crowd.phases[0].centre = CentreSpec::constant([0.0, 0.0, 2.0]);
    let (n, crowd_solves) = allocations(&crowd, 1000, 100);
    let paper = Scenario::builtin("paper").expect("built in");
    // Steps 2700 to 2800 of the paper (t = 27 to 28 s): its crossing, where the filter acts
    // at every step.
    let (m, paper_solves) = allocations(&paper, 2700, 100);
    eprintln!("QPs solved in the 100 steps: crowd {crowd_solves}, paper {paper_solves}");
    // The filters really worked in the counted steps: most of the jam's agents, and the
    // paper's joint QP at most steps.
    assert!(crowd_solves >= 100 * 500, "{crowd_solves} QPs in the jam");
    assert!(paper_solves >= 100, "{paper_solves} QPs in the paper's crossing");
    assert_eq!((n, m), (0, 0), "allocations in 100 steps: crowd of 1000 {n}, paper {m}");
}
