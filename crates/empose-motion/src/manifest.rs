//! `manifest.json` of an imported motion folder, as a type: every clip with its
//! dataset, content type, split, checks, quarantine and sampling weight; the
//! inputs that failed; totals per split and dataset. `motion import` writes it;
//! training and evaluation read it. A hand-written manifest needs only each
//! clip's `file` and `split`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::split::Split;

/// The manifest's file name in a motion folder.
pub const FILE_NAME: &str = "manifest.json";

/// An imported motion folder's manifest.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Manifest {
    /// Every clip written.
    pub clips: Vec<ManifestClip>,
    /// The inputs that failed, with why.
    #[serde(default)]
    pub failed: Vec<FailedInput>,
    /// Clips and frames per split, in all and per dataset.
    #[serde(default)]
    pub splits: BTreeMap<Split, SplitTotals>,
    /// Each dataset's sampling weight and share of the weighted training frames.
    #[serde(default)]
    pub datasets: BTreeMap<String, DatasetShare>,
    /// Largest reference-pose deviation of any clip, degrees.
    #[serde(default)]
    pub reference_max_deg: f64,
    /// Frames outside the anatomical limits as retargeted (frame-weighted).
    #[serde(default)]
    pub outside_limits_frac: Option<f64>,
    /// The same after the twist repair.
    #[serde(default)]
    pub outside_limits_frac_repaired: Option<f64>,
    /// Frames the twist repair changed.
    #[serde(default)]
    pub twist_repair_frac: Option<f64>,
    /// Clips outside the limits on more than this fraction of frames are quarantined.
    #[serde(default)]
    pub quarantine_above_outside_frac: Option<f64>,
    /// Which fraction the quarantine reads.
    #[serde(default)]
    pub quarantine_on: String,
    /// Clips quarantined.
    #[serde(default)]
    pub quarantined: usize,
    /// How splits were assigned.
    #[serde(default)]
    pub split_rule: String,
}

/// One clip of the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestClip {
    /// The clip's file, relative to the folder.
    pub file: String,
    /// Its split.
    pub split: Split,
    /// The input file it was made from.
    #[serde(default)]
    pub source: String,
    /// Its dataset (the input folder's name).
    #[serde(default)]
    pub dataset: String,
    /// Its content type (`split::content_of`).
    #[serde(default)]
    pub content: String,
    /// Frames and rate as written.
    #[serde(default)]
    pub frames: usize,
    #[serde(default)]
    pub fps: f64,
    /// The joint map it came through.
    #[serde(default)]
    pub map: String,
    /// Training sampling weight per frame.
    #[serde(default = "one")]
    pub weight: f64,
    /// Bone-direction agreement with the source, degrees (mean, max).
    #[serde(default)]
    pub retarget_mean_deg: f64,
    #[serde(default)]
    pub retarget_max_deg: f64,
    /// The reference pose against the T-pose, degrees.
    #[serde(default)]
    pub reference_max_deg: f64,
    /// Joint angles against the source's (`JointAngleCheck`), degrees (mean, max).
    #[serde(default)]
    pub joint_angle_mean_deg: Option<f64>,
    #[serde(default)]
    pub joint_angle_max_deg: Option<f64>,
    /// Frames outside the anatomical limits as retargeted.
    #[serde(default)]
    pub outside_limits_frac: Option<f64>,
    /// Frames the twist repair changed.
    #[serde(default)]
    pub twist_repair_frac: Option<f64>,
    /// Frames outside the limits after the twist repair.
    #[serde(default)]
    pub outside_limits_frac_repaired: Option<f64>,
    /// More than the import's threshold of its frames outside the limits (as
    /// written); what training leaves out of it: [`Quarantine`].
    #[serde(default)]
    pub quarantined: bool,
    /// The frames outside the limits in the clip as written (after the twist
    /// repair), as half-open ranges `[start, end)`; absent in manifests made
    /// before imports recorded them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outside_frames: Option<Vec<[usize; 2]>>,
}

/// What training leaves out of the motion outside the anatomical limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quarantine {
    /// Every window that holds a frame outside the limits, in every clip; a
    /// quarantined clip without its frames recorded, whole.
    #[default]
    Frames,
    /// The quarantined clips whole, the others kept whole (the rule before the
    /// frames were recorded).
    Clips,
}

impl Quarantine {
    /// The rule of runs whose options do not name one (made before the frames were recorded).
    pub fn before_frames() -> Self {
        Self::Clips
    }
}

impl ManifestClip {
    /// The frames training leaves out of this clip under `rule` (empty: none),
    /// or `None` when it leaves out the whole clip.
    pub fn left_out(&self, rule: Quarantine) -> Option<&[[usize; 2]]> {
        match (rule, &self.outside_frames) {
            (Quarantine::Frames, Some(ranges)) => Some(ranges),
            _ if self.quarantined => None,
            _ => Some(&[]),
        }
    }

    /// Frames training may draw from under `rule`.
    fn trainable_frames(&self, rule: Quarantine) -> usize {
        let outside = |r: &[[usize; 2]]| r.iter().map(|[a, b]| b.saturating_sub(*a)).sum::<usize>();
        self.left_out(rule).map_or(0, |r| self.frames.saturating_sub(outside(r)))
    }
}

fn one() -> f64 {
    1.0
}

/// An input that could not be imported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedInput {
    /// The input path.
    pub input: String,
    /// What went wrong.
    pub error: String,
}

/// Clips and frames of one split.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SplitTotals {
    /// In all.
    pub clips: usize,
    pub frames: usize,
    /// Per dataset.
    #[serde(default)]
    pub datasets: BTreeMap<String, Totals>,
}

/// A count of clips and frames.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Totals {
    /// Clips.
    pub clips: usize,
    /// Frames.
    pub frames: usize,
}

/// A dataset's sampling weight and its share of the weighted training frames.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DatasetShare {
    /// Weight per frame.
    pub weight: f64,
    /// Share of the training frames times weight, the frames outside the limits left out.
    /// Training draws windows, and a frame left out takes every window holding it, so the
    /// windows' shares (which `train` logs) differ from this by a point or so.
    pub train_share: f64,
}

/// A manifest that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct ManifestError {
    path: PathBuf,
    message: String,
}

impl Manifest {
    /// A manifest of `clips` with their splits assigned (per dataset, so that
    /// each keeps its own validation and test clips: [`split::assign`](crate::split::assign)
    /// on the source names and content types), each clip's sampling weight from
    /// `weights` (the last entry naming its dataset; 1 without), and the totals
    /// per split and dataset and each dataset's share of the weighted training frames.
    /// The import-wide checks are left for the importer to fill in.
    pub fn assemble(mut clips: Vec<ManifestClip>, failed: Vec<FailedInput>, weights: &[(String, f64)]) -> Self {
        let weight_of = |d: &str| weights.iter().rev().find(|(n, _)| n == d).map_or(1.0, |(_, w)| *w);
        let datasets: std::collections::BTreeSet<String> = clips.iter().map(|c| c.dataset.clone()).collect();
        for d in &datasets {
            let members: Vec<usize> = (0..clips.len()).filter(|&i| clips[i].dataset == *d).collect();
            let own: Vec<(String, String)> =
                members.iter().map(|&i| (clips[i].source.clone(), clips[i].content.clone())).collect();
            for (&i, split) in members.iter().zip(crate::split::assign(&own)) {
                clips[i].split = split;
                clips[i].weight = weight_of(d);
            }
        }
        let totals = |want: Split| {
            let mut t = SplitTotals::default();
            for d in &datasets {
                t.datasets.insert(d.clone(), Totals::default());
            }
            for c in clips.iter().filter(|c| c.split == want) {
                t.clips += 1;
                t.frames += c.frames;
                let d = t.datasets.entry(c.dataset.clone()).or_default();
                d.clips += 1;
                d.frames += c.frames;
            }
            t
        };
        let train_mass = |d: &str| -> f64 {
            let frames = clips.iter().filter(|c| c.split == Split::Train && c.dataset == d);
            frames.map(|c| c.trainable_frames(Quarantine::default()) as f64).sum::<f64>() * weight_of(d)
        };
        let total: f64 = datasets.iter().map(|d| train_mass(d)).sum();
        Self {
            failed,
            splits: [Split::Train, Split::Validation, Split::Test].into_iter().map(|s| (s, totals(s))).collect(),
            datasets: datasets
                .iter()
                .map(|d| {
                    (d.clone(), DatasetShare { weight: weight_of(d), train_share: train_mass(d) / total.max(1e-12) })
                })
                .collect(),
            quarantined: clips.iter().filter(|c| c.quarantined).count(),
            split_rule: crate::split::RULE.into(),
            clips,
            ..Self::default()
        }
    }

    /// Reads `DIR/manifest.json`.
    pub fn read(dir: &Path) -> Result<Self, ManifestError> {
        let path = dir.join(FILE_NAME);
        let text = std::fs::read_to_string(&path).map_err(|e| ManifestError {
            path: path.clone(),
            message: format!("{e}; make a manifest with `empose motion import`"),
        })?;
        Self::parse(&text, &path)
    }

    /// Parses manifest JSON; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ManifestError> {
        let err = |message: String| ManifestError { path: path.to_path_buf(), message };
        let m: Self = serde_json::from_str(text).map_err(|e| err(format!("not a manifest: {e}")))?;
        if let Some(c) = m.clips.iter().find(|c| !(c.weight.is_finite() && c.weight > 0.0)) {
            return Err(err(format!("clip '{}' has weight {}; weights must be positive", c.file, c.weight)));
        }
        Ok(m)
    }

    /// Writes `DIR/manifest.json` atomically.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        empose_io::write_bytes(&dir.join(FILE_NAME), text.as_bytes())
    }

    /// The clips of `split` of `datasets` (empty: all), in manifest order, at
    /// most `limit`; training leaves out the quarantined clips whole.
    pub fn select(&self, split: Split, datasets: &[String], limit: Option<usize>) -> Vec<&ManifestClip> {
        self.select_by(split, datasets, limit, Quarantine::Clips)
    }

    /// As [`Self::select`], with training leaving out what `rule` says (the
    /// clips it would leave out whole are not listed).
    pub fn select_by(
        &self,
        split: Split,
        datasets: &[String],
        limit: Option<usize>,
        rule: Quarantine,
    ) -> Vec<&ManifestClip> {
        self.clips
            .iter()
            .filter(|c| c.split == split && !(split == Split::Train && c.left_out(rule).is_none()))
            .filter(|c| datasets.is_empty() || datasets.contains(&c.dataset))
            .take(limit.unwrap_or(usize::MAX))
            .collect()
    }

    /// The datasets the manifest names.
    pub fn dataset_names(&self) -> std::collections::BTreeSet<&str> {
        self.clips.iter().map(|c| c.dataset.as_str()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_minimal_manifest_reads_and_a_written_one_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(FILE_NAME), r#"{"clips": [{"file": "a.npz", "split": "train"}]}"#).unwrap();
        let m = Manifest::read(dir.path()).unwrap();
        assert_eq!((m.clips[0].weight, m.clips[0].quarantined), (1.0, false));
        let mut full = m.clone();
        full.clips.push(ManifestClip {
            file: "b.npz".into(),
            split: Split::Test,
            quarantined: true,
            outside_frames: Some(vec![[2, 5], [8, 9]]),
            ..m.clips[0].clone()
        });
        full.splits.insert(Split::Test, SplitTotals { clips: 1, frames: 10, datasets: BTreeMap::new() });
        full.write(dir.path()).unwrap();
        assert_eq!(Manifest::read(dir.path()).unwrap(), full);
        assert_eq!(full.select(Split::Train, &[], None).len(), 1);
        assert_eq!(full.select(Split::Test, &[], None)[0].file, "b.npz");
        std::fs::write(dir.path().join(FILE_NAME), r#"{"clips": [{"file": "a.npz", "split": "tran"}]}"#).unwrap();
        let err = Manifest::read(dir.path()).unwrap_err().to_string();
        assert!(err.contains("manifest.json") && err.contains("tran"), "{err}");
    }

    fn clip(dataset: &str, source: &str, frames: usize, quarantined: bool) -> ManifestClip {
        ManifestClip {
            file: format!("{source}.npz"),
            split: Split::Train,
            source: source.into(),
            dataset: dataset.into(),
            content: "all".into(),
            frames,
            fps: 60.0,
            map: String::new(),
            weight: 1.0,
            retarget_mean_deg: 0.0,
            retarget_max_deg: 0.0,
            reference_max_deg: 0.0,
            joint_angle_mean_deg: None,
            joint_angle_max_deg: None,
            outside_limits_frac: None,
            twist_repair_frac: None,
            outside_limits_frac_repaired: None,
            quarantined,
            outside_frames: None,
        }
    }

    #[test]
    fn training_leaves_out_the_frames_outside_the_limits_or_the_clips_whole() {
        let mut m = Manifest::default();
        // Quarantined with its frames recorded, quarantined without, and clean
        // but for two frames.
        m.clips.push(ManifestClip { outside_frames: Some(vec![[10, 60]]), ..clip("a", "q", 100, true) });
        m.clips.push(clip("a", "old", 100, true));
        m.clips.push(ManifestClip { outside_frames: Some(vec![[0, 1], [99, 100]]), ..clip("a", "c", 100, false) });
        let files =
            |rule| m.select_by(Split::Train, &[], None, rule).iter().map(|c| c.file.clone()).collect::<Vec<_>>();
        assert_eq!(files(Quarantine::Frames), ["q.npz", "c.npz"]);
        assert_eq!(files(Quarantine::Clips), ["c.npz"]);
        assert_eq!(m.clips[0].left_out(Quarantine::Frames), Some(&[[10, 60]][..]));
        assert_eq!(m.clips[0].left_out(Quarantine::Clips), None);
        assert_eq!(m.clips[2].left_out(Quarantine::Clips), Some(&[][..]), "the clip rule keeps a clean clip whole");
        assert_eq!(m.clips[1].left_out(Quarantine::Frames), None, "no frames recorded: the whole clip");
        assert_eq!([0, 1, 2].map(|i| m.clips[i].trainable_frames(Quarantine::Frames)), [50, 0, 98]);
        // Ranges past the clip (a hand-edited manifest) do not underflow.
        let odd = ManifestClip { outside_frames: Some(vec![[90, 500], [7, 3]]), ..clip("a", "o", 100, false) };
        assert_eq!(odd.trainable_frames(Quarantine::Frames), 0);
        let m = Manifest::assemble(m.clips.clone(), Vec::new(), &[]);
        let c = m.clips.iter().find(|c| c.file == "c.npz").unwrap();
        assert_eq!(c.outside_frames, Some(vec![[0, 1], [99, 100]]), "the ranges survive assembly");
    }

    #[test]
    fn assembling_splits_each_dataset_on_its_own_and_weights_the_training_share() {
        let a: Vec<ManifestClip> = (0..40).map(|i| clip("a", &format!("a{i:02}.bvh"), 100, i == 0)).collect();
        let b: Vec<ManifestClip> = (0..40).map(|i| clip("b", &format!("b{i:02}.bvh"), 50, false)).collect();
        let failed = vec![FailedInput { input: "x.bvh".into(), error: "bad".into() }];
        let m = Manifest::assemble([a.clone(), b].concat(), failed.clone(), &[("b".into(), 2.0), ("b".into(), 4.0)]);
        assert_eq!(m.failed, failed);
        assert_eq!(m.quarantined, 1);
        // Each dataset is split as it would be alone.
        let alone = Manifest::assemble(a, Vec::new(), &[]);
        let splits_of =
            |m: &Manifest, d: &str| m.clips.iter().filter(|c| c.dataset == d).map(|c| c.split).collect::<Vec<_>>();
        assert_eq!(splits_of(&m, "a"), splits_of(&alone, "a"));
        for d in ["a", "b"] {
            for s in [Split::Validation, Split::Test] {
                assert!(m.splits[&s].datasets[d].clips > 0, "{d} has {s} clips");
            }
        }
        // The last weight given wins; totals add up; shares are frames x weight, quarantine out.
        assert!(m.clips.iter().all(|c| c.weight == if c.dataset == "b" { 4.0 } else { 1.0 }));
        let total: usize = m.splits.values().map(|t| t.frames).sum();
        assert_eq!(total, 40 * 100 + 40 * 50);
        let train = |d: &str, w: f64| {
            let c = m.clips.iter().filter(|c| c.dataset == d && c.split == Split::Train && !c.quarantined);
            c.map(|c| c.frames as f64 * w).sum::<f64>()
        };
        let (ta, tb) = (train("a", 1.0), train("b", 4.0));
        assert!((m.datasets["a"].train_share - ta / (ta + tb)).abs() < 1e-12);
        assert!((m.datasets["a"].train_share + m.datasets["b"].train_share - 1.0).abs() < 1e-12);
        assert_eq!(m.split_rule, crate::split::RULE);
    }
}
