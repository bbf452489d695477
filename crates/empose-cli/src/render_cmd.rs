//! `empose render`: PNG contact sheets and animated GIFs of a clip, or of an
//! estimate next to its truth (truth grey, estimate coloured by per-joint error).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;

use empose_body::{pose_body, BodyModel, Pose, Vec3};
use empose_motion::MotionClip;
use empose_render::{error_colour, Body, Cell, Layout, View, GREY};
use empose_sensors::{Placement, RigState, SensorRig};

#[derive(Args)]
pub struct RenderArgs {
    /// A motion clip to draw (with --truth: an estimate of that clip).
    #[arg(long, required_unless_present = "recording")]
    motion: Option<PathBuf>,
    /// The true clip the --motion estimate is drawn next to.
    #[arg(long, requires = "motion")]
    truth: Option<PathBuf>,
    /// A sensor recording with ground truth: its estimate by --checkpoint is drawn next to the truth.
    #[arg(long, conflicts_with = "motion", requires = "checkpoint")]
    recording: Option<PathBuf>,
    /// Estimator checkpoint for --recording.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Estimate frame by frame, as a live stream would (with --recording).
    #[arg(long)]
    causal: bool,
    /// Leave out the checkpoint's refit (with --recording): the learned estimate alone.
    #[arg(long, requires = "checkpoint")]
    no_refit: bool,
    /// Output: .png (contact sheet) or .gif (animation).
    #[arg(long)]
    out: PathBuf,
    /// Frames A:B (end exclusive; either may be left out).
    #[arg(long)]
    frames: Option<String>,
    /// Every Nth frame (default: 8 frames over the range for PNG, 2 for GIF).
    #[arg(long)]
    every: Option<usize>,
    /// Size of one body's panel, WxH pixels.
    #[arg(long, default_value = "240x360")]
    size: String,
    /// Frames per row of a contact sheet.
    #[arg(long, default_value_t = 8)]
    columns: usize,
    /// Sensors drawn on the body: 6, 12, a placement TOML, or none.
    #[arg(long, default_value = "12")]
    sensors: String,
    /// Per-joint error (mm) drawn fully red.
    #[arg(long, default_value_t = 100.0)]
    error_scale_mm: f64,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
}

/// Frame range `A:B`, `A:`, `:B` or `A`, checked against `frames`.
fn frame_range(spec: Option<&str>, frames: usize) -> Result<std::ops::Range<usize>> {
    let Some(spec) = spec else { return Ok(0..frames) };
    let num = |s: &str, default: usize| -> Result<usize> {
        if s.is_empty() {
            return Ok(default);
        }
        s.parse().with_context(|| format!("--frames: '{s}' is not a frame number"))
    };
    let (a, b) = match spec.split_once(':') {
        Some((a, b)) => (num(a, 0)?, num(b, frames)?),
        None => {
            let a = num(spec, 0)?;
            (a, a + 1)
        }
    };
    if a >= b || b > frames {
        bail!("--frames {spec}: the clip has frames 0..{frames}");
    }
    Ok(a..b)
}

fn panel_size(spec: &str) -> Result<(u32, u32)> {
    let parse = || -> Option<(u32, u32)> {
        let (w, h) = spec.split_once('x')?;
        Some((w.parse().ok()?, h.parse().ok()?))
    };
    match parse() {
        Some((w, h)) if (16..=4096).contains(&w) && (16..=4096).contains(&h) => Ok((w, h)),
        _ => bail!("--size: expected WxH with each side 16 to 4096 pixels, found '{spec}'"),
    }
}

/// What to draw: per frame, the bodies of one cell.
struct Source {
    model: BodyModel,
    /// The drawn poses (an estimate when `truth` is set).
    poses: Vec<Pose>,
    truth: Option<Vec<Pose>>,
    fps: f64,
}

fn clip_poses(m: &BodyModel, path: &Path) -> Result<(Vec<Pose>, f64)> {
    let clip = MotionClip::read(path)?;
    if clip.joint_names != m.joint_names {
        bail!(
            "{}: the clip's joints are not the body model's ({} vs {})",
            path.display(),
            clip.joints(),
            m.num_joints()
        );
    }
    Ok(((0..clip.frames()).map(|f| crate::motion_cmd::clip_pose(m, &clip, f)).collect(), clip.fps))
}

fn load(a: &RenderArgs) -> Result<Source> {
    if let Some(rec) = &a.recording {
        let checkpoint = a.checkpoint.as_deref().expect("clap: --recording requires --checkpoint");
        let crate::model_cmd::EstimatedRecording { est, poses, recording, fps, .. } =
            crate::model_cmd::estimate_recording(
                checkpoint,
                empose_body::BodyModel::open_default(),
                rec,
                None,
                a.causal,
                false,
                crate::model_cmd::RecordingRun { no_refit: a.no_refit, ..Default::default() },
            )?;
        let gt =
            recording.truth.with_context(|| format!("{}: no ground truth (poses) to draw next to", rec.display()))?;
        let m = est.model;
        let truth = gt.poses_on(&m).map_err(|e| anyhow::anyhow!("{}: {e}", rec.display()))?;
        return Ok(Source { model: m, poses, truth: Some(truth), fps });
    }
    let m = BodyModel::open_default();
    let (poses, fps) = clip_poses(&m, a.motion.as_deref().expect("clap: --motion or --recording"))?;
    let truth = match &a.truth {
        Some(t) => {
            let (truth, _) = clip_poses(&m, t)?;
            if truth.len() != poses.len() {
                bail!(
                    "{} has {} frames, {} has {}",
                    t.display(),
                    truth.len(),
                    a.motion.as_ref().unwrap().display(),
                    poses.len()
                );
            }
            Some(truth)
        }
        None => None,
    };
    Ok(Source { model: m, poses, truth, fps })
}

/// The joint each face follows most (its first vertex's largest skin weight).
fn face_joints(m: &BodyModel) -> Vec<usize> {
    m.faces
        .iter()
        .map(|f| {
            let w = &m.weights[f[0] as usize];
            w.iter().max_by(|a, b| a.1.total_cmp(&b.1)).map_or(0, |(j, _)| *j as usize)
        })
        .collect()
}

pub fn render(a: &RenderArgs) -> Result<()> {
    let gif = match a.out.extension().and_then(|e| e.to_str()).map(str::to_lowercase).as_deref() {
        Some("png") => false,
        Some("gif") => true,
        _ => bail!("--out {}: expected a .png (contact sheet) or .gif (animation)", a.out.display()),
    };
    empose_io::check_output(&a.out, a.force)?;
    let (width, height) = panel_size(&a.size)?;
    let src = load(a)?;
    let m = &src.model;
    let range = frame_range(a.frames.as_deref(), src.poses.len())?;
    let every = match a.every {
        Some(0) => bail!("--every must be at least 1"),
        Some(n) => n,
        None if gif => 2,
        None => range.len().div_ceil(8).max(1),
    };
    let frames: Vec<usize> = range.step_by(every).collect();
    let rig = match a.sensors.as_str() {
        "none" => None,
        p => Some(SensorRig::new(m, &Placement::preset(p, m)?)?),
    };
    let up = Vec3::ith(m.up_axis.index(), 1.0);
    let faces_joint = face_joints(m);
    let mut state = RigState::default();
    let mut body = |pose: &Pose, colour: &dyn Fn(usize) -> [f32; 3]| -> Body {
        let posed = pose_body(m, pose);
        let sensors = rig.as_ref().map_or_else(Vec::new, |r| {
            r.read(m, pose, &[], &mut state);
            state.readings.iter().map(|s| s.position).collect()
        });
        Body { vertices: posed.vertices, face_colours: (0..m.faces.len()).map(colour).collect(), sensors }
    };
    let mut cells = Vec::with_capacity(frames.len());
    let mut floor = f64::INFINITY;
    for &f in &frames {
        let mut bodies = Vec::new();
        if let Some(truth) = &src.truth {
            let (t, e) = (pose_body(m, &truth[f]), pose_body(m, &src.poses[f]));
            let err: Vec<f64> = t.joints.iter().zip(&e.joints).map(|(a, b)| 1000.0 * (a - b).norm()).collect();
            bodies.push(body(&truth[f], &|_| GREY));
            bodies.push(body(&src.poses[f], &|fi| error_colour(err[faces_joint[fi]], a.error_scale_mm)));
        } else {
            bodies.push(body(&src.poses[f], &|_| GREY));
        }
        for b in &bodies {
            floor = floor.min(b.vertices.iter().map(|v| v.dot(&up)).fold(f64::INFINITY, f64::min));
        }
        cells.push(Cell { bodies });
    }
    // The front view faces the body as it stands in the first drawn frame.
    let first = src.truth.as_ref().map_or(&src.poses[frames[0]], |t| &t[frames[0]]);
    let forward = pose_body(m, first).rotations[m.parents.iter().position(Option::is_none).unwrap_or(0)] * Vec3::z();
    let layout = Layout {
        views: vec![View::Front, View::Side],
        width,
        height,
        up,
        forward,
        span: 2.2,
        floor,
        columns: a.columns,
    };
    let images: Vec<_> = cells.iter().map(|c| layout.cell(c, &m.faces)).collect();
    if gif {
        let delay = (1000.0 * every as f64 / src.fps).round().max(20.0) as u32;
        empose_render::write_gif(&images, delay, &a.out)?;
    } else {
        empose_render::write_png(&layout.sheet(&images), &a.out)?;
    }
    eprintln!("wrote {} ({} frames)", a.out.display(), frames.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges_parse_and_refuse_what_is_not_there() {
        assert_eq!(frame_range(Some("2:5"), 10).unwrap(), 2..5);
        assert_eq!(frame_range(Some(":5"), 10).unwrap(), 0..5);
        assert_eq!(frame_range(Some("7:"), 10).unwrap(), 7..10);
        assert_eq!(frame_range(Some("3"), 10).unwrap(), 3..4);
        assert!(frame_range(Some("5:2"), 10).is_err());
        assert!(frame_range(Some("0:11"), 10).is_err());
        assert!(frame_range(Some("a:b"), 10).is_err());
        assert_eq!(panel_size("240x360").unwrap(), (240, 360));
        assert!(panel_size("240").is_err() && panel_size("0x10").is_err());
    }
}

#[derive(Args)]
pub struct PlotArgs {
    /// Chart JSON (`empose_plot::Chart`: kind "lines" or "bars"; docs/results.md's figures).
    chart: PathBuf,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Image size in pixels, WxH.
    #[arg(long, default_value = "720x440")]
    size: String,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
}

/// `empose plot`: a chart from its JSON, as a PNG.
pub fn plot(a: &PlotArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    let (w, h) = panel_size(&a.size)?;
    let text = std::fs::read_to_string(&a.chart).with_context(|| a.chart.display().to_string())?;
    empose_plot::Chart::parse(&text, &a.chart.display().to_string())?.write_png(&a.out, w, h)?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
