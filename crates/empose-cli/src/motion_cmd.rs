//! `empose motion import` and `empose motion info`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::json;

use empose_body::{rotation, BodyModel};
use empose_motion::{Bvh, JointMap, MotionClip, Retargeter, TargetSkeleton};

/// The body model's skeleton as a retarget target (mean shape, T-pose reference).
pub fn target_skeleton(m: &BodyModel) -> TargetSkeleton {
    let reference = match &m.tpose {
        Some(t) => t.iter().map(rotation::exp).collect(),
        // SMPL-family rest poses are T-poses already.
        None => vec![empose_body::Mat3::identity(); m.num_joints()],
    };
    TargetSkeleton {
        names: m.joint_names.clone(),
        parents: m.parents.clone(),
        rest_joints: m.shaped_joints(&vec![0.0; m.shape_dims]),
        reference,
        up_axis: m.up_axis.index(),
    }
}

#[derive(Args)]
pub struct ImportArgs {
    /// BVH files (.bvh or .bvh.gz), or folders searched recursively for them.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output folder (one .npz per input), or a .npz file for a single input.
    #[arg(long)]
    out: PathBuf,
    /// Joint map TOML; default: the built-in map that matches the file's joints.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Output frame rate (SLERP resampling); the training rate is 60.
    #[arg(long, default_value_t = 60.0)]
    fps: f64,
    /// Also write a left/right mirrored copy of each clip (`<name>_mirror.npz`).
    #[arg(long)]
    mirror: bool,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overwrite existing outputs.
    #[arg(long)]
    force: bool,
    /// Keep outputs that already exist and load (continue an interrupted import).
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    #[arg(long)]
    json: bool,
}

/// The BVH files named by the inputs, folders expanded recursively, sorted.
fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
            let path = entry?.path();
            if path.is_dir() {
                walk(&path, out)?;
            } else if is_bvh(&path) {
                out.push(path);
            }
        }
        Ok(())
    }
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let mut found = Vec::new();
            walk(input, &mut found)?;
            found.sort();
            files.extend(found);
        } else {
            files.push(input.clone());
        }
    }
    Ok(files)
}

fn is_bvh(p: &Path) -> bool {
    let name = p.file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default();
    name.ends_with(".bvh") || name.ends_with(".bvh.gz")
}

fn output_path(a: &ImportArgs, input: &Path) -> PathBuf {
    if a.inputs.len() == 1 && !a.inputs[0].is_dir() && a.out.extension().is_some_and(|e| e == "npz") {
        return a.out.clone();
    }
    let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = name.trim_end_matches(".gz").trim_end_matches(".bvh");
    a.out.join(format!("{stem}.npz"))
}

struct Imported {
    input: String,
    output: String,
    frames_in: usize,
    frames_out: usize,
    fps: f64,
    mean_deg: f64,
    max_deg: f64,
}

fn import_one(a: &ImportArgs, input: &Path, target: &TargetSkeleton, map: Option<&JointMap>) -> Result<Imported> {
    let out = output_path(a, input);
    let bvh = Bvh::read(input)?;
    if a.resume {
        if let Ok(done) = MotionClip::read(&out) {
            let [mean_deg, max_deg] = done.retarget_deg.unwrap_or([f64::NAN; 2]);
            return Ok(Imported {
                input: input.display().to_string(),
                output: out.display().to_string(),
                frames_in: bvh.frames(),
                frames_out: done.frames(),
                fps: done.fps,
                mean_deg,
                max_deg,
            });
        }
    }
    let detected;
    let map = match map {
        Some(m) => m,
        None => {
            detected = JointMap::detect(&bvh).with_context(|| {
                format!("{}: no built-in joint map matches its joints; pass --map", input.display())
            })?;
            &detected
        }
    };
    let retargeter = Retargeter::new(&bvh, map, target).with_context(|| input.display().to_string())?;
    let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (clip, quality) = retargeter.run(&bvh, &format!("{name} (joint map {})", map.name));
    let clip = clip.resample(a.fps);
    let mirror_out =
        out.with_file_name(format!("{}_mirror.npz", out.file_stem().map(|s| s.to_string_lossy()).unwrap_or_default()));
    for p in std::iter::once(&out).chain(a.mirror.then_some(&mirror_out)) {
        if p.exists() && !a.force {
            bail!("{} exists; pass --force to overwrite it or --resume to keep it", p.display());
        }
    }
    clip.write(&out)?;
    if a.mirror {
        clip.mirrored().write(&mirror_out)?;
    }
    Ok(Imported {
        input: input.display().to_string(),
        output: out.display().to_string(),
        frames_in: bvh.frames(),
        frames_out: clip.frames(),
        fps: clip.fps,
        mean_deg: quality.mean_deg,
        max_deg: quality.max_deg,
    })
}

pub fn import(a: &ImportArgs) -> Result<()> {
    if !(a.fps > 0.0 && a.fps.is_finite()) {
        bail!("--fps must be positive, found {}", a.fps);
    }
    let model = BodyModel::load_or_default(a.model.as_deref())?;
    let target = target_skeleton(&model);
    let map = a.map.as_deref().map(JointMap::from_file).transpose()?;
    let single_file = a.inputs.len() == 1 && !a.inputs[0].is_dir() && a.out.extension().is_some_and(|e| e == "npz");
    if !single_file {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    }
    let inputs = expand_inputs(&a.inputs)?;
    if inputs.is_empty() {
        bail!("no .bvh or .bvh.gz files in {:?}", a.inputs);
    }
    let bar = ProgressBar::new(inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} clips, {elapsed} elapsed, eta {eta}").expect("template"),
    );
    let start = std::time::Instant::now();
    let results: Vec<Result<Imported>> = inputs
        .par_iter()
        .map(|input| {
            let r = import_one(a, input, &target, map.as_ref());
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let mut ok = Vec::new();
    let mut failed = Vec::new();
    for r in results {
        match r {
            Ok(i) => ok.push(i),
            Err(e) => failed.push(format!("{e:#}")),
        }
    }
    let frames_in: usize = ok.iter().map(|i| i.frames_in).sum();
    if a.json {
        let items: Vec<_> = ok
            .iter()
            .map(|i| json!({"input": i.input, "output": i.output, "frames_in": i.frames_in, "frames_out": i.frames_out, "fps": i.fps,
                           "retarget_mean_deg": i.mean_deg, "retarget_max_deg": i.max_deg}))
            .collect();
        crate::print_json(
            &json!({"imported": items, "failed": failed, "seconds": secs, "frames_per_s": frames_in as f64 / secs}),
        )?;
    } else {
        for i in &ok {
            println!(
                "{} -> {}: {} frames at {:.1} fps, retarget mean {:.2}° max {:.2}°",
                i.input, i.output, i.frames_out, i.fps, i.mean_deg, i.max_deg
            );
        }
        for f in &failed {
            eprintln!("error: {f}");
        }
        eprintln!("{} clips, {frames_in} frames in {secs:.1} s ({:.0} frames/s)", ok.len(), frames_in as f64 / secs);
    }
    // A manifest describes a complete import; a failed one leaves the old manifest alone.
    if !single_file && failed.is_empty() {
        write_manifest(&a.out, &ok)?;
    }
    if !failed.is_empty() {
        bail!("{} of {} inputs failed", failed.len(), inputs.len());
    }
    Ok(())
}

/// `manifest.json` beside the clips: every clip with its content type and split,
/// and clip and frame counts per split.
fn write_manifest(dir: &Path, clips: &[Imported]) -> Result<()> {
    use empose_motion::split::{assign, content_of, Split};
    let names: Vec<(String, String)> = clips
        .iter()
        .map(|c| {
            let name = Path::new(&c.input).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let content = content_of(&name);
            (name, content)
        })
        .collect();
    let splits = assign(&names);
    let entries: Vec<_> = clips
        .iter()
        .zip(&names)
        .zip(&splits)
        .map(|((c, (name, content)), s)| {
            let file = Path::new(&c.output).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            json!({"file": file, "source": name, "content": content, "split": s, "frames": c.frames_out, "fps": c.fps,
                   "retarget_mean_deg": c.mean_deg, "retarget_max_deg": c.max_deg})
        })
        .collect();
    let summary = |want: Split| {
        let (n, f) = clips
            .iter()
            .zip(&splits)
            .filter(|(_, s)| **s == want)
            .fold((0, 0), |(n, f), (c, _)| (n + 1, f + c.frames_out));
        json!({"clips": n, "frames": f})
    };
    let manifest = json!({
        "clips": entries,
        "splits": {"train": summary(Split::Train), "validation": summary(Split::Validation), "test": summary(Split::Test)},
        "split_rule": "FNV-1a hash of the source file name: 80/10/10, then every content type with 3+ clips gets a validation and a test clip",
    });
    let path = dir.join("manifest.json");
    let tmp = dir.join("manifest.json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&manifest)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

pub fn info(path: &Path, json_out: bool) -> Result<()> {
    let clip = MotionClip::read(path)?;
    if json_out {
        return crate::print_json(
            &json!({"frames": clip.frames(), "fps": clip.fps, "duration_s": clip.duration_s(), "joints": clip.joints(), "source": clip.source}),
        );
    }
    println!(
        "{}: {} frames at {} fps ({:.2} s), {} joints, source: {}",
        path.display(),
        clip.frames(),
        clip.fps,
        clip.duration_s(),
        clip.joints(),
        clip.source
    );
    Ok(())
}

#[derive(Args)]
pub struct ExportArgs {
    /// Motion clip .npz.
    file: PathBuf,
    /// Output: a .bvh file, or a folder for OBJ frames (with --obj-every).
    #[arg(long)]
    out: PathBuf,
    /// Write every Nth frame as an OBJ (body + sensor boxes) into the --out folder instead of BVH.
    #[arg(long)]
    obj_every: Option<usize>,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overwrite existing outputs.
    #[arg(long)]
    force: bool,
}

/// The clip's frame `f` as a body pose.
pub fn clip_pose(m: &BodyModel, clip: &MotionClip, f: usize) -> empose_body::Pose {
    empose_body::Pose::from_parts(m, clip.frame(f), clip.trans[f], &clip.betas)
}

pub fn export(a: &ExportArgs) -> Result<()> {
    let m = BodyModel::load_or_default(a.model.as_deref())?;
    let clip = MotionClip::read(&a.file)?;
    if clip.joint_names != m.joint_names {
        bail!(
            "{}: the clip's joints are not the body model's ({} vs {})",
            a.file.display(),
            clip.joints(),
            m.num_joints()
        );
    }
    if let Some(every) = a.obj_every {
        if every == 0 {
            bail!("--obj-every must be at least 1");
        }
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        let rig = empose_sensors::SensorRig::new(&m, &empose_sensors::Placement::preset("12", &m)?)?;
        let mut st = empose_sensors::RigState::default();
        for f in (0..clip.frames()).step_by(every) {
            let path = a.out.join(format!("frame_{f:05}.obj"));
            if path.exists() && !a.force {
                bail!("{} exists; pass --force to overwrite it", path.display());
            }
            let pose = clip_pose(&m, &clip, f);
            rig.read(&m, &pose, &[], &mut st);
            crate::body_cmd::write_posed_obj(&m, &pose, &rig, &st.readings, &path)?;
        }
        eprintln!("wrote {} OBJ frames to {}", clip.frames().div_ceil(every), a.out.display());
        return Ok(());
    }
    if a.out.exists() && !a.force {
        bail!("{} exists; pass --force to overwrite it", a.out.display());
    }
    let target = target_skeleton(&m);
    let bvh = empose_motion::bvh_from_clip(&clip, &target.parents, &target.rest_joints);
    let tmp = a.out.with_extension("bvh.tmp");
    std::fs::write(&tmp, bvh.to_text()).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &a.out).with_context(|| format!("writing {}", a.out.display()))?;
    eprintln!("wrote {} ({} frames)", a.out.display(), clip.frames());
    Ok(())
}
