//! `empose motion import` and `empose motion info`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::json;

use empose_body::BodyModel;
use empose_motion::{
    Bvh, JointAngleCheck, JointLimits, JointMap, LimitsReport, MotionClip, ReferenceCheck, RepairReport, Retargeter,
    TargetSkeleton, TwistRepair,
};
use empose_synth::target_skeleton;

#[derive(Args)]
pub struct ImportArgs {
    /// BVH files (.bvh or .bvh.gz), or folders searched recursively for them.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output folder (one .npz per input), or a .npz file for a single input.
    #[arg(long)]
    out: PathBuf,
    /// Joint map TOML (repeatable): each file takes the one that covers its joints;
    /// default: the built-in maps.
    #[arg(long)]
    map: Vec<PathBuf>,
    /// Anatomical limits TOML; default: the built-in table of the open model.
    #[arg(long)]
    limits: Option<PathBuf>,
    /// Warn about clips whose reference pose is further than this from the T-pose (degrees).
    #[arg(long, default_value_t = 10.0)]
    warn_reference_deg: f64,
    /// Warn about clips with more than this fraction of frames outside the limits.
    #[arg(long, default_value_t = 0.01)]
    warn_outside: f64,
    /// Clips with more than this fraction of frames outside the anatomical limits
    /// are marked `quarantined` in the manifest, and training leaves them out.
    #[arg(long, default_value_t = 0.05)]
    quarantine: f64,
    /// Keep the twists as retargeted: by default twist that joint positions cannot
    /// observe is moved along each limb into the anatomical limits (docs/motion.md).
    #[arg(long)]
    no_twist_repair: bool,
    /// Training sampling weight per frame of a dataset (the input folder's name), e.g. `cmu-iclone=4` (repeatable).
    #[arg(long, value_parser = parse_weight)]
    weight: Vec<(String, f64)>,
    /// Write each file's reference pose, retargeted (one frame), instead of its motion: to look at.
    #[arg(long)]
    reference_pose: bool,
    /// Output frame rate (SLERP resampling); the training rate is 60.
    #[arg(long, default_value_t = 60.0)]
    fps: f64,
    /// Also write a left/right mirrored copy of each clip (`<name>_mirror.npz`).
    #[arg(long)]
    mirror: bool,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// The SMPL or SMPL-H model .npz that AMASS inputs were captured on: its rest
    /// joints (with each file's betas) are the source skeleton when retargeting
    /// onto another --model. Not needed when --model is that model.
    #[arg(long)]
    source_model: Option<PathBuf>,
    /// Overwrite existing outputs.
    #[arg(long)]
    force: bool,
    /// Keep outputs that already exist and load (continue an interrupted import).
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

fn parse_weight(s: &str) -> Result<(String, f64), String> {
    let (name, w) = s.split_once('=').ok_or_else(|| format!("expected DATASET=WEIGHT, found '{s}'"))?;
    let w: f64 = w.parse().map_err(|_| format!("weight of '{name}' is not a number: '{w}'"))?;
    if !(w.is_finite() && w > 0.0) {
        return Err(format!("weight of '{name}' must be positive, found {w}"));
    }
    Ok((name.to_string(), w))
}

/// The BVH files named by the inputs, folders expanded recursively, sorted, each
/// with its dataset (the name of the folder given, or of the file's folder).
fn expand_inputs(inputs: &[PathBuf]) -> Result<Vec<(PathBuf, String)>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
            let path = entry?.path();
            if path.is_dir() {
                walk(&path, out)?;
            } else if is_bvh(&path) || is_amass(&path) {
                out.push(path);
            }
        }
        Ok(())
    }
    let name_of = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let mut found = Vec::new();
            walk(input, &mut found)?;
            found.sort();
            let dataset = name_of(&input.canonicalize().unwrap_or_else(|_| input.clone()));
            files.extend(found.into_iter().map(|f| (f, dataset.clone())));
        } else {
            let dataset = input.parent().and_then(|p| p.canonicalize().ok()).map(|p| name_of(&p)).unwrap_or_default();
            files.push((input.clone(), dataset));
        }
    }
    Ok(files)
}

fn is_bvh(p: &Path) -> bool {
    let name = p.file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default();
    name.ends_with(".bvh") || name.ends_with(".bvh.gz")
}

/// An `.npz` holding an AMASS motion (`poses` and a mocap frame rate): what a
/// folder search takes, so that clips already imported there are not read as input.
fn is_amass(p: &Path) -> bool {
    p.extension().is_some_and(|e| e.eq_ignore_ascii_case("npz"))
        && empose_npz::NpzReader::open(p)
            .is_ok_and(|r| r.has("poses") && (r.has("mocap_framerate") || r.has("mocap_frame_rate")))
}

/// An input: a skeleton animation to retarget, or a clip already on the target skeleton.
enum Source {
    /// A BVH file, or an AMASS file on its SMPL / SMPL-H skeleton.
    Animation(Bvh),
    /// An AMASS file on the target's own skeleton: imported as it is.
    OnTarget(MotionClip),
}

/// Reads an input: a BVH file, or an AMASS file, which becomes a skeleton
/// animation on the rest joints of `source` with the file's betas unless it is
/// on the target's skeleton already.
fn read_source(input: &Path, target: &TargetSkeleton, source: Option<&BodyModel>) -> Result<Source> {
    if is_bvh(input) {
        return Ok(Source::Animation(Bvh::read(input)?));
    }
    if !is_amass(input) {
        bail!("{}: neither a BVH file nor an AMASS .npz (with `poses` and `mocap_framerate`)", input.display());
    }
    let clip = MotionClip::from_amass(input)?;
    if clip.joint_names == target.names {
        return Ok(Source::OnTarget(clip));
    }
    let source = source.with_context(|| {
        format!(
            "{}: an AMASS file on the {}-joint SMPL skeleton; to retarget it onto this model pass the SMPL / SMPL-H model it was captured on (--source-model)",
            input.display(),
            clip.joints()
        )
    })?;
    if source.joint_names != clip.joint_names {
        bail!(
            "{}: its {} joints are not those of --source-model '{}' ({} joints)",
            input.display(),
            clip.joints(),
            source.id,
            source.num_joints()
        );
    }
    let mut betas = vec![0.0; source.shape_dims];
    betas.iter_mut().zip(&clip.betas).for_each(|(b, c)| *b = *c);
    let rest = source.shaped_joints(&betas);
    Ok(Source::Animation(empose_motion::bvh_from_clip(&clip, &source.parents, &rest)))
}

/// Writes a clip (and with `--mirror` its mirror image) to `out`. An existing
/// output needs `--force`, or `--resume` (which reaches here only when the
/// output does not load).
fn write_outputs(a: &ImportArgs, clip: &MotionClip, out: &Path) -> Result<()> {
    let mirror_out =
        out.with_file_name(format!("{}_mirror.npz", out.file_stem().map(|s| s.to_string_lossy()).unwrap_or_default()));
    for p in std::iter::once(out).chain(a.mirror.then_some(mirror_out.as_path())) {
        if p.exists() && !a.force && !a.resume {
            bail!("{} exists; pass --force to overwrite it or --resume to keep it", p.display());
        }
        empose_io::check_output(p, true)?;
    }
    clip.write(out)?;
    if a.mirror {
        clip.mirrored().write(&mirror_out)?;
    }
    Ok(())
}

/// A clip already on the target skeleton: resampled and checked, no retarget.
fn import_as_is(a: &ImportArgs, input: &Path, dataset: &str, cx: &Setup, clip: MotionClip) -> Result<Imported> {
    let out = output_path(a, input);
    let limits = cx.limits.map(|l| l.report_poses(&clip.poses, clip.joints()));
    let written = clip.resample(a.fps);
    let written_outside = outside_frames(cx, &written);
    if !(a.resume && MotionClip::read(&out).is_ok()) {
        write_outputs(a, &written, &out)?;
    }
    Ok(Imported {
        input: input.display().to_string(),
        dataset: dataset.to_string(),
        output: out.display().to_string(),
        map: "as-is".into(),
        frames_in: clip.frames(),
        frames_out: written.frames(),
        fps: written.fps,
        mean_deg: 0.0,
        max_deg: 0.0,
        joint_angles: None,
        reference: ReferenceCheck::default(),
        limits,
        repaired: None,
        written_outside,
    })
}

fn single_file(a: &ImportArgs) -> bool {
    a.inputs.len() == 1 && !a.inputs[0].is_dir() && a.out.extension().is_some_and(|e| e == "npz")
}

fn output_path(a: &ImportArgs, input: &Path) -> PathBuf {
    if single_file(a) {
        return a.out.clone();
    }
    let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let lower = name.to_lowercase();
    let cut = [".bvh.gz", ".bvh", ".npz"].iter().find(|e| lower.ends_with(*e)).map_or(0, |e| e.len());
    let stem = &name[..name.len() - cut];
    a.out.join(format!("{stem}.npz"))
}

struct Imported {
    input: String,
    dataset: String,
    output: String,
    map: String,
    frames_in: usize,
    frames_out: usize,
    fps: f64,
    mean_deg: f64,
    max_deg: f64,
    /// Joint angles against the source's (none for clips taken as they are).
    joint_angles: Option<JointAngleCheck>,
    reference: ReferenceCheck,
    /// Frames outside the limits as retargeted.
    limits: Option<LimitsReport>,
    /// What the twist repair changed, and the frames outside the limits after it.
    repaired: Option<(RepairReport, LimitsReport)>,
    /// The frames outside the limits in the clip as written (at its own rate;
    /// the two checks above read the source's frames).
    written_outside: Option<Vec<[usize; 2]>>,
}

impl Imported {
    fn outside_frac(&self) -> Option<f64> {
        self.limits.as_ref().map(|l| l.outside_frac)
    }

    /// Frames outside the limits in the clip as written (after the twist repair).
    fn written_outside_frac(&self) -> Option<f64> {
        self.repaired.as_ref().map(|r| r.1.outside_frac).or_else(|| self.outside_frac())
    }

    fn quarantined(&self, above: f64) -> bool {
        self.written_outside_frac().is_some_and(|f| f > above)
    }

    /// One line of the text report.
    fn line(&self) -> String {
        format!(
            "{} -> {}: {} frames at {:.1} fps, map {}, bones {:.2}° mean {:.2}° max, joint angles {}, reference {:.1}° ({}), outside limits {}{}",
            self.input,
            self.output,
            self.frames_out,
            self.fps,
            self.map,
            self.mean_deg,
            self.max_deg,
            self.joint_angles.as_ref().map_or("not measured".into(), |j| format!(
                "{:.2}° mean {:.1}° max ({})",
                j.mean_deg, j.max_deg, j.joint
            )),
            self.reference.max_deg,
            self.reference.joint,
            self.outside_frac().map_or("not measured".into(), |f| format!("{:.2}%", 100.0 * f)),
            self.repaired.as_ref().map_or(String::new(), |r| format!(
                " ({:.2}% after twist repair of {:.1}% of frames)",
                100.0 * r.1.outside_frac,
                100.0 * r.0.changed_frac()
            )),
        )
    }

    fn to_json(&self) -> serde_json::Value {
        json!({"input": self.input, "dataset": self.dataset, "output": self.output, "map": self.map,
               "frames_in": self.frames_in, "frames_out": self.frames_out, "fps": self.fps,
               "retarget_mean_deg": self.mean_deg, "retarget_max_deg": self.max_deg,
               "joint_angle_mean_deg": self.joint_angles.as_ref().map(|j| j.mean_deg),
               "joint_angle_max_deg": self.joint_angles.as_ref().map(|j| j.max_deg),
               "joint_angle_joint": self.joint_angles.as_ref().map(|j| j.joint.clone()),
               "reference_max_deg": self.reference.max_deg,
               "reference_joint": (!self.reference.joint.is_empty()).then_some(&self.reference.joint),
               "reference_swing_deg": self.reference.swing_deg, "reference_twist_deg": self.reference.twist_deg,
               "outside_limits_frac": self.outside_frac(),
               "worst_limit_joint": self.limits.as_ref().and_then(|l| l.worst.as_ref().map(|w| w.0.clone())),
               "worst_limit_joint_frac": self.limits.as_ref().and_then(|l| l.worst.as_ref().map(|w| w.1)),
               "twist_repair_frac": self.repaired.as_ref().map(|r| r.0.changed_frac()),
               "twist_repair_max_deg": self.repaired.as_ref().map(|r| r.0.max_turn_deg),
               "outside_limits_frac_repaired": self.repaired.as_ref().map(|r| r.1.outside_frac),
               "worst_limit_joint_repaired": self.repaired.as_ref().and_then(|r| r.1.worst.as_ref().map(|w| w.0.clone()))})
    }
}

struct Setup<'a> {
    target: &'a TargetSkeleton,
    maps: &'a [JointMap],
    limits: Option<&'a JointLimits>,
    repair: Option<TwistRepair<'a>>,
    /// The SMPL / SMPL-H model of AMASS inputs.
    source: Option<&'a BodyModel>,
}

fn import_one(a: &ImportArgs, input: &Path, dataset: &str, cx: &Setup) -> Result<Imported> {
    let out = output_path(a, input);
    let bvh = match read_source(input, cx.target, cx.source)? {
        Source::Animation(bvh) => bvh,
        Source::OnTarget(clip) => return import_as_is(a, input, dataset, cx, clip),
    };
    let map = JointMap::choose(cx.maps, &bvh).with_context(|| {
        let names: Vec<&str> = cx.maps.iter().map(|m| m.name.as_str()).collect();
        format!("{}: none of the joint maps {names:?} covers its joints; pass --map", input.display())
    })?;
    let retargeter = Retargeter::new(&bvh, map, cx.target).with_context(|| input.display().to_string())?;
    let done = if a.resume { MotionClip::read(&out).ok() } else { None };
    let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    // The twist repair acts on the source frames, before resampling.
    let repair = |clip: &mut MotionClip| {
        let (repair, limits) = cx.repair.as_ref().zip(cx.limits)?;
        let n = clip.joint_names.len();
        let report = repair.repair_poses(&mut clip.poses, n);
        Some((report, limits.report_poses(&clip.poses, n)))
    };
    let (clip, quality, repaired, written_outside) = match done {
        // A kept clip is scored again: the checks are cheap next to reading the BVH.
        Some(done) => {
            let (mut fresh, quality) = retargeter.run(&bvh, "", cx.limits);
            let written_outside = outside_frames(cx, &done);
            (done, quality, repair(&mut fresh), written_outside)
        }
        None => {
            let (mut clip, quality) = retargeter.run(&bvh, &format!("{name} (joint map {})", map.name), cx.limits);
            let repaired = repair(&mut clip);
            let written = if a.reference_pose {
                retargeter.reference_clip(&format!("{name}: reference pose of joint map {}", map.name))
            } else {
                clip.resample(a.fps)
            };
            write_outputs(a, &written, &out)?;
            // At the source's rate the written frames are the ones the repair's
            // check just read (the same poses through the same check).
            let same_frames = !a.reference_pose && written.poses == clip.poses;
            let written_outside = match &repaired {
                Some((_, report)) if same_frames => Some(report.outside_frames.clone()),
                _ => outside_frames(cx, &written),
            };
            (written, quality, repaired, written_outside)
        }
    };
    Ok(Imported {
        input: input.display().to_string(),
        dataset: dataset.to_string(),
        output: out.display().to_string(),
        map: map.name.clone(),
        frames_in: bvh.frames(),
        frames_out: clip.frames(),
        fps: clip.fps,
        mean_deg: quality.mean_deg,
        max_deg: quality.max_deg,
        joint_angles: Some(quality.joint_angles),
        reference: quality.reference,
        limits: quality.limits,
        repaired,
        written_outside,
    })
}

/// The frames of `clip` outside the limits, as `[start, end)` ranges: what
/// training leaves out (read on the clip as written, so that the frames are
/// the clip's own at its rate).
fn outside_frames(cx: &Setup, clip: &MotionClip) -> Option<Vec<[usize; 2]>> {
    cx.limits.map(|l| l.report_poses(&clip.poses, clip.joints()).outside_frames)
}

/// The limits table for the model: `--limits`, or the built-in one when the model is the open model.
fn load_limits(path: Option<&Path>, model: &BodyModel, target: &TargetSkeleton) -> Result<Option<JointLimits>> {
    let limits = match path {
        Some(p) => Some(JointLimits::from_file(p, target)?),
        None => JointLimits::built_in(&model.id, target)?,
    };
    if let Some(l) = &limits {
        if l.model != model.id {
            bail!("the limits table is for body model '{}', not '{}'", l.model, model.id);
        }
    }
    Ok(limits)
}

/// Refuses argument combinations that cannot work, before anything is read.
fn check_args(a: &ImportArgs) -> Result<()> {
    if !(a.fps > 0.0 && a.fps <= empose_em::simulate::MAX_RATE_HZ) {
        bail!("--fps {}: expected a rate in (0, {}] frames/s", a.fps, empose_em::simulate::MAX_RATE_HZ);
    }
    if a.out.extension().is_some_and(|e| e == "npz") && !single_file(a) {
        bail!(
            "--out {}: a .npz file takes one input file, but the inputs are {} (or a folder); pass an output folder",
            a.out.display(),
            a.inputs.len()
        );
    }
    Ok(())
}

/// Makes the output folder; with `--resume`, clears the temporaries of writes
/// an interruption left.
fn prepare_output(a: &ImportArgs) -> Result<()> {
    let dir = if single_file(a) { a.out.parent().map(Path::to_path_buf).unwrap_or_default() } else { a.out.clone() };
    if dir.as_os_str().is_empty() {
        return Ok(());
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    if a.resume {
        let n = empose_io::remove_stale_temporaries(&dir)?;
        if n > 0 {
            eprintln!("removed {n} temporary files of interrupted writes in {}", dir.display());
        }
    }
    Ok(())
}

/// Every input imported on all cores with a progress bar: the imported ones,
/// the failed ones with why, and the seconds taken.
fn import_all(a: &ImportArgs, inputs: &[(PathBuf, String)], cx: &Setup) -> (Vec<Imported>, Vec<(String, String)>, f64) {
    let bar = ProgressBar::new(inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} clips, {elapsed} elapsed, eta {eta}").expect("template"),
    );
    let start = std::time::Instant::now();
    let results: Vec<(String, Result<Imported>)> = inputs
        .par_iter()
        .map(|(input, dataset)| {
            let r = import_one(a, input, dataset, cx);
            bar.inc(1);
            (input.display().to_string(), r)
        })
        .collect();
    bar.finish_and_clear();
    let (mut ok, mut failed) = (Vec::new(), Vec::new());
    for (input, r) in results {
        match r {
            Ok(i) => ok.push(i),
            Err(e) => failed.push((input, format!("{e:#}"))),
        }
    }
    (ok, failed, start.elapsed().as_secs_f64())
}

pub fn import(a: &ImportArgs) -> Result<()> {
    check_args(a)?;
    let model = BodyModel::load_or_default(a.model.as_deref())?;
    let target = target_skeleton(&model);
    let maps = if a.map.is_empty() {
        JointMap::builtin()
    } else {
        a.map.iter().map(|p| JointMap::from_file(p)).collect::<Result<_, _>>()?
    };
    let limits = load_limits(a.limits.as_deref(), &model, &target)?;
    if limits.is_none() {
        eprintln!(
            "note: no anatomical limits table for body model '{}'; outside_limits_frac is not measured",
            model.id
        );
    }
    prepare_output(a)?;
    let inputs = expand_inputs(&a.inputs)?;
    if inputs.is_empty() {
        bail!("no .bvh, .bvh.gz or AMASS .npz files in {:?}", a.inputs);
    }
    let repair = limits.as_ref().filter(|_| !a.no_twist_repair).map(|l| TwistRepair::new(l, &target));
    let source = a.source_model.as_deref().map(BodyModel::load).transpose()?;
    let cx = Setup { target: &target, maps: &maps, limits: limits.as_ref(), repair, source: source.as_ref() };
    let (ok, failed, secs) = import_all(a, &inputs, &cx);
    print_import(a, &ok, &failed, secs)?;
    if !single_file(a) {
        write_manifest(&a.out, &ok, &failed, &a.weight, a.quarantine)?;
    }
    if !failed.is_empty() {
        bail!("{} of {} inputs failed (listed in the manifest)", failed.len(), inputs.len());
    }
    Ok(())
}

/// Prints what the import did: each clip's checks and the whole import's, the
/// warnings and the failures (as JSON with `--json`).
fn print_import(a: &ImportArgs, ok: &[Imported], failed: &[(String, String)], secs: f64) -> Result<()> {
    let warnings = warnings(a, ok);
    let summary = ImportSummary::of(ok);
    let frames_in: usize = ok.iter().map(|i| i.frames_in).sum();
    if a.json {
        crate::print_json(&json!({
            "imported": ok.iter().map(Imported::to_json).collect::<Vec<_>>(),
            "failed": failed.iter().map(|(i, e)| json!({"input": i, "error": e})).collect::<Vec<_>>(),
            "warnings": warnings,
            "reference_max_deg": summary.reference_max_deg,
            "joint_angle_mean_deg": summary.joint_angle_mean_deg,
            "joint_angle_max_deg": summary.joint_angle_max_deg,
            "outside_limits_frac": summary.outside_frac,
            "outside_limits_frac_repaired": summary.repaired_outside_frac,
            "twist_repair_frac": summary.repaired_frac,
            "seconds": secs,
            "frames_per_s": frames_in as f64 / secs,
        }))?;
    } else {
        for i in ok {
            println!("{}", i.line());
        }
        eprintln!(
            "{} clips, {frames_in} frames in {secs:.1} s ({:.0} frames/s); reference max {:.1}°, outside limits {}{}",
            ok.len(),
            frames_in as f64 / secs,
            summary.reference_max_deg,
            summary.outside_frac.map_or("not measured".into(), |f| format!("{:.3}%", 100.0 * f)),
            summary.repaired_outside_frac.map_or(String::new(), |f| format!(
                " ({:.3}% after twist repair of {:.2}% of frames)",
                100.0 * f,
                100.0 * summary.repaired_frac.unwrap_or(0.0)
            )),
        );
    }
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    for (_, e) in failed {
        eprintln!("error: {e}");
    }
    Ok(())
}

/// Whole-import figures: the largest reference deviation and the frame-weighted outside fraction.
struct ImportSummary {
    reference_max_deg: f64,
    /// Joint angles against the source's: frame-weighted mean and the largest, degrees.
    joint_angle_mean_deg: Option<f64>,
    joint_angle_max_deg: Option<f64>,
    outside_frac: Option<f64>,
    /// After the twist repair.
    repaired_outside_frac: Option<f64>,
    /// Frames the twist repair changed.
    repaired_frac: Option<f64>,
}

impl ImportSummary {
    fn of(ok: &[Imported]) -> Self {
        let reference_max_deg = ok.iter().map(|i| i.reference.max_deg).fold(0.0, f64::max);
        let frames = ok.iter().map(|i| i.frames_in).sum::<usize>().max(1) as f64;
        let mean = |f: &dyn Fn(&Imported) -> Option<f64>| {
            ok.iter().map(|i| f(i).map(|x| x * i.frames_in as f64)).sum::<Option<f64>>().map(|s| s / frames)
        };
        let angles: Vec<&JointAngleCheck> = ok.iter().filter_map(|i| i.joint_angles.as_ref()).collect();
        Self {
            reference_max_deg,
            joint_angle_mean_deg: mean(&|i| i.joint_angles.as_ref().map(|j| j.mean_deg)),
            joint_angle_max_deg: (!angles.is_empty()).then(|| angles.iter().map(|j| j.max_deg).fold(0.0, f64::max)),
            outside_frac: mean(&|i| i.outside_frac()),
            repaired_outside_frac: mean(&|i| i.repaired.as_ref().map(|r| r.1.outside_frac)),
            repaired_frac: mean(&|i| i.repaired.as_ref().map(|r| r.0.changed_frac())),
        }
    }
}

fn warnings(a: &ImportArgs, ok: &[Imported]) -> Vec<String> {
    let mut out = Vec::new();
    for i in ok {
        if i.reference.max_deg > a.warn_reference_deg {
            out.push(format!(
                "{}: the reference pose is {:.1}° from the T-pose at {} (swing {:.1}°, twist {:.1}°); the map's [reference] is no T-pose for this file",
                i.input, i.reference.max_deg, i.reference.joint, i.reference.swing_deg, i.reference.twist_deg
            ));
        }
        if let Some(l) = &i.limits {
            if l.outside_frac > a.warn_outside {
                let (joint, frac) = l.worst.clone().unwrap_or_default();
                let after = i.repaired.as_ref().map_or(String::new(), |(_, r)| {
                    let (joint, frac) = r.worst.clone().unwrap_or_default();
                    format!(
                        "; after the twist repair {:.1}% (most often {joint}, {:.1}%)",
                        100.0 * r.outside_frac,
                        100.0 * frac
                    )
                });
                out.push(format!(
                    "{}: {:.1}% of frames are outside the anatomical limits (most often {joint}, {:.1}%){after}",
                    i.input,
                    100.0 * l.outside_frac,
                    100.0 * frac
                ));
            }
        }
    }
    out
}

/// `manifest.json` beside the clips: every clip with its dataset, content type,
/// split, checks and sampling weight; the failed inputs; counts per split.
fn write_manifest(
    dir: &Path,
    clips: &[Imported],
    failed: &[(String, String)],
    weights: &[(String, f64)],
    quarantine: f64,
) -> Result<()> {
    use empose_motion::manifest::{FailedInput, Manifest, ManifestClip};
    let file_name = |p: &str| Path::new(p).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let entries: Vec<ManifestClip> = clips
        .iter()
        .map(|c| ManifestClip {
            file: file_name(&c.output),
            split: empose_motion::split::Split::Train,
            source: file_name(&c.input),
            dataset: c.dataset.clone(),
            content: empose_motion::split::content_of(&file_name(&c.input)),
            frames: c.frames_out,
            fps: c.fps,
            map: c.map.clone(),
            weight: 1.0,
            retarget_mean_deg: c.mean_deg,
            retarget_max_deg: c.max_deg,
            reference_max_deg: c.reference.max_deg,
            joint_angle_mean_deg: c.joint_angles.as_ref().map(|j| j.mean_deg),
            joint_angle_max_deg: c.joint_angles.as_ref().map(|j| j.max_deg),
            outside_limits_frac: c.outside_frac(),
            twist_repair_frac: c.repaired.as_ref().map(|r| r.0.changed_frac()),
            outside_limits_frac_repaired: c.repaired.as_ref().map(|r| r.1.outside_frac),
            quarantined: c.quarantined(quarantine),
            outside_frames: c.written_outside.clone(),
        })
        .collect();
    let failed = failed.iter().map(|(i, e)| FailedInput { input: i.clone(), error: e.clone() }).collect();
    let import = ImportSummary::of(clips);
    let manifest = Manifest {
        reference_max_deg: import.reference_max_deg,
        outside_limits_frac: import.outside_frac,
        outside_limits_frac_repaired: import.repaired_outside_frac,
        twist_repair_frac: import.repaired_frac,
        quarantine_above_outside_frac: Some(quarantine),
        quarantine_on: "outside_limits_frac_repaired where the twist repair ran, else outside_limits_frac".into(),
        ..Manifest::assemble(entries, failed, weights)
    };
    manifest.write(dir)?;
    eprintln!("wrote {}", dir.join(empose_motion::manifest::FILE_NAME).display());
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
    /// Output: a .bvh file, a .glb file (with --gltf), or a folder for OBJ frames (with --obj-every).
    #[arg(long)]
    out: PathBuf,
    /// Write a glTF binary instead: the skinned mesh at the clip's shape, the clip as its animation.
    #[arg(long, conflicts_with = "obj_every")]
    gltf: bool,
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
        // Every output is checked before the first is written: a refusal leaves no partial set.
        for f in (0..clip.frames()).step_by(every) {
            empose_io::check_output(&a.out.join(format!("frame_{f:05}.obj")), a.force)?;
        }
        for f in (0..clip.frames()).step_by(every) {
            let path = a.out.join(format!("frame_{f:05}.obj"));
            let pose = clip_pose(&m, &clip, f);
            rig.read(&m, &pose, &[], &mut st);
            crate::body_cmd::write_posed_obj(&m, &pose, &rig, &st.readings, &path)?;
        }
        eprintln!("wrote {} OBJ frames to {}", clip.frames().div_ceil(every), a.out.display());
        return Ok(());
    }
    empose_io::check_output(&a.out, a.force)?;
    if a.gltf {
        if clip.frames() == 0 {
            bail!("{}: the clip has no frames to animate", a.file.display());
        }
        let poses: Vec<_> = (0..clip.frames()).map(|f| clip_pose(&m, &clip, f)).collect();
        let name = a.file.file_stem().map_or_else(|| "clip".into(), |s| s.to_string_lossy());
        let anim = empose_body::gltf::Animation { name: &name, poses: &poses, fps: clip.fps };
        let glb = empose_body::gltf::skinned_glb(&m, &poses[0].betas, poses.first(), Some(&anim));
        empose_io::write_bytes(&a.out, &glb).with_context(|| format!("writing {}", a.out.display()))?;
        eprintln!("wrote {} ({} frames at {} fps as a glTF animation)", a.out.display(), clip.frames(), clip.fps);
        return Ok(());
    }
    let target = target_skeleton(&m);
    let bvh = empose_motion::bvh_from_clip(&clip, &target.parents, &target.rest_joints);
    empose_io::write_bytes(&a.out, bvh.to_text().as_bytes())?;
    eprintln!("wrote {} ({} frames)", a.out.display(), clip.frames());
    Ok(())
}

#[derive(Args)]
pub struct ReferenceArgs {
    /// BVH files of one rig whose frame `--frame` shows the actor standing naturally (arms down); the result is their mean.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// The standing frame: a number, or `auto` for each file's frame nearest a person standing at ease.
    #[arg(long, default_value = "auto")]
    frame: String,
    /// Takes of the same rig whose every frame is used to fit the elbow and knee
    /// hinge axes (which set the twist of the upper arm and thigh); default: the standing files.
    #[arg(long, num_args = 1..)]
    hinges: Vec<PathBuf>,
    /// Joint map TOML whose joints to use; default: the built-in map that covers the file.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Make the reference left-right symmetric: every take counts with its mirror
    /// image, and each hinge fit pools both sides (the rig must be mirror-symmetric).
    #[arg(long)]
    symmetric: bool,
}

/// Prints a `[reference]` table (rotations that make the zero pose a T-pose),
/// derived from a standing frame, to paste into a joint map.
pub fn reference(a: &ReferenceArgs) -> Result<()> {
    let model = BodyModel::load_or_default(a.model.as_deref())?;
    let target = target_skeleton(&model);
    let maps = match &a.map {
        Some(p) => vec![JointMap::from_file(p)?],
        None => JointMap::builtin(),
    };
    let mut takes = Vec::new();
    let mut map_name = String::new();
    let mut first = None;
    for file in &a.files {
        let bvh = Bvh::read(file)?;
        let map = JointMap::choose(&maps, &bvh)
            .with_context(|| format!("{}: no joint map covers its joints; pass --map", file.display()))?;
        if !map_name.is_empty() && map_name != map.name {
            bail!(
                "{}: takes map '{}', the files before it '{map_name}'; give files of one rig",
                file.display(),
                map.name
            );
        }
        map_name = map.name.clone();
        let frame = match a.frame.as_str() {
            "auto" => {
                let (f, deg) = empose_motion::standing_frame(&bvh, map, &target)?;
                println!("# {}: standing frame {f} ({deg:.1}° from at-ease on average)", file.display());
                f
            }
            n => n.parse().with_context(|| format!("--frame: expected a frame number or 'auto', found '{n}'"))?,
        };
        takes.push(
            empose_motion::standing_rotations(&bvh, map, &target, frame).with_context(|| file.display().to_string())?,
        );
        first.get_or_insert((bvh, map.clone()));
    }
    let (bvh, map) = first.expect("at least one file");
    let mirror = a.symmetric.then(|| empose_motion::RigMirror::new(&bvh, &map, &target)).transpose()?;
    if let Some(mirror) = &mirror {
        let mirrored: Vec<_> = takes.iter().map(|t| mirror.mirrored(&bvh, t)).collect();
        takes.extend(mirrored);
    }
    let mut locals = empose_motion::mean_rotations(&takes);
    let hinge_files = if a.hinges.is_empty() { &a.files } else { &a.hinges };
    let motion = hinge_files.iter().map(Bvh::read).collect::<Result<Vec<_>, _>>()?;
    let fits = empose_motion::align_hinges(&mut locals, &bvh, &map, &target, &motion, mirror.as_ref())?;
    let reference = empose_motion::reference_of(&locals);
    let names: Vec<String> =
        a.files.iter().map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()).collect();
    println!(
        "# derived by `empose motion reference --frame {}{}` (map {map_name}) from the mean of: {}",
        a.frame,
        if a.symmetric { " --symmetric" } else { "" },
        names.join(" ")
    );
    println!("# hinge axes fitted over every frame of {} takes:", motion.len());
    for f in &fits {
        println!(
            "#   {}: twist {:+.1}° (flexion {:.0}° RMS, {:.0}% about one axis)",
            f.joint,
            f.twist_deg,
            f.rms_flexion_deg,
            100.0 * f.planarity
        );
    }
    println!("[reference]\npose = \"rotations\"\norder = \"ZXY\"\n\n[reference.rotations]");
    for (joint, [z, x, y]) in &reference.rotations {
        println!("{joint} = [{z}, {x}, {y}]");
    }
    Ok(())
}

/// `empose motion calibration`: the calibration sequence as a clip.
pub fn calibration(out: &Path, seconds: f64, model: Option<&Path>, force: bool) -> Result<()> {
    empose_io::check_output(out, force)?;
    if !(1.0..=600.0).contains(&seconds) {
        bail!("--seconds {seconds}: expected 1 to 600");
    }
    let m = BodyModel::load_or_default(model)?;
    let clip = empose_synth::calibration_motion(&m, seconds)?;
    clip.write(out)?;
    eprintln!("wrote {} ({} frames at {} fps)", out.display(), clip.frames(), clip.fps);
    Ok(())
}
