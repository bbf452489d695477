//! `empose body info` and `empose body export`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::json;

use empose_body::mesh::{obj_string, write_atomic, ObjGroup};
use empose_body::{pose_body, BodyModel, Pose, Vec3};
use empose_sensors::{Placement, RigState, SensorReading, SensorRig};

pub fn info(model: Option<&Path>, json_out: bool) -> Result<()> {
    let m = BodyModel::load_or_default(model)?;
    let mean = vec![0.0; m.shape_dims];
    let height = m.height(&mean);
    if json_out {
        let joints: Vec<_> = m
            .joint_names
            .iter()
            .zip(&m.parents)
            .map(|(n, p)| json!({"name": n, "parent": p.map(|p| m.joint_names[p].clone())}))
            .collect();
        return crate::print_json(&json!({
            "model_id": m.id,
            "vertices": m.num_vertices(),
            "faces": m.faces.len(),
            "joints": joints,
            "articulated": m.joint_names.iter().zip(&m.articulated).filter(|(_, a)| **a).map(|(n, _)| n.clone()).collect::<Vec<_>>(),
            "shape_dims": m.shape_dims,
            "height_m": height,
            "up_axis": m.up_axis.name(),
            "rest_pose": m.rest_pose,
            "pose_correctives": m.posedirs.is_some(),
        }));
    }
    println!("body model   {}", m.id);
    println!("vertices     {}", m.num_vertices());
    println!("faces        {}", m.faces.len());
    println!("joints       {} ({} articulated)", m.num_joints(), m.articulated.iter().filter(|a| **a).count());
    println!("shape dims   {}", m.shape_dims);
    println!("height       {height:.3} m (rest mesh, mean shape)");
    println!("up axis      +{}", m.up_axis.name().to_uppercase());
    println!("rest pose    {}", m.rest_pose.as_deref().unwrap_or("unknown"));
    println!("correctives  {}", if m.posedirs.is_some() { "yes (posedirs)" } else { "none" });
    println!();
    for (j, name) in m.joint_names.iter().enumerate() {
        let parent = m.parents[j].map(|p| m.joint_names[p].as_str()).unwrap_or("-");
        println!("  {j:2}  {name:18} parent {parent}{}", if m.articulated[j] { "" } else { "  (fixed)" });
    }
    Ok(())
}

#[derive(Args)]
pub struct ExportArgs {
    /// Output .obj file (a .glb with --gltf).
    #[arg(long)]
    out: PathBuf,
    /// Write a glTF binary instead: the skinned mesh at this shape over its
    /// skeleton, the skeleton posed (no sensors; Khronos-validated, opens in Blender).
    #[arg(long)]
    gltf: bool,
    /// Comma-separated shape coefficients beta (missing ones are 0).
    #[arg(long, allow_hyphen_values = true)]
    shape: Option<String>,
    /// Joint rotation as JOINT=rx,ry,rz (axis-angle, radians); repeatable. Root: the root joint's name.
    #[arg(long, allow_hyphen_values = true)]
    pose: Vec<String>,
    /// Start from the model's T-pose instead of its rest pose.
    #[arg(long)]
    tpose: bool,
    /// Sensors to mark: 6, 12, a placement TOML, or none.
    #[arg(long, default_value = "12")]
    sensors: String,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overwrite an existing output file.
    #[arg(long)]
    force: bool,
}

fn parse_floats(s: &str, what: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(|t| match t.trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(anyhow::anyhow!("{what}: '{t}' is not a finite number")),
        })
        .collect()
}

/// The pose an export asks for.
pub fn pose_from_args(m: &BodyModel, shape: Option<&str>, pose: &[String], tpose: bool) -> Result<Pose> {
    let mut p = Pose::rest(m);
    if tpose {
        p.rotations = m.tpose.clone().context("this body model has no T-pose")?;
    }
    if let Some(s) = shape {
        let b = parse_floats(s, "--shape")?;
        if b.len() > m.shape_dims {
            bail!("--shape: {} coefficients given, the model has {}", b.len(), m.shape_dims);
        }
        p.betas[..b.len()].copy_from_slice(&b);
    }
    for entry in pose {
        let (name, vals) =
            entry.split_once('=').with_context(|| format!("--pose '{entry}': expected JOINT=rx,ry,rz"))?;
        let j = m.joint(name).with_context(|| format!("--pose: no joint '{name}' (see `empose body info`)"))?;
        let v = parse_floats(vals, "--pose")?;
        if v.len() != 3 {
            bail!("--pose '{entry}': expected 3 values, found {}", v.len());
        }
        p.rotations[j] = Vec3::new(v[0], v[1], v[2]);
    }
    Ok(p)
}

/// A small box on the skin showing a sensor's frame: long along x, shorter along y, thin along the normal.
pub fn sensor_marker(r: &SensorReading) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let half = [0.012, 0.008, 0.004];
    let centre = r.position + r.rotation.column(2) * half[2];
    let mut v = Vec::with_capacity(8);
    for i in 0..8 {
        let s = |bit: usize| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
        v.push(centre + r.rotation * Vec3::new(s(0) * half[0], s(1) * half[1], s(2) * half[2]));
    }
    // 6 faces, 2 triangles each, counter-clockwise from outside.
    let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let f = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    (v, f)
}

pub fn export(a: &ExportArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    let m = BodyModel::load_or_default(a.model.as_deref())?;
    let pose = pose_from_args(&m, a.shape.as_deref(), &a.pose, a.tpose)?;
    if a.gltf {
        let glb = empose_body::gltf::skinned_glb(&m, &pose.betas, Some(&pose), None);
        empose_io::write_bytes(&a.out, &glb).with_context(|| format!("writing {}", a.out.display()))?;
        eprintln!("wrote {} (skinned mesh, {} vertices, {} joints)", a.out.display(), m.num_vertices(), m.num_joints());
        return Ok(());
    }
    let placement = if a.sensors == "none" {
        Placement { model: None, emitter: None, sensors: Vec::new() }
    } else {
        Placement::preset(&a.sensors, &m)?
    };
    let rig = SensorRig::new(&m, &placement)?;
    let mut st = RigState::default();
    rig.read(&m, &pose, &[], &mut st);
    write_posed_obj(&m, &pose, &rig, &st.readings, &a.out)?;
    eprintln!("wrote {} ({} body vertices, {} sensors)", a.out.display(), m.num_vertices(), rig.len());
    Ok(())
}

/// Writes the posed mesh of `pose` with a box per sensor reading as an OBJ.
pub fn write_posed_obj(
    m: &BodyModel,
    pose: &Pose,
    rig: &SensorRig,
    readings: &[SensorReading],
    out: &Path,
) -> Result<()> {
    let posed = pose_body(m, pose);
    let markers: Vec<_> = readings.iter().map(sensor_marker).collect();
    let names: Vec<String> = rig.names.iter().map(|n| format!("sensor_{n}")).collect();
    let mut groups = vec![ObjGroup { name: "body", vertices: &posed.vertices, faces: &m.faces }];
    for ((v, f), n) in markers.iter().zip(&names) {
        groups.push(ObjGroup { name: n, vertices: v, faces: f });
    }
    let header = format!(
        "empose body export: model {}, metres, +{} up\nbody mesh then one box per sensor (long side = sensor x, normal = sensor z)",
        m.id,
        m.up_axis.name().to_uppercase()
    );
    write_atomic(out, &obj_string(&header, &groups)).with_context(|| format!("writing {}", out.display()))
}
