//! The checkpoint sidecar: architecture, sizes, sensors, body model and
//! normalisation, everything needed to rebuild the network around its weights.

use std::path::Path;

use empose_body::Vec3;
use empose_sensors::SensorOffset;
use serde::{Deserialize, Serialize};

use crate::ModelError;

/// Which estimator (paper Sec. 5 and the baselines of Sec. 6.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    /// Unidirectional LSTM initial estimate + N learned gradient steps (causal).
    LgdRnn,
    /// Per-frame MLP initial estimate + N learned gradient steps (causal).
    Lgd,
    /// Bidirectional LSTM regressing pose and shape (offline only).
    Birnn,
    /// Frame-wise residual MLP regressing pose and shape (causal).
    Resnet,
}

impl Arch {
    /// Parses `lgd-rnn`, `lgd`, `birnn`, `resnet`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "lgd-rnn" => Some(Self::LgdRnn),
            "lgd" => Some(Self::Lgd),
            "birnn" => Some(Self::Birnn),
            "resnet" => Some(Self::Resnet),
            _ => None,
        }
    }

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::LgdRnn => "lgd-rnn",
            Self::Lgd => "lgd",
            Self::Birnn => "birnn",
            Self::Resnet => "resnet",
        }
    }

    /// Whether a frame's estimate depends only on it and earlier frames.
    pub fn causal(self) -> bool {
        self != Self::Birnn
    }

    /// Whether the estimate is refined by learned gradient descent.
    pub fn uses_lgd(self) -> bool {
        matches!(self, Self::LgdRnn | Self::Lgd)
    }
}

/// Network sizes; the defaults are the authors'.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sizes {
    /// LSTM hidden size of the LGD-RNN initialiser (authors: 512).
    pub rnn_hidden: usize,
    /// LSTM layers (authors: 2).
    pub rnn_layers: usize,
    /// Width of the LGD pose/shape MLPs and of the `lgd` initialiser (authors: 512).
    pub mlp_hidden: usize,
    /// Residual blocks of two layers in those MLPs (authors: 2).
    pub mlp_blocks: usize,
    /// LGD iterations N (authors: 4; 2 in the published 6-sensor command).
    pub iterations: usize,
    /// LGD step alpha (authors: 0.1).
    pub alpha: f32,
    /// BiRNN hidden size per direction (authors: 1024).
    pub birnn_hidden: usize,
    /// ResNet width (authors: 1024).
    pub resnet_hidden: usize,
    /// ResNet residual blocks (authors: 2).
    pub resnet_blocks: usize,
    /// The temporal gate on the final estimate (LGD-RNN only; not in the paper,
    /// see `gate`): the estimator's own smoothing, learned end to end.
    #[serde(default)]
    pub gate: bool,
}

impl Default for Sizes {
    fn default() -> Self {
        Self {
            rnn_hidden: 512,
            rnn_layers: 2,
            mlp_hidden: 512,
            mlp_blocks: 2,
            iterations: 4,
            alpha: 0.1,
            birnn_hidden: 1024,
            resnet_hidden: 1024,
            resnet_blocks: 2,
            gate: false,
        }
    }
}

/// Which rotation the inputs are expressed relative to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reference {
    /// The anchor sensor's orientation, low-passed causally (time constant
    /// [`SMOOTHING_TAU_S`]): invariant to heading, so a long stream never drifts out
    /// of what training saw, yet the anchor's noise is not copied straight into
    /// the root orientation (the default).
    Smoothed,
    /// The anchor sensor's orientation in the same frame.
    EveryFrame,
    /// The anchor sensor's orientation in the first frame of the window or stream,
    /// as the authors normalise (they use the true root of the first frame).
    FirstFrame,
}

/// Time constant of [`Reference::Smoothed`], seconds.
pub const SMOOTHING_TAU_S: f64 = 0.1;

/// Which parts of each sensor reading the estimator sees (Table 3's "pos only" /
/// "ori only" ablations switch one off, in the input and in L_r alike).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inputs {
    /// Sensor positions.
    pub positions: bool,
    /// Sensor orientations.
    pub orientations: bool,
}

impl Default for Inputs {
    fn default() -> Self {
        Self { positions: true, orientations: true }
    }
}

/// What the estimator models of the subject's sensor offsets O_p (paper Sec. 5.3);
/// Table 3's "no t" and "no [R|t]" ablations model less of them than they are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum OffsetModel {
    /// Rotation and translation: training draws both, and the calibrated offsets
    /// are taken out of every reading before estimation (the default).
    #[default]
    #[serde(rename = "full")]
    Full,
    /// "no t": training draws the rotations only (translations zero), and only the
    /// calibrated rotations are taken out; a real sensor's lift off the skin stays in.
    #[serde(rename = "no-t")]
    NoTranslation,
    /// "no [R|t]": training puts the sensors on the skin, and the network sees the
    /// raw readings, offsets and all.
    #[serde(rename = "no-rt")]
    Raw,
}

impl OffsetModel {
    /// Parses `full`, `no-t`, `no-rt`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "full" => Some(Self::Full),
            "no-t" => Some(Self::NoTranslation),
            "no-rt" => Some(Self::Raw),
            _ => None,
        }
    }

    /// The part of `offsets` this model knows of, the part taken out of the
    /// readings (empty: nothing is).
    pub fn modelled(self, offsets: &[SensorOffset]) -> Vec<SensorOffset> {
        match self {
            Self::Full => offsets.to_vec(),
            Self::NoTranslation => {
                offsets.iter().map(|o| SensorOffset { translation: Vec3::zeros(), rotation: o.rotation }).collect()
            }
            Self::Raw => Vec::new(),
        }
    }
}

/// Everything in a checkpoint besides the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Sidecar format version.
    pub format: u32,
    /// The architecture.
    pub arch: Arch,
    /// Network sizes.
    pub sizes: Sizes,
    /// Sensor names in input order (placement names of the body model).
    pub sensors: Vec<String>,
    /// The sensor whose pose removes translation and rotation from the inputs.
    pub anchor: String,
    /// Body-model id the checkpoint was trained on.
    pub body_model: String,
    /// Joints whose rotations are estimated, in parameter order (root first).
    pub joints: Vec<String>,
    /// Shape coefficients estimated.
    pub shape_dims: usize,
    /// Input rotation reference.
    pub reference: Reference,
    /// Which sensor quantities are used.
    #[serde(default)]
    pub inputs: Inputs,
    /// Frame rate the estimator runs at, frames/s: the rate of its training windows
    /// (sidecars without it were trained at 60).
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// What the estimator models of the sensor offsets (sidecars without it: all).
    #[serde(default)]
    pub offsets: OffsetModel,
    /// Learned gradient steps (Eq. 5) run at inference, when not the `sizes.iterations`
    /// it was trained with: a learned step keeps descending L_r past the steps it was
    /// trained for, which helps most on motion unlike the training data (docs/estimator.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inference_iterations: Option<usize>,
    /// Learned gradient steps on frames where every sensor is present, when more
    /// than the steps of the other frames: steps past training were measured to
    /// drift where a sensor is missing, not where all are present (docs/estimator.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub complete_iterations: Option<usize>,
    /// Where `eval` and `infer` fit a frame of the estimate to its sensors: only
    /// where the estimate disagrees with them by more than a gate (docs/fit.md,
    /// "Refitting only where the learned estimate disagrees with its sensors").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refit: Option<RefitConfig>,
    /// How the weights were made (command, data, steps, seed); free-form record.
    #[serde(default)]
    pub training: serde_json::Value,
}

fn default_fps() -> f64 {
    60.0
}

/// A checkpoint's refit gate and the anchor of its fitted frames, as chosen for
/// it (the fit itself lives in empose-fit; this is its setting).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RefitConfig {
    /// A frame is fitted when a sensor of its prediction is farther than this from its reading, mm.
    pub position_mm: f64,
    /// The same for orientations, degrees.
    pub orientation_deg: f64,
    /// A fitted frame is held near its prediction by this sigma per rotation component, degrees.
    pub anchor_deg: f64,
    /// The same for the root translation, mm.
    pub anchor_mm: f64,
    /// Fit only frames where every sensor is present (sidecars without it: every frame the gate opens on).
    #[serde(default)]
    pub complete_frames_only: bool,
    /// A frame is fitted only once its prediction and the ones before it have
    /// disagreed this many frames in a row, or right after a fitted frame
    /// (sidecars without it: 1, every frame that disagrees).
    #[serde(default = "one_frame")]
    pub persistence_frames: usize,
    /// Ease each correction into the output with this time constant, frames
    /// (sidecars without it: none, each taken in the frame it is fitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub easing_frames: Option<f64>,
    /// lambda_p, the pose prior's weight in the fitted frames (sidecars without it: 0.1, the free fit's).
    #[serde(default = "free_fit_prior_weight")]
    pub prior_weight: f64,
}

fn free_fit_prior_weight() -> f64 {
    0.1
}

fn one_frame() -> usize {
    1
}

/// Frame rates a checkpoint may declare, frames/s.
pub const FPS_RANGE: std::ops::RangeInclusive<f64> = 1.0..=1000.0;

/// The most learned gradient steps a checkpoint may run per frame, trained or at inference.
pub const MAX_STEPS: usize = 64;

/// The most frames a refit's disagreement may be asked to last before a frame is fitted.
pub const MAX_PERSISTENCE: usize = 1000;

/// The sidecar format this code reads and writes.
pub const FORMAT: u32 = 1;

impl ModelConfig {
    /// Values per frame of network input: all positions, then all orientations (row-major).
    pub fn input_len(&self) -> usize {
        self.sensors.len() * 12
    }

    /// Pose parameters (axis-angle per estimated joint).
    pub fn pose_len(&self) -> usize {
        self.joints.len() * 3
    }

    /// All parameters Omega: pose then shape.
    pub fn param_len(&self) -> usize {
        self.pose_len() + self.shape_dims
    }

    /// Learned gradient steps per frame at inference.
    pub fn inference_steps(&self) -> usize {
        self.inference_iterations.unwrap_or(self.sizes.iterations)
    }

    /// Learned gradient steps per frame at inference on frames where every sensor
    /// is present (never fewer than [`Self::inference_steps`]).
    pub fn complete_steps(&self) -> usize {
        self.complete_iterations.unwrap_or(0).max(self.inference_steps())
    }

    /// Index of the anchor sensor.
    pub fn anchor_index(&self) -> usize {
        self.sensors.iter().position(|s| s == &self.anchor).unwrap_or(0)
    }

    /// Whether the network was trained on random subsets of its sensors (`train
    /// --subsets`), so that a recording may lack some of them.
    pub fn any_subset(&self) -> bool {
        self.training["augment"]["subsets"].as_u64().is_some_and(|k| k > 0)
    }

    /// Reads `config.json` of a checkpoint directory.
    pub fn read(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ModelError::Config { path: path.display().to_string(), message: e.to_string() })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses sidecar JSON; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ModelError> {
        let err = |message: String| ModelError::Config { path: origin.to_string(), message };
        let c: Self = serde_json::from_str(text).map_err(|e| err(format!("not a checkpoint sidecar: {e}")))?;
        if c.format != FORMAT {
            return Err(err(format!("format {} (this build reads format {FORMAT})", c.format)));
        }
        if c.sensors.is_empty() || !c.sensors.contains(&c.anchor) {
            return Err(err(format!("anchor sensor '{}' is not among the sensors {:?}", c.anchor, c.sensors)));
        }
        if c.sizes.gate && c.arch != Arch::LgdRnn {
            return Err(err(format!("sizes.gate needs the lgd-rnn architecture, not '{}'", c.arch.name())));
        }
        let z = &c.sizes;
        // A network has at least one layer of at least one unit; blocks and LGD
        // iterations may be none.
        for (name, v, min, max) in [
            ("sizes.rnn_hidden", z.rnn_hidden, 1, 1 << 14),
            ("sizes.rnn_layers", z.rnn_layers, 1, 16),
            ("sizes.mlp_hidden", z.mlp_hidden, 1, 1 << 14),
            ("sizes.mlp_blocks", z.mlp_blocks, 0, 64),
            ("sizes.iterations", z.iterations, 0, MAX_STEPS),
            ("inference_iterations", c.inference_steps(), 0, MAX_STEPS),
            (
                "complete_iterations",
                c.complete_iterations.unwrap_or(c.inference_steps()),
                c.inference_steps(),
                MAX_STEPS,
            ),
            ("sizes.birnn_hidden", z.birnn_hidden, 1, 1 << 14),
            ("sizes.resnet_hidden", z.resnet_hidden, 1, 1 << 14),
            ("sizes.resnet_blocks", z.resnet_blocks, 0, 64),
            ("shape_dims", c.shape_dims, 0, 1 << 10),
        ] {
            if !(min..=max).contains(&v) {
                return Err(err(format!("{name} = {v}: expected {min} to {max}")));
            }
        }
        if !FPS_RANGE.contains(&c.fps) {
            return Err(err(format!("fps must be within 1..=1000 frames/s, found {}", c.fps)));
        }
        if let Some(r) = &c.refit {
            for (name, v) in [
                ("refit.position_mm", r.position_mm),
                ("refit.orientation_deg", r.orientation_deg),
                ("refit.anchor_deg", r.anchor_deg),
                ("refit.anchor_mm", r.anchor_mm),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(err(format!("{name} = {v}: expected a positive number")));
                }
            }
            if !(r.prior_weight.is_finite() && r.prior_weight >= 0.0) {
                return Err(err(format!("refit.prior_weight = {}: expected a number >= 0", r.prior_weight)));
            }
            if let Some(tau) = r.easing_frames.filter(|&t| !(t.is_finite() && t > 0.0)) {
                return Err(err(format!("refit.easing_frames = {tau}: expected a positive number of frames")));
            }
            if !(1..=MAX_PERSISTENCE).contains(&r.persistence_frames) {
                let k = r.persistence_frames;
                return Err(err(format!("refit.persistence_frames = {k}: expected 1 to {MAX_PERSISTENCE}")));
            }
        }
        if c.arch.uses_lgd() && !(c.sizes.alpha.is_finite()) {
            return Err(err("sizes.alpha must be finite".into()));
        }
        Ok(c)
    }

    /// Writes the sidecar as pretty JSON, atomically (temp file, then rename).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        empose_io::write_bytes(path, serde_json::to_string_pretty(self).map_err(std::io::Error::other)?.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIDECAR: &str = r#"{"format": 1, "arch": "lgd-rnn", "sizes": {"rnn_hidden": 8},
        "sensors": ["back", "head"], "anchor": "back", "body_model": "empose-open-cmu_mb",
        "joints": ["Hips"], "shape_dims": 10, "reference": "smoothed"}"#;

    #[test]
    fn inference_steps_default_to_the_trained_ones_and_must_be_sane() {
        let trained = ModelConfig::parse(SIDECAR, "c.json").unwrap();
        assert_eq!((trained.inference_iterations, trained.inference_steps()), (None, trained.sizes.iterations));
        let with =
            |n: &str| SIDECAR.replacen("\"format\": 1", &format!("\"format\": 1, \"inference_iterations\": {n}"), 1);
        assert_eq!(ModelConfig::parse(&with("7"), "c.json").unwrap().inference_steps(), 7);
        let err = ModelConfig::parse(&with("65"), "c.json").unwrap_err().to_string();
        assert!(err.contains("c.json") && err.contains("inference_iterations = 65: expected 0 to 64"), "{err}");
        // A sidecar without the field is written without it.
        assert!(!serde_json::to_string(&trained).unwrap().contains("inference_iterations"));
        // Steps on complete frames: never fewer than on the others.
        assert_eq!(trained.complete_steps(), trained.inference_steps());
        let complete = |n: &str, k: &str| {
            with(n).replacen("\"format\": 1", &format!("\"format\": 1, \"complete_iterations\": {k}"), 1)
        };
        assert_eq!(ModelConfig::parse(&complete("4", "8"), "c.json").unwrap().complete_steps(), 8);
        let err = ModelConfig::parse(&complete("4", "3"), "c.json").unwrap_err().to_string();
        assert!(err.contains("complete_iterations = 3: expected 4 to 64"), "{err}");
        assert!(!serde_json::to_string(&trained).unwrap().contains("complete_iterations"));
    }

    #[test]
    fn a_refit_setting_is_optional_and_must_be_positive() {
        assert_eq!(ModelConfig::parse(SIDECAR, "c.json").unwrap().refit, None);
        let with = |r: &str| SIDECAR.replacen("\"format\": 1", &format!("\"format\": 1, \"refit\": {r}"), 1);
        let good = r#"{"position_mm": 60, "orientation_deg": 30, "anchor_deg": 2, "anchor_mm": 4}"#;
        let c = ModelConfig::parse(&with(good), "c.json").unwrap();
        let refit = RefitConfig {
            position_mm: 60.0,
            orientation_deg: 30.0,
            anchor_deg: 2.0,
            anchor_mm: 4.0,
            complete_frames_only: false,
            persistence_frames: 1,
            easing_frames: None,
            prior_weight: 0.1,
        };
        assert_eq!(
            c.refit,
            Some(refit),
            "complete_frames_only defaults to false, persistence_frames to 1, prior_weight to 0.1"
        );
        let complete = with(&good.replace("}", r#", "complete_frames_only": true}"#));
        assert!(ModelConfig::parse(&complete, "c.json").unwrap().refit.unwrap().complete_frames_only);
        let lasting = with(&good.replace("}", r#", "persistence_frames": 3}"#));
        assert_eq!(ModelConfig::parse(&lasting, "c.json").unwrap().refit.unwrap().persistence_frames, 3);
        let err = ModelConfig::parse(&with(&good.replace("}", r#", "persistence_frames": 0}"#)), "c.json")
            .unwrap_err()
            .to_string();
        assert!(err.contains("refit.persistence_frames = 0: expected 1 to 1000"), "{err}");
        let eased = with(&good.replace("}", r#", "easing_frames": 8}"#));
        assert_eq!(ModelConfig::parse(&eased, "c.json").unwrap().refit.unwrap().easing_frames, Some(8.0));
        let err = ModelConfig::parse(&with(&good.replace("}", r#", "easing_frames": -2}"#)), "c.json")
            .unwrap_err()
            .to_string();
        assert!(err.contains("refit.easing_frames = -2: expected a positive number of frames"), "{err}");
        let free = with(&good.replace("}", r#", "prior_weight": 0}"#));
        assert_eq!(ModelConfig::parse(&free, "c.json").unwrap().refit.unwrap().prior_weight, 0.0);
        let err = ModelConfig::parse(&with(&good.replace("}", r#", "prior_weight": -0.1}"#)), "c.json")
            .unwrap_err()
            .to_string();
        assert!(err.contains("refit.prior_weight = -0.1: expected a number >= 0"), "{err}");
        assert_eq!(ModelConfig::parse(&serde_json::to_string(&c).unwrap(), "c.json").unwrap(), c);
        let err = ModelConfig::parse(&with(&good.replace("30", "-1")), "c.json").unwrap_err().to_string();
        assert!(
            err.contains("c.json") && err.contains("refit.orientation_deg = -1: expected a positive number"),
            "{err}"
        );
        let err = ModelConfig::parse(&with(r#"{"position_mm": 60}"#), "c.json").unwrap_err().to_string();
        assert!(err.contains("orientation_deg"), "{err}");
    }

    #[test]
    fn the_frame_rate_defaults_to_sixty_and_must_be_sane() {
        assert_eq!(ModelConfig::parse(SIDECAR, "c.json").unwrap().fps, 60.0);
        let with = |fps: &str| SIDECAR.replacen("\"format\": 1", &format!("\"format\": 1, \"fps\": {fps}"), 1);
        assert_eq!(ModelConfig::parse(&with("120"), "c.json").unwrap().fps, 120.0);
        for bad in ["0", "-60", "1e9"] {
            let err = ModelConfig::parse(&with(bad), "c.json").unwrap_err().to_string();
            assert!(err.contains("c.json") && err.contains("fps must be within"), "{bad}: {err}");
        }
        let huge = SIDECAR.replace("\"rnn_hidden\": 8", "\"rnn_hidden\": 8, \"iterations\": 1000000");
        let err = ModelConfig::parse(&huge, "c.json").unwrap_err().to_string();
        assert!(err.contains("c.json") && err.contains("sizes.iterations = 1000000: expected 0 to 64"), "{err}");
        // Found by the checkpoint_config fuzz target: an LSTM of no layers.
        let none = SIDECAR.replace("\"rnn_hidden\": 8", "\"rnn_hidden\": 8, \"rnn_layers\": 0");
        let err = ModelConfig::parse(&none, "c.json").unwrap_err().to_string();
        assert!(err.contains("sizes.rnn_layers = 0: expected 1 to 16"), "{err}");
    }

    #[test]
    fn the_offset_model_defaults_to_full_and_each_ablation_keeps_what_it_says() {
        assert_eq!(ModelConfig::parse(SIDECAR, "c.json").unwrap().offsets, OffsetModel::Full);
        let with = |m: &str| SIDECAR.replacen("\"format\": 1", &format!("\"format\": 1, \"offsets\": \"{m}\""), 1);
        for (name, m) in
            [("full", OffsetModel::Full), ("no-t", OffsetModel::NoTranslation), ("no-rt", OffsetModel::Raw)]
        {
            assert_eq!(ModelConfig::parse(&with(name), "c.json").unwrap().offsets, m);
            assert_eq!(OffsetModel::parse(name), Some(m));
        }
        let err = ModelConfig::parse(&with("some"), "c.json").unwrap_err().to_string();
        assert!(err.contains("c.json") && err.contains("unknown variant"), "{err}");
        let o = SensorOffset {
            translation: Vec3::new(0.01, -0.02, 0.03),
            rotation: empose_body::rotation::exp(&Vec3::new(0.3, 0.1, -0.2)),
        };
        assert_eq!(OffsetModel::Full.modelled(&[o]), vec![o]);
        let no_t = OffsetModel::NoTranslation.modelled(&[o]);
        assert_eq!((no_t[0].translation, no_t[0].rotation), (Vec3::zeros(), o.rotation));
        assert!(OffsetModel::Raw.modelled(&[o]).is_empty());
    }
}
