//! `empose demo`: the main job on embedded defaults. For now: the open body model
//! walks through the built-in motion and the 12 virtual sensors are synthesised.

use std::time::Instant;

use std::path::Path;

use anyhow::{Context, Result};
use serde_json::json;

use empose_body::{BodyModel, Mat3, PoseGradient};
use empose_sensors::{LossConfig, Objective, Placement, RigState, SensorRig};

const FPS: f64 = 60.0;
const FRAMES: usize = 240;

pub fn run(json_out: bool, obj_dir: Option<&Path>) -> Result<()> {
    let model = BodyModel::open_default();
    let rig = SensorRig::new(&model, &Placement::preset("12", &model)?)?;
    let poses = crate::walk::walk(&model, FRAMES, FPS);
    let start = Instant::now();
    let readings = rig.read_batch(&model, &poses, &[]);
    let synth_s = start.elapsed().as_secs_f64();

    // Self-check: the ground-truth pose explains its own sensors (L_r = 0, zero gradient).
    let mut st = RigState::default();
    let mut grad = PoseGradient::zeros(&model);
    let mask = vec![true; rig.len()];
    let objective = Objective { model: &model, rig: &rig, offsets: &[], config: LossConfig::default() };
    let self_loss = objective.loss_and_gradient(&poses[FRAMES / 2], &readings[FRAMES / 2], &mask, &mut st, &mut grad);

    if let Some(dir) = obj_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for f in (0..FRAMES).step_by(10) {
            let path = dir.join(format!("frame_{f:04}.obj"));
            crate::body_cmd::write_posed_obj(&model, &poses[f], &rig, &readings[f], &path)?;
        }
        eprintln!("wrote {} OBJ frames to {}", FRAMES.div_ceil(10), dir.display());
    }

    let mut rows = Vec::new();
    for (s, name) in rig.names.iter().enumerate() {
        let path: f64 = readings.windows(2).map(|w| (w[1][s].position - w[0][s].position).norm()).sum();
        let max_speed =
            readings.windows(2).map(|w| (w[1][s].position - w[0][s].position).norm() * FPS).fold(0.0, f64::max);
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
            "motion": "built-in procedural walk",
            "body_model": model.id,
            "frames": FRAMES,
            "fps": FPS,
            "duration_s": FRAMES as f64 / FPS,
            "sensors": sensors,
            "posed_vertices_per_frame": rig.posed_vertex_count(),
            "synthesis_frames_per_s": FRAMES as f64 / synth_s,
            "self_check_loss": self_loss,
        }));
    }
    println!(
        "empose demo: the open body model ({}) walks for {:.1} s at {FPS} fps; 12 virtual EM sensors (Eq. 3-4)",
        model.id,
        FRAMES as f64 / FPS
    );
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
        FRAMES as f64 / synth_s
    );
    println!("self-check: L_r of the true pose against its own sensors = {self_loss:.2e}");
    Ok(())
}
