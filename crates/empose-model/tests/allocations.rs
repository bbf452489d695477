//! Streaming allocates only the pose it returns: the networks, the LGD steps and
//! the gradient input run in buffers the stream keeps (counted with a counting
//! global allocator around the system one, on the shipped 12-sensor model, N = 4).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use empose_body::{BodyModel, Pose, Vec3};
use empose_model::{rig_for, Estimator};

struct Counting;

thread_local! {
    // Per thread: the test harness's own threads allocate too.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_streamed_frame_allocates_only_its_pose() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models/lgd-rnn-12");
    let est = Estimator::load(&dir, BodyModel::open_default()).unwrap();
    assert_eq!(est.config.sizes.iterations, 4);
    let rig = rig_for(&est.model, &est.config.sensors).unwrap();
    // A body turning and stepping: readings that change every frame.
    let frames: Vec<Vec<_>> = (0..40)
        .map(|f| {
            let mut pose = Pose::rest(&est.model);
            pose.rotations[0] = Vec3::new(0.0, 0.05 * f as f64, 0.0);
            pose.rotations[est.model.joint("LeftUpLeg").unwrap()] = Vec3::new(0.3 * (f as f64 * 0.3).sin(), 0.0, 0.0);
            rig.read_batch(&est.model, std::slice::from_ref(&pose), &[]).remove(0)
        })
        .collect();
    let mask = vec![true; rig.len()];
    // As stored (f16) and in int8, whose kernels quantise their inputs in
    // buffers on the stack.
    for est in [est.clone(), est.int8()] {
        per_frame_allocations(&est, &frames, &mask);
    }
}

fn per_frame_allocations(est: &Estimator, frames: &[Vec<empose_sensors::SensorReading>], mask: &[bool]) {
    let mut stream = est.stream().unwrap();
    let mut poses = Vec::with_capacity(frames.len());
    // Buffers grow on the first frames; count the rest.
    for f in &frames[..5] {
        poses.push(stream.push(f, mask).unwrap());
    }
    let before = allocations();
    for f in &frames[5..] {
        poses.push(stream.push(f, mask).unwrap());
    }
    let per_frame = (allocations() - before) as f64 / (frames.len() - 5) as f64;
    assert!(poses.iter().all(|p| p.rotations.iter().all(|r| r.iter().all(|v| v.is_finite()))));
    // A Pose is two vectors (joint rotations, shape).
    assert!(per_frame <= 2.0, "{}: {per_frame} allocations per streamed frame", est.storage());
}
