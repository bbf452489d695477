//! AMASS motion files (`.npz`): SMPL (72 pose values) or SMPL-H (156) axis-angle
//! poses, `betas`, `trans`, and `mocap_framerate` (or `mocap_frame_rate`), read as
//! motion clips on the SMPL / SMPL-H skeleton.

use std::path::Path;

use empose_math::{skeletons, vec3s};
use empose_npz::{NpzError, NpzReader};

use crate::clip::MotionClip;

impl MotionClip {
    /// Reads an AMASS `.npz`; the joints are SMPL's 24 or SMPL-H's 52.
    pub fn from_amass(path: &Path) -> Result<Self, NpzError> {
        Self::from_amass_reader(NpzReader::open(path)?)
    }

    /// Reads an AMASS archive already open (a file or bytes).
    pub fn from_amass_reader(mut r: NpzReader) -> Result<Self, NpzError> {
        let poses = r.require_floats("poses")?;
        r.check_shape("poses", &poses.shape, &[None, None])?;
        let (frames, width) = (poses.shape[0], poses.shape[1]);
        let names: Vec<String> = match width {
            72 => skeletons::SMPL_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            156 => skeletons::smplh_joint_names(),
            other => {
                return Err(r.invalid("poses", format!("{other} values per frame; expected 72 (SMPL) or 156 (SMPL-H)")));
            }
        };
        let trans = r.require_floats("trans")?;
        r.check_shape("trans", &trans.shape, &[Some(frames), Some(3)])?;
        let betas = r.floats("betas")?.map(|b| b.data).unwrap_or_default();
        // Clips store float32: values past these bounds are not motion and would
        // not survive the clip's own writer.
        r.check_within("poses", &poses.data, 1e3, "axis-angle rotations (radians)")?;
        r.check_within("trans", &trans.data, 1e4, "translations (metres)")?;
        r.check_within("betas", &betas, 1e3, "shape coefficients")?;
        let rate = match r.floats("mocap_framerate")? {
            Some(v) => v,
            None => r.floats("mocap_frame_rate")?.ok_or_else(|| r.missing("mocap_framerate"))?,
        };
        let fps = crate::clip::check_fps(&r, "mocap_framerate", &rate.data)?;
        let name = r.path().file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(Self {
            joint_names: names,
            poses: vec3s(&poses.data),
            trans: vec3s(&trans.data),
            betas,
            fps,
            source: format!("AMASS {name}"),
            retarget_deg: None,
            retarget_check: None,
        })
    }
}
