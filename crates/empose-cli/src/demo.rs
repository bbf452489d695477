//! `empose demo`: the main job on embedded defaults. For now: the open body model
//! walks through the built-in motion and the 12 virtual sensors are synthesised.

use std::time::Instant;

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::json;

use empose_body::{BodyModel, Mat3, Pose, PoseGradient};
use empose_motion::MotionClip;
use empose_sensors::{LossConfig, Objective, Placement, RigState, SensorRig};

/// The demo motion: a Bandai Namco walk (CC BY-NC 4.0, see assets/motion/ATTRIBUTION.md).
const DEMO_CLIP: &[u8] = include_bytes!("../../../assets/motion/demo-walk.npz");

/// The embedded demo clip.
pub fn demo_clip() -> MotionClip {
    let reader =
        empose_npz::NpzReader::from_bytes("<embedded demo-walk.npz>", DEMO_CLIP).expect("embedded clip is an archive");
    MotionClip::from_reader(reader).expect("embedded clip is valid")
}

pub fn run(json_out: bool, obj_dir: Option<&Path>) -> Result<()> {
    let model = BodyModel::open_default();
    let rig = SensorRig::new(&model, &Placement::preset("12", &model)?)?;
    let clip = demo_clip();
    let poses: Vec<Pose> = (0..clip.frames()).map(|f| crate::motion_cmd::clip_pose(&model, &clip, f)).collect();
    let (frames, fps) = (clip.frames(), clip.fps);
    let start = Instant::now();
    let readings = rig.read_batch(&model, &poses, &[]);
    let synth_s = start.elapsed().as_secs_f64();

    // Self-check: the ground-truth pose explains its own sensors (L_r = 0, zero gradient).
    let mut st = RigState::default();
    let mut grad = PoseGradient::zeros(&model);
    let mask = vec![true; rig.len()];
    let objective = Objective { model: &model, rig: &rig, offsets: &[], config: LossConfig::default() };
    let self_loss = objective.loss_and_gradient(&poses[frames / 2], &readings[frames / 2], &mask, &mut st, &mut grad);

    if let Some(dir) = obj_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for f in (0..frames).step_by(10) {
            let path = dir.join(format!("frame_{f:04}.obj"));
            crate::body_cmd::write_posed_obj(&model, &poses[f], &rig, &readings[f], &path)?;
        }
        eprintln!("wrote {} OBJ frames to {}", frames.div_ceil(10), dir.display());
    }

    let mut rows = Vec::new();
    for (s, name) in rig.names.iter().enumerate() {
        let path: f64 = readings.windows(2).map(|w| (w[1][s].position - w[0][s].position).norm()).sum();
        let max_speed =
            readings.windows(2).map(|w| (w[1][s].position - w[0][s].position).norm() * fps).fold(0.0, f64::max);
        let first: Mat3 = readings[0][s].rotation;
        let rot_range = readings
            .iter()
            .map(|r| empose_body::rotation::log(&(first.transpose() * r[s].rotation)).norm().to_degrees())
            .fold(0.0, f64::max);
        let p = readings[0][s].position;
        rows.push((name.clone(), rig.vertices[s], p, path, max_speed, rot_range));
    }
    if json_out {
        let sensors: Vec<_> = rows
            .iter()
            .map(|(n, v, p, path, speed, rot)| json!({"name": n, "vertex": v, "start_position": [p.x, p.y, p.z], "path_length_m": path, "max_speed_m_s": speed, "max_rotation_deg": rot}))
            .collect();
        return crate::print_json(&json!({
            "motion": clip.source,
            "body_model": model.id,
            "frames": frames,
            "fps": fps,
            "duration_s": frames as f64 / fps,
            "sensors": sensors,
            "posed_vertices_per_frame": rig.posed_vertex_count(),
            "synthesis_frames_per_s": frames as f64 / synth_s,
            "self_check_loss": self_loss,
        }));
    }
    println!(
        "empose demo: the open body model ({}) performs {} ({:.1} s at {fps} fps); 12 virtual EM sensors (Eq. 3-4)",
        model.id,
        clip.source,
        frames as f64 / fps
    );
    println!("motion: Bandai Namco Research Motion Dataset 2 (CC BY-NC 4.0), see assets/motion/ATTRIBUTION.md");
    println!();
    println!(
        "{:18} {:>6}  {:>22}  {:>9}  {:>10}  {:>8}",
        "sensor", "vertex", "start position (m)", "path (m)", "max m/s", "max rot"
    );
    for (n, v, p, path, speed, rot) in &rows {
        println!("{n:18} {v:>6}  {:>6.3} {:>7.3} {:>7.3}  {path:>9.2}  {speed:>10.2}  {rot:>7.1}°", p.x, p.y, p.z);
    }
    println!();
    println!(
        "posed {} of {} mesh vertices per frame; synthesis {:.0} frames/s",
        rig.posed_vertex_count(),
        model.num_vertices(),
        frames as f64 / synth_s
    );
    println!("self-check: L_r of the true pose against its own sensors = {self_loss:.2e}");
    Ok(())
}
