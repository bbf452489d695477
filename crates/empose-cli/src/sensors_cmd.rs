//! `empose sensors show`.

use std::path::Path;

use anyhow::Result;
use serde_json::json;

use empose_body::{BodyModel, Pose};
use empose_sensors::{Placement, RigState, SensorRig};

pub fn show(preset: &str, model: Option<&Path>, json_out: bool) -> Result<()> {
    let m = BodyModel::load_or_default(model)?;
    let rig = SensorRig::new(&m, &Placement::preset(preset, &m)?)?;
    let mut st = RigState::default();
    rig.read(&m, &Pose::rest(&m), &[], &mut st);
    if json_out {
        let sensors: Vec<_> = rig
            .names
            .iter()
            .enumerate()
            .map(|(i, n)| {
                let r = &st.readings[i];
                let rot: Vec<Vec<f64>> = (0..3).map(|a| (0..3).map(|b| r.rotation[(a, b)]).collect()).collect();
                json!({"name": n, "vertex": rig.vertices[i], "neighbor": rig.neighbors[i],
                       "position": [r.position.x, r.position.y, r.position.z], "rotation": rot})
            })
            .collect();
        return crate::print_json(&json!({"model_id": m.id, "sensors": sensors}));
    }
    println!("{} sensors on {} (rest pose, mean shape, zero offsets; metres)", rig.len(), m.id);
    println!("{:18} {:>6} {:>26}   {:>20}", "sensor", "vertex", "position x y z", "normal (sensor z)");
    for (i, n) in rig.names.iter().enumerate() {
        let r = &st.readings[i];
        let z = r.rotation.column(2);
        println!(
            "{n:18} {:>6} {:>8.3} {:>8.3} {:>8.3}   {:>6.2} {:>6.2} {:>6.2}",
            rig.vertices[i], r.position.x, r.position.y, r.position.z, z.x, z.y, z.z
        );
    }
    Ok(())
}

/// `empose sensors subject`: a random plausible subject for the preset's sensors.
pub fn subject(seed: u64, preset: &str, out: &Path, model: Option<&Path>, force: bool) -> Result<()> {
    use rand::SeedableRng;
    empose_io::check_output(out, force)?;
    let m = BodyModel::load_or_default(model)?;
    let names = Placement::preset(preset, &m)?.names();
    let mut subject = empose_sensors::Subject::random(&names, &mut rand::rngs::StdRng::seed_from_u64(seed));
    subject.name = format!("random subject, seed {seed}");
    empose_io::write_bytes(out, subject.to_toml().as_bytes())?;
    eprintln!("wrote {} ({} sensors)", out.display(), names.len());
    Ok(())
}
