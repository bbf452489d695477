//! Sensor recordings (`.npz`, the layout in docs/motion.md): per frame and sensor a 6-DoF
//! reading and a presence mask, timestamps, sensor names, and — for synthetic or
//! reference-annotated data — the ground-truth body parameters and the subject
//! offsets. Also reads the EM-POSE real-data layout (`*_clean.npz`,
//! `*_offsets.npz`).

use std::path::Path;

use empose_body::{Mat3, Vec3};
use empose_math::{flatten3, vec3s};
use empose_npz::{Array, NpzError, NpzOut, NpzReader};

use crate::placement::PRESET_12;
use crate::SensorReading;

/// Frame rate of the EM-POSE real-data files, which carry no timestamps. The
/// paper (Sec. 4.1) downsamples the 120 Hz EM data to 30 Hz to match the RGB-D
/// streams, and its frame counts agree: the 36 sequences of subjects 1-4 that
/// the authors' README lists hold 54,030 frames, 30.0 minutes at 30 frames/s;
/// with the hold-out subject, "36.8 minutes (approx. 66,000 frames)". The
/// models are trained at 60 (their README: AMASS resampled to 60 fps), so a
/// file is upsampled to the model's rate before it is run (`Recording::upsampled`).
pub const EMPOSE_FPS: f64 = 30.0;

/// Ground-truth body parameters of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Local axis-angle rotations, frame-major (`frames x joints`).
    pub poses: Vec<Vec3>,
    /// Joints per frame.
    pub joints: usize,
    /// Shape.
    pub betas: Vec<f64>,
    /// Root translation per frame.
    pub trans: Vec<Vec3>,
}

/// Ground truth on another skeleton than the body model asked for.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the ground truth has {truth} joints, the body model '{model}' has {joints}")]
pub struct JointCountMismatch {
    /// Joints of the truth.
    pub truth: usize,
    /// The body model's id and joint count.
    pub model: String,
    pub joints: usize,
}

impl GroundTruth {
    /// The body pose of every frame on `model`, which must have the truth's joints.
    pub fn poses_on(&self, model: &empose_body::BodyModel) -> Result<Vec<empose_body::Pose>, JointCountMismatch> {
        if self.joints != model.num_joints() {
            return Err(JointCountMismatch { truth: self.joints, model: model.id.clone(), joints: model.num_joints() });
        }
        Ok(self
            .poses
            .chunks_exact(self.joints.max(1))
            .zip(&self.trans)
            .map(|(r, t)| empose_body::Pose::from_parts(model, r, *t, &self.betas))
            .collect())
    }
}

/// A subject's sensor offsets (Eq. 4) as the EM-POSE files give them: a Gaussian
/// over the translation (mean, covariance) and a rotation, per sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct SubjectOffsets {
    /// Mean translation t_off per sensor.
    pub means: Vec<Vec3>,
    /// Translation covariance per sensor.
    pub covs: Vec<Mat3>,
    /// Rotation R_off per sensor.
    pub rotations: Vec<Mat3>,
}

/// A recording of S sensors over F frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Sensor names, S.
    pub sensor_names: Vec<String>,
    /// Time of each frame in seconds, F.
    pub timestamps: Vec<f64>,
    /// Readings, frame-major (`F x S`); entries with a false mask are undefined.
    pub readings: Vec<SensorReading>,
    /// Presence, frame-major (`F x S`): false for dropped or invalid samples.
    pub mask: Vec<bool>,
    /// Ground truth, when known.
    pub truth: Option<GroundTruth>,
    /// The subject's calibrated offsets, the ones the estimator is given: from
    /// `empose calibrate`, the EM-POSE files, or for a simulation the subject's
    /// mean with the calibration error a real calibration leaves.
    pub offsets: Option<SubjectOffsets>,
    /// For simulated data: the offsets as worn, which made the readings (what a
    /// calibration is measured against).
    pub worn_offsets: Option<SubjectOffsets>,
    /// For simulated data: the clean virtual sensors the delivered ones came from.
    pub clean: Option<Vec<SensorReading>>,
    /// Per-reading fault flags (simulator bits: dropped, out of range, ...).
    pub flags: Option<Vec<u8>>,
    /// Where the data came from.
    pub source: String,
}

/// Row-major 3x3 blocks.
fn mat3s(d: &[f64]) -> Vec<Mat3> {
    d.chunks_exact(9).map(Mat3::from_row_slice).collect()
}

fn flat_mats(m: &[Mat3]) -> Vec<f64> {
    m.iter().flat_map(|m| (0..3).flat_map(move |r| (0..3).map(move |c| m[(r, c)]))).collect()
}

/// `(F, S*k)` or `(F, S, ...)` with `k` values per sensor, as a flat array.
fn per_sensor(
    r: &NpzReader,
    key: &str,
    a: &Array<f64>,
    frames: Option<usize>,
    s: usize,
    k: usize,
) -> Result<Vec<f64>, NpzError> {
    let f = frames.unwrap_or(a.shape.first().copied().unwrap_or(0));
    let ok = match a.shape.as_slice() {
        [ff, w] => *ff == f && *w == s * k,
        [ff, ss, rest @ ..] => *ff == f && *ss == s && rest.iter().product::<usize>() == k,
        _ => false,
    };
    if ok {
        Ok(a.data.clone())
    } else {
        Err(r.shape_error(key, &a.shape, &[Some(f), Some(s * k)]))
    }
}

impl Recording {
    /// Number of frames F.
    pub fn frames(&self) -> usize {
        self.timestamps.len()
    }

    /// Number of sensors S.
    pub fn sensors(&self) -> usize {
        self.sensor_names.len()
    }

    /// Readings of frame `f`.
    pub fn frame(&self, f: usize) -> &[SensorReading] {
        let s = self.sensors();
        &self.readings[f * s..(f + 1) * s]
    }

    /// Mask of frame `f`.
    pub fn frame_mask(&self, f: usize) -> &[bool] {
        let s = self.sensors();
        &self.mask[f * s..(f + 1) * s]
    }

    /// Builds a recording, masking every reading that holds a non-finite value.
    fn with_checked_mask(mut self) -> Self {
        for (m, r) in self.mask.iter_mut().zip(&self.readings) {
            *m &= crate::loss::usable(r, true);
        }
        self
    }

    /// Writes the recording atomically.
    pub fn write(&self, path: &Path) -> Result<(), NpzError> {
        self.to_npz().write_atomic(path)
    }

    /// The recording as the arrays [`Self::write`] stores.
    pub fn to_npz(&self) -> NpzOut {
        let (f, s) = (self.frames(), self.sensors());
        let positions: Vec<Vec3> = self.readings.iter().map(|r| r.position).collect();
        let rotations: Vec<Mat3> = self.readings.iter().map(|r| r.rotation).collect();
        let mut out = NpzOut::new();
        out.f64("sensor_pos", &[f, s, 3], flatten3(&positions))
            .f64("sensor_oris", &[f, s, 3, 3], flat_mats(&rotations))
            .bool("sensor_masks", &[f, s], self.mask.clone())
            .f64("timestamps", &[f], self.timestamps.clone())
            .strings("sensor_names", &[s], self.sensor_names.clone())
            .string("source", &self.source);
        if let Some(t) = &self.truth {
            out.f64("poses", &[f, t.joints, 3], flatten3(&t.poses))
                .f64("betas", &[t.betas.len()], t.betas.clone())
                .f64("trans", &[f, 3], flatten3(&t.trans));
        }
        if let Some(c) = &self.clean {
            let p: Vec<Vec3> = c.iter().map(|r| r.position).collect();
            let r: Vec<Mat3> = c.iter().map(|r| r.rotation).collect();
            out.f64("clean_pos", &[f, s, 3], flatten3(&p)).f64("clean_oris", &[f, s, 3, 3], flat_mats(&r));
        }
        if let Some(fl) = &self.flags {
            out.i64("sensor_flags", &[f, s], fl.iter().map(|&x| i64::from(x)).collect());
        }
        for (o, [means, covs, r]) in [(&self.offsets, OFFSET_KEYS), (&self.worn_offsets, WORN_OFFSET_KEYS)] {
            if let Some(o) = o {
                out.f64(means, &[s, 3], flatten3(&o.means)).f64(covs, &[s, 3, 3], flat_mats(&o.covs)).f64(
                    r,
                    &[s, 3, 3],
                    flat_mats(&o.rotations),
                );
            }
        }
        out
    }

    /// Reads a recording written by [`Self::write`].
    pub fn read(path: &Path) -> Result<Self, NpzError> {
        Self::from_reader(NpzReader::open(path)?)
    }

    /// Reads a recording in this project's layout from an open archive.
    pub fn from_reader(mut r: NpzReader) -> Result<Self, NpzError> {
        let names = r.strings("sensor_names")?.ok_or_else(|| r.missing("sensor_names"))?;
        let s = names.data.len();
        let (f, readings, mask) = read_sensors(&mut r, s)?;
        let timestamps = r.require_floats("timestamps")?;
        r.check_shape("timestamps", &timestamps.shape, &[Some(f)])?;
        let truth = match r.floats("poses")? {
            Some(p) => {
                r.check_shape("poses", &p.shape, &[Some(f), None, Some(3)])?;
                let trans = r.require_floats("trans")?;
                r.check_shape("trans", &trans.shape, &[Some(f), Some(3)])?;
                let betas = r.floats("betas")?.map(|b| b.data).unwrap_or_default();
                Some(GroundTruth { joints: p.shape[1], poses: vec3s(&p.data), betas, trans: vec3s(&trans.data) })
            }
            None => None,
        };
        let offsets = read_offsets(&mut r, OFFSET_KEYS, s)?;
        let worn_offsets = read_offsets(&mut r, WORN_OFFSET_KEYS, s)?;
        let clean = match r.floats("clean_pos")? {
            Some(cp) => {
                let cp = per_sensor(&r, "clean_pos", &cp, Some(f), s, 3)?;
                let co = r.floats("clean_oris")?.ok_or_else(|| r.missing("clean_oris"))?;
                let co = per_sensor(&r, "clean_oris", &co, Some(f), s, 9)?;
                Some(
                    vec3s(&cp)
                        .into_iter()
                        .zip(mat3s(&co))
                        .map(|(position, rotation)| SensorReading { position, rotation })
                        .collect(),
                )
            }
            None => None,
        };
        let flags = match r.ints("sensor_flags")? {
            Some(fl) => {
                r.check_shape("sensor_flags", &fl.shape, &[Some(f), Some(s)])?;
                Some(fl.data.iter().map(|&x| x.clamp(0, 255) as u8).collect())
            }
            None => None,
        };
        let source = r.string("source")?.unwrap_or_default();
        Ok(Self {
            sensor_names: names.data,
            timestamps: timestamps.data,
            readings,
            mask,
            truth,
            offsets,
            worn_offsets,
            clean,
            flags,
            source,
        }
        .with_checked_mask())
    }

    /// Reads EM-POSE real data: a `*_clean.npz` (12 sensors in the network's
    /// order; SMPL reference poses, 22 joints) and optionally the subject's
    /// `*_offsets.npz`, which wins over the offsets inside the clean file. The
    /// files carry no timestamps: frames are taken `1 / fps` apart.
    pub fn from_empose(clean: &Path, offsets: Option<&Path>, fps: f64) -> Result<Self, NpzError> {
        let offsets = offsets.map(NpzReader::open).transpose()?;
        Self::from_empose_reader(NpzReader::open(clean)?, offsets, fps)
    }

    /// Reads a recording in either layout: this project's (it has
    /// `sensor_names`), or the EM-POSE real-data layout (`sensor_pos` without
    /// names; frames spaced 1 / [`EMPOSE_FPS`]; for `NAME_clean.npz` the subject
    /// offsets of `NAME_offsets.npz` beside it, when there is one).
    pub fn open(path: &Path) -> Result<Self, NpzError> {
        let r = NpzReader::open(path)?;
        if !is_empose_layout(&r) {
            return Self::from_reader(r);
        }
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let offsets = name
            .strip_suffix("_clean.npz")
            .map(|stem| path.with_file_name(format!("{stem}_offsets.npz")))
            .filter(|p| p.is_file())
            .map(NpzReader::open)
            .transpose()?;
        Self::from_empose_reader(r, offsets, EMPOSE_FPS)
    }

    /// Reads an open archive in either layout, as [`Self::open`] does (without
    /// an offsets file beside it).
    pub fn from_reader_any(r: NpzReader) -> Result<Self, NpzError> {
        if is_empose_layout(&r) {
            Self::from_empose_reader(r, None, EMPOSE_FPS)
        } else {
            Self::from_reader(r)
        }
    }

    /// [`Self::from_empose`] on open archives.
    pub fn from_empose_reader(mut r: NpzReader, offsets: Option<NpzReader>, fps: f64) -> Result<Self, NpzError> {
        let s = PRESET_12.len();
        let (f, readings, mask) = read_sensors(&mut r, s)?;
        let truth = match r.floats("smpl_poses")? {
            Some(p) => {
                r.check_shape("smpl_poses", &p.shape, &[Some(f), None])?;
                if p.shape[1] % 3 != 0 {
                    return Err(
                        r.invalid("smpl_poses", format!("{} values per frame, not a multiple of 3", p.shape[1]))
                    );
                }
                let trans = r.require_floats("smpl_trans")?;
                r.check_shape("smpl_trans", &trans.shape, &[Some(f), Some(3)])?;
                let betas = r.floats("smpl_shape")?.map(|b| b.data).unwrap_or_default();
                Some(GroundTruth { joints: p.shape[1] / 3, poses: vec3s(&p.data), betas, trans: vec3s(&trans.data) })
            }
            None => None,
        };
        let mut subject = read_offsets(&mut r, OFFSET_KEYS, s)?;
        if let Some(mut o) = offsets {
            subject = read_offsets(&mut o, ["means", "covs", "r"], s)?.or(subject);
        }
        let name = r.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(Self {
            sensor_names: PRESET_12.iter().map(|s| s.to_string()).collect(),
            timestamps: (0..f).map(|i| i as f64 / fps).collect(),
            readings,
            mask,
            truth,
            offsets: subject,
            worn_offsets: None,
            clean: None,
            flags: None,
            source: format!("EM-POSE {name}"),
        }
        .with_checked_mask())
    }
}

/// `sensor_pos`, `sensor_oris` and `sensor_masks` of S sensors: frames, readings, mask.
fn read_sensors(r: &mut NpzReader, s: usize) -> Result<(usize, Vec<SensorReading>, Vec<bool>), NpzError> {
    let pos = r.floats_with_gaps("sensor_pos")?.ok_or_else(|| r.missing("sensor_pos"))?;
    let positions = per_sensor(r, "sensor_pos", &pos, None, s, 3)?;
    let f = pos.shape[0];
    let ori = r.floats_with_gaps("sensor_oris")?.ok_or_else(|| r.missing("sensor_oris"))?;
    let rotations = per_sensor(r, "sensor_oris", &ori, Some(f), s, 9)?;
    let mask = r.bools("sensor_masks")?.ok_or_else(|| r.missing("sensor_masks"))?;
    r.check_shape("sensor_masks", &mask.shape, &[Some(f), Some(s)])?;
    let readings = vec3s(&positions)
        .into_iter()
        .zip(mat3s(&rotations))
        .map(|(position, rotation)| SensorReading { position, rotation })
        .collect();
    Ok((f, readings, mask.data))
}

/// Whether an archive is in the EM-POSE real-data layout: sensor readings
/// without this project's `sensor_names`.
fn is_empose_layout(r: &NpzReader) -> bool {
    r.has("sensor_pos") && !r.has("sensor_names")
}

/// The keys of [`Recording::offsets`] and of [`Recording::worn_offsets`].
const OFFSET_KEYS: [&str; 3] = ["offset_means", "offset_covs", "offset_r"];
const WORN_OFFSET_KEYS: [&str; 3] = ["worn_offset_means", "worn_offset_covs", "worn_offset_r"];

fn read_offsets(r: &mut NpzReader, keys: [&str; 3], s: usize) -> Result<Option<SubjectOffsets>, NpzError> {
    let Some(means) = r.floats(keys[0])? else { return Ok(None) };
    r.check_shape(keys[0], &means.shape, &[Some(s), Some(3)])?;
    let covs = r.floats(keys[1])?.ok_or_else(|| r.missing(keys[1]))?;
    r.check_shape(keys[1], &covs.shape, &[Some(s), Some(3), Some(3)])?;
    let rot = r.floats(keys[2])?.ok_or_else(|| r.missing(keys[2]))?;
    r.check_shape(keys[2], &rot.shape, &[Some(s), Some(3), Some(3)])?;
    Ok(Some(SubjectOffsets { means: vec3s(&means.data), covs: mat3s(&covs.data), rotations: mat3s(&rot.data) }))
}
