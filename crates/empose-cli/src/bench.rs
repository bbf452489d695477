//! `empose bench body`: frames/s of L_r + gradient (Eq. 6) for 12 sensors, in
//! full and as the estimator runs it; `empose bench em`: EM simulation speed.

use std::time::Instant;

use anyhow::Result;
use rayon::prelude::*;
use serde_json::json;

use empose_body::{rotation, BodyModel, Pose, PoseGradient, Vec3};
use empose_model::gradient::{LgdGradient, Scratch};
use empose_model::ParamLayout;
use empose_sensors::{LossConfig, Objective, Placement, RigState, SensorRig};

fn jitter(pose: &Pose, k: usize) -> Pose {
    let mut p = pose.clone();
    for (j, r) in p.rotations.iter_mut().enumerate() {
        let s = ((k * 31 + j * 7) % 13) as f64 / 13.0 - 0.5;
        *r += Vec3::new(0.1 * s, -0.05 * s, 0.08 * s);
    }
    p.betas.iter_mut().enumerate().for_each(|(i, b)| *b = 0.1 * ((i + k) % 5) as f64);
    p
}

/// Frames/s of `frame` (one L_r + gradient, returning the loss) over every
/// frame index on `threads` threads, each with its own `scratch`.
fn pass<S: Send>(
    frames: usize,
    threads: usize,
    scratch: impl Fn() -> S + Sync + Send,
    frame: impl Fn(&mut S, usize) -> f64 + Sync + Send,
) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    let start = Instant::now();
    let total: f64 = pool.install(|| (0..frames).into_par_iter().with_min_len(256).map_init(&scratch, &frame).sum());
    let secs = start.elapsed().as_secs_f64();
    assert!(total.is_finite());
    frames as f64 / secs
}

/// One- and all-thread figures of one benchmarked path.
struct Path {
    one: Passes,
    many: Passes,
}

impl Path {
    fn run<S: Send>(
        frames: usize,
        scratch: impl Fn() -> S + Sync + Send,
        frame: impl Fn(&mut S, usize) -> f64 + Sync + Send,
    ) -> Self {
        pass(frames, 1, &scratch, &frame); // warm-up
        let one = Passes::run(PASSES, || pass(frames, 1, &scratch, &frame));
        let many = Passes::run(PASSES, || pass(frames, rayon::current_num_threads(), &scratch, &frame));
        Self { one, many }
    }

    fn json(&self) -> serde_json::Value {
        json!({
            "single_thread_frames_per_s": self.one.best,
            "single_thread_frames_per_s_median": self.one.median,
            "all_threads_frames_per_s": self.many.best,
            "all_threads_frames_per_s_median": self.many.median,
            "single_thread_us_per_frame": 1e6 / self.one.best,
        })
    }

    fn print(&self, label: &str) {
        let all = rayon::current_num_threads();
        println!("{label}:");
        let (one, many) = (&self.one, &self.many);
        println!("  1 thread   {:>10.0} ({:.0}) frames/s  ({:.2} us/frame)", one.best, one.median, 1e6 / one.best);
        println!("  {all} threads  {:>10.0} ({:.0}) frames/s", many.best, many.median);
    }
}

pub fn body(frames: usize, json_out: bool) -> Result<()> {
    let model = BodyModel::open_default();
    let rig = SensorRig::new(&model, &Placement::preset("12", &model)?)?;
    let clip = crate::demo::demo_clip();
    let base: Vec<Pose> = (0..clip.frames()).map(|f| crate::motion_cmd::clip_pose(&model, &clip, f)).collect();
    let poses: Vec<Pose> = (0..frames).map(|k| jitter(&base[k % base.len()], k)).collect();
    // Measurements from slightly different poses, so residuals are non-zero.
    let others: Vec<Pose> = poses
        .iter()
        .map(|p| {
            let mut q = p.clone();
            q.rotations[0] =
                rotation::log(&(rotation::exp(&Vec3::new(0.02, 0.01, 0.0)) * rotation::exp(&q.rotations[0])));
            q
        })
        .collect();
    let measured = rig.read_batch(&model, &others, &[]);
    let mask = vec![true; rig.len()];
    // L_r (squared) and its gradient in every parameter of Omega, translation included.
    let objective = Objective { model: &model, rig: &rig, offsets: &[], config: LossConfig::default() };
    let full = Path::run(
        frames,
        || (RigState::default(), PoseGradient::zeros(&model)),
        |(st, g), k| objective.loss_and_gradient(&poses[k], &measured[k], &mask, st, g),
    );
    // What the estimator runs per LGD step: the authors' Euclidean L_r at the
    // aligning translation, its gradient in the network's layout.
    let layout = ParamLayout::articulated(&model);
    let gradient = LgdGradient::new(&model, &rig, LossConfig::authors(), &layout);
    let params: Vec<Vec<f32>> = poses.iter().map(|p| layout.from_pose(p)).collect();
    let lgd = Path::run(
        frames,
        || (Scratch::default(), vec![0f32; layout.len()]),
        |(scratch, out), k| gradient.evaluate(&params[k], &measured[k], &mask, scratch, out).0,
    );
    let (full_label, lgd_label) = (
        "L_r (squared) + gradient in all of Omega",
        "the estimator's LGD gradient input (Euclidean L_r at the aligning translation)",
    );
    if json_out {
        return crate::print_json(&json!({
            "benchmark": "L_r + gradient, 12 sensors, open body model",
            "frames": frames,
            "passes": PASSES,
            "threads": rayon::current_num_threads(),
            "posed_vertices_per_frame": rig.posed_vertex_count(),
            "full": {"path": full_label, "figures": full.json()},
            "estimator": {"path": lgd_label, "figures": lgd.json()},
        }));
    }
    println!(
        "12 sensors ({} posed vertices per frame), {frames} distinct frames, best (median) of {PASSES} passes:",
        rig.posed_vertex_count()
    );
    full.print(full_label);
    lgd.print(lgd_label);
    Ok(())
}

/// Timed passes per thread count.
const PASSES: usize = 7;

/// Best and median of repeated frames/s measurements.
struct Passes {
    best: f64,
    median: f64,
}

impl Passes {
    fn run(n: usize, mut once: impl FnMut() -> f64) -> Self {
        let mut v: Vec<f64> = (0..n).map(|_| once()).collect();
        v.sort_by(f64::total_cmp);
        Self { best: v[n - 1], median: v[n / 2] }
    }
}

/// Simulation speed: the demo clip through the EM tracker (12 sensors, 120 Hz,
/// noise, drops, solver), one thread, no file I/O.
pub fn em(json_out: bool) -> Result<()> {
    let model = BodyModel::open_default();
    let clip = crate::demo::demo_clip();
    let mut placement = Placement::preset("12", &model)?;
    let emitter = placement.emitter.clone().expect("the open model's table names the emitter");
    placement.sensors.push(empose_sensors::SensorSpec {
        name: "emitter".into(),
        vertex: emitter.vertex,
        neighbor: emitter.neighbor,
    });
    let rig = SensorRig::new(&model, &placement)?;
    let config = empose_em::EmConfig::default();
    let duration = (clip.frames() - 1) as f64 / clip.fps;
    let mut st = RigState::default();
    let mut pose = Pose::rest(&model);
    let prior = vec![Vec3::new(0.0, 1.0, 0.0); 12];
    let mut run = || {
        let start = Instant::now();
        let sim = empose_em::simulate(&config, duration, 60.0, &prior, 1, |t, world| {
            let (r, tr) = clip.sample(t);
            pose.rotations.copy_from_slice(&r);
            pose.trans = tr;
            rig.read(&model, &pose, &[], &mut st);
            world.copy_from_slice(&st.readings[..12]);
            st.readings[12]
        });
        assert!(!sim.mask.is_empty());
        start.elapsed().as_secs_f64()
    };
    run();
    let secs = (0..3).map(|_| run()).fold(f64::INFINITY, f64::min);
    let factor = duration / secs;
    if json_out {
        return crate::print_json(
            &json!({"benchmark": "EM simulation incl. solver, 12 sensors at 120 Hz, one thread", "seconds_of_motion": duration, "seconds": secs, "times_real_time": factor}),
        );
    }
    println!("EM simulation, 12 sensors at 120 Hz (one thread): {duration:.1} s of motion in {secs:.3} s = {factor:.0}x real time");
    Ok(())
}
