//! Clips of one split from an imported motion directory, and synthetic sensor
//! sequences read off them (paper Sec. 5.3), normalised exactly as inference does.

use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use crate::arms::Arms;
use crate::bends::Bends;
use empose_body::{rotation, BodyModel, Mat3, Pose, Vec3};
use empose_em::EmConfig;
use empose_model::gradient::{joint_positions, Scratch};
use empose_model::{Normalised, Normaliser, OffsetModel, ParamLayout};
use empose_motion::manifest::Quarantine;
use empose_motion::split::Split;
use empose_motion::MotionClip;
use empose_sensors::{Placement, RigState, SensorOffset, SensorReading, SensorRig, SensorSpec, Subject};

/// The clips of one split, as listed in `manifest.json` of `empose motion import`.
pub struct Clips {
    /// The clips.
    pub clips: Vec<MotionClip>,
    /// Their file names.
    pub names: Vec<String>,
    /// Training sampling weight per frame of each clip (the manifest's `weight`, default 1).
    pub weights: Vec<f64>,
    /// Frames of each clip that training windows must not hold (outside the
    /// anatomical limits), as `[start, end)` ranges; empty: none.
    pub left_out: Vec<Vec<[usize; 2]>>,
    /// The dataset of each clip (the manifest's `dataset`; empty: not from a manifest).
    pub datasets: Vec<String>,
}

impl Clips {
    /// Loads every clip of `split` ("train", "validation", "test") listed in
    /// `DIR/manifest.json`, of the manifest's `datasets` (empty: all), at most
    /// `limit` of them (in manifest order). Training leaves out clips the import
    /// quarantined (motion outside the anatomical limits); validation and test
    /// keep every clip.
    pub fn load(dir: &Path, split: Split, limit: Option<usize>, datasets: &[String]) -> Result<Self> {
        Self::load_by(dir, split, limit, datasets, Quarantine::Clips)
    }

    /// As [`Self::load`], training leaving out what `rule` says: with
    /// [`Quarantine::Frames`], every clip, each with the frames its windows
    /// must not hold.
    pub fn load_by(
        dir: &Path,
        split: Split,
        limit: Option<usize>,
        datasets: &[String],
        rule: Quarantine,
    ) -> Result<Self> {
        let path = dir.join(empose_motion::manifest::FILE_NAME);
        let manifest = empose_motion::Manifest::read(dir)?;
        let listed = manifest.select_by(split, datasets, limit, rule);
        if listed.is_empty() && !datasets.is_empty() {
            bail!(
                "{}: no clips of datasets {datasets:?} in split '{split}' (the manifest has {:?})",
                path.display(),
                manifest.dataset_names()
            );
        }
        if listed.is_empty() {
            bail!("{}: no clips in split '{split}'", path.display());
        }
        let (files, weights): (Vec<String>, Vec<f64>) = listed.iter().map(|c| (c.file.clone(), c.weight)).unzip();
        let of = listed.iter().map(|c| c.dataset.clone()).collect();
        let left_out = listed
            .iter()
            .map(|c| if split == Split::Train { c.left_out(rule).unwrap_or_default().to_vec() } else { Vec::new() })
            .collect();
        let clips = files
            .par_iter()
            .map(|f| MotionClip::read(&dir.join(f)).map_err(anyhow::Error::from))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { clips, names: files, weights, left_out, datasets: of })
    }

    /// Clips of equal weight.
    pub fn new(clips: Vec<MotionClip>, names: Vec<String>) -> Self {
        let weights = vec![1.0; clips.len()];
        let left_out = vec![Vec::new(); clips.len()];
        let datasets = vec![String::new(); clips.len()];
        Self { clips, names, weights, left_out, datasets }
    }

    /// Moves `joints` into their anatomical limits on the frames training would
    /// leave out, then leaves out only the frames still outside: for joints whose
    /// violations are the source's and no sensor reads (a foot folded onto the
    /// shin by the CMU conversion), so that the rest of the body's motion in
    /// those frames is trained on. Clips on another skeleton are an error.
    /// Returns the frames changed and the frames no longer left out.
    pub fn clamp_into_limits(
        &mut self,
        limits: &empose_motion::JointLimits,
        names: &[String],
        joints: &[usize],
    ) -> Result<(usize, usize)> {
        let (mut changed, mut freed) = (0, 0);
        for (c, clip) in self.clips.iter_mut().enumerate() {
            let Some(ranges) = self.left_out.get_mut(c).filter(|r| !r.is_empty()) else { continue };
            if clip.joint_names != names {
                bail!("{}: joints {:?} are not the body model's {names:?}", self.names[c], clip.joint_names);
            }
            let (n, frames) = (clip.joints(), clip.frames());
            let mut kept: Vec<[usize; 2]> = Vec::new();
            for f in ranges.iter().flat_map(|&[a, b]| a..b.min(frames)) {
                let pose = &mut clip.poses[f * n..(f + 1) * n];
                let mut local: Vec<Mat3> = pose.iter().map(rotation::exp).collect();
                let mut any = false;
                for &j in joints {
                    if let Some(m) = limits.clamp(j, &local[j]) {
                        local[j] = m;
                        pose[j] = rotation::log(&m);
                        any = true;
                    }
                }
                changed += usize::from(any);
                if limits.violations(&local).is_empty() {
                    freed += 1;
                } else {
                    match kept.last_mut() {
                        Some([_, end]) if *end == f => *end += 1,
                        _ => kept.push([f, f + 1]),
                    }
                }
            }
            *ranges = kept;
        }
        Ok((changed, freed))
    }

    /// Total frames.
    pub fn frames(&self) -> usize {
        self.clips.iter().map(|c| c.frames()).sum()
    }
}

/// Who wears the sensors of a synthetic sequence or recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum Wearer {
    /// A new random subject ([`Subject::random`]) for every sequence.
    #[default]
    Random,
    /// One of these subjects, picked at random for every sequence (paper Sec. 5.3:
    /// training on the offsets of a few known participants); with one, always it.
    /// Its offsets are drawn for every sequence from the subject's distribution.
    OneOf(Vec<Subject>),
    /// Sensors on the skin: no offsets and nothing to calibrate.
    Skin,
}

/// One draw of a body and of how the sensors sit on it, for one sequence.
pub(crate) struct Draw {
    /// Shape coefficients.
    pub betas: Vec<f64>,
    /// Offsets as worn (drawn from the subject's distribution).
    pub worn: Vec<SensorOffset>,
    /// What a calibration gives: the subject's mean offsets, slightly wrong.
    pub calibrated: Vec<SensorOffset>,
    /// The subject's translation covariances (empty on the skin).
    pub covs: Vec<Mat3>,
    /// How far each worn offset slips by the end of the sequence (translation,
    /// rotation vector; empty: no slip), from the augmentation.
    pub drift: Vec<(Vec3, Vec3)>,
}

impl Draw {
    /// `sensors` sensors on the skin of a body of shape `betas`: no offsets, nothing to calibrate.
    fn on_skin(betas: Vec<f64>, sensors: usize) -> Self {
        let zero = vec![SensorOffset::default(); sensors];
        Self { betas, worn: zero.clone(), calibrated: zero, covs: Vec::new(), drift: Vec::new() }
    }
}

/// How synthetic sequences and recordings are made. The one rule for training,
/// `eval`, `simulate`, the demo and the benchmarks: the clip's own betas when it
/// has them, else a random shape (`shape_sigma`); offsets drawn per sequence from
/// the wearer; the estimator given the subject's mean offsets with a calibration
/// error (`calibration_sigma`), as from `empose calibrate`.
#[derive(Debug, Clone)]
pub struct Synthesis {
    /// Frame rate, Hz.
    pub fps: f64,
    /// Who wears the sensors: whose offsets are drawn per sequence.
    pub wearer: Wearer,
    /// The EM tracker model; `None` for ideal virtual sensors.
    pub em: Option<EmConfig>,
    /// Calibration error of the offsets removed before estimation: translation (m)
    /// and rotation (rad) standard deviations per axis.
    pub calibration_sigma: (f64, f64),
    /// Standard deviation of the random shape coefficients (for clips without
    /// their own betas).
    pub shape_sigma: f64,
    /// Augmentation of the motion and the sensors (training only).
    pub augment: Augment,
    /// What the estimator is given as the subject's offsets: a calibration's
    /// result (`empose calibrate`) taken as it is; `None`: the subject's mean
    /// offsets with a random error of `calibration_sigma`.
    pub calibration: Option<Subject>,
    /// How much of the drawn offsets the sensors wear: `Full` but for training
    /// Table 3's "no t" (translations zero) and "no [R|t]" (on the skin) ablations.
    pub offset_model: OffsetModel,
    /// The joints the pose augmentation (`augment.pose`) turns and their limits.
    pub turnable: Option<Arc<crate::bends::Turnable>>,
}

impl Default for Synthesis {
    fn default() -> Self {
        Self {
            fps: 60.0,
            wearer: Wearer::Random,
            em: None,
            calibration_sigma: (0.003, 0.02),
            shape_sigma: 1.0,
            augment: Augment::default(),
            offset_model: OffsetModel::Full,
            calibration: None,
            turnable: None,
        }
    }
}

/// Augmentation for training on motion from other studios and real sensors
/// (issue 11, item 6). Off by default, and drawn from its own random stream, so
/// that sequences without it are exactly those of earlier versions.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    /// Draw half the training windows from the left/right mirrored clip (the
    /// trainer picks the clip; see `MotionClip::mirrored`).
    #[serde(default)]
    pub mirror: bool,
    /// Play the motion at a random speed, log-uniform in `[1 / w, w]` (1 or 0: off).
    #[serde(default)]
    pub time_warp: f64,
    /// Sensors slipping on the skin: each offset drifts linearly over the
    /// sequence by a random translation (m) and rotation (rad) of these standard
    /// deviations per axis, away from where calibration found it (paper Sec. 5.2).
    #[serde(default)]
    pub slip: (f64, f64),
    /// Sensor subsets (issue 13, item 6): each sequence keeps a random subset of
    /// at least this many of the sensors, the others missing throughout
    /// (`subsets::training_subset`; 0: every sensor, the paper's training).
    #[serde(default)]
    pub subsets: usize,
    /// With `subsets`: the share of the sequences that wear the paper's 6-sensor
    /// preset (a quarter wear every sensor, the rest a random subset).
    #[serde(default = "quarter")]
    pub preset_share: f64,
    /// Poses beyond the motion's own: every joint that moves a sensor turned by
    /// a random rotation of up to this standard deviation per axis (radians), drifting
    /// over the sequence, then moved into its anatomical limits
    /// ([`crate::bends::Bends`]; needs [`Synthesis::turnable`]; 0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pose: f64,
    /// Packet loss beyond the tracker's own: half the sequences lose a share of
    /// their samples drawn uniformly in `[0, drops]`, in the tracker's bursts
    /// ([`Augment::lossy`]; EM sensors only; 0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub drops: f64,
    /// With `drops`: each lossy sequence's mean burst lasts a time drawn
    /// log-uniformly between the tracker's own and this many milliseconds, so
    /// that outages longer than a packet burst are trained on (0: the tracker's).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub drop_burst_ms: f64,
    /// The share of the training windows whose arms move as another training
    /// window's ([`crate::arms`]; the trainer draws the donor; 0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub arm_swap: f64,
    /// With `arm_swap`: a window given another window's arms loses no samples
    /// beyond the tracker's own, and the windows that keep their own arms take
    /// the lossy share instead ([`Augment::lossy_share`]), so that what is
    /// learned about a missing sensor comes from bodies whose limbs move together.
    #[serde(default, skip_serializing_if = "is_false")]
    pub arm_swap_intact: bool,
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn quarter() -> f64 {
    0.25
}

impl Default for Augment {
    fn default() -> Self {
        Self {
            mirror: false,
            time_warp: 0.0,
            slip: (0.0, 0.0),
            subsets: 0,
            preset_share: quarter(),
            pose: 0.0,
            drops: 0.0,
            drop_burst_ms: 0.0,
            arm_swap: 0.0,
            arm_swap_intact: false,
        }
    }
}

/// The random stream of a sequence's augmentation (speed, drift, bends, losses), seeded apart from
/// the stream of its other draws (`Synthesis::draw`), so that the augmentation's draws leave those alone.
fn augment_rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed ^ 0x5A17_A060_0000_0001)
}

impl Augment {
    /// Speed factor of one sequence.
    fn speed(&self, rng: &mut impl Rng) -> f64 {
        if self.time_warp > 1.0 {
            let l = self.time_warp.ln();
            rng.random_range(-l..l).exp()
        } else {
            1.0
        }
    }

    /// The tracker of one sequence: as configured, or (with `drops`, a share
    /// `share` of the sequences, [`Augment::lossy_share`]; the one draw that
    /// decides is taken whatever `share` is, and at one half it decides as
    /// `random_bool(0.5)` did, so runs without `arm_swap_intact` keep their
    /// streams) starting loss bursts often enough that about a share `f` of its
    /// samples, uniform in `[0, drops]`, goes missing. A burst of mean length
    /// `L` starting with probability `p` on each sample not already lost leaves
    /// `pL / (pL + 1 - p)` missing; `p = f / (L (1 - f))` inverts it for small
    /// `p` (the rule of scripts/results.py's sweep) and loses a little more at
    /// large `f` (0.545 at 0.5 with `L` = 6). Never fewer bursts than configured.
    /// With `drop_burst_ms`, `L` itself is drawn first (log-uniform from the
    /// tracker's mean up to that duration) and the rate set for it, unless the
    /// tracker's own bursts lose more.
    pub fn lossy(&self, config: &EmConfig, share: f64, rng: &mut impl Rng) -> EmConfig {
        let mut c = *config;
        if self.drops > 0.0 && rng.random::<f64>() < share {
            let f = rng.random_range(0.0..self.drops);
            let longest = self.drop_burst_ms / 1000.0 * c.rate_hz;
            let len = if longest > c.mean_burst_len {
                rng.random_range(c.mean_burst_len.ln()..longest.ln()).exp()
            } else {
                c.mean_burst_len
            };
            let p = f / (len * (1.0 - f));
            // Less lost than the tracker's own bursts lose: keep those.
            if p * len > c.burst_start_prob * c.mean_burst_len {
                (c.mean_burst_len, c.burst_start_prob) = (len, p);
            }
        }
        c
    }

    /// The share of the sequences that [`Augment::lossy`] makes lossy, given
    /// whether this one moves another window's arms: half, or with
    /// `arm_swap_intact` none of the swapped ones and enough of the others to
    /// keep half of all (all of them where fewer than half keep their arms).
    pub fn lossy_share(&self, swapped: bool) -> f64 {
        match (self.arm_swap_intact && self.arm_swap > 0.0, swapped) {
            (false, _) => 0.5,
            (true, true) => 0.0,
            (true, false) => (0.5 / (1.0 - self.arm_swap)).min(1.0),
        }
    }

    /// Per-sensor drift (translation, rotation vector) reached at the end of a sequence.
    fn drift(&self, sensors: usize, rng: &mut impl Rng) -> Vec<(Vec3, Vec3)> {
        let (st, sr) = self.slip;
        if st <= 0.0 && sr <= 0.0 {
            return Vec::new();
        }
        let mut v = |s: f64| Vec3::new(gaussian(rng), gaussian(rng), gaussian(rng)) * s;
        (0..sensors).map(|_| (v(st), v(sr))).collect()
    }
}

/// `offsets` slipped by the fraction `a` of their drift, written into `out`; without
/// drift (no slip augmentation) `offsets` themselves, copied nowhere.
fn slipped<'a>(
    offsets: &'a [SensorOffset],
    drift: &[(Vec3, Vec3)],
    a: f64,
    out: &'a mut Vec<SensorOffset>,
) -> &'a [SensorOffset] {
    if drift.is_empty() {
        return offsets;
    }
    out.clear();
    out.extend(offsets.iter().enumerate().map(|(i, o)| match drift.get(i) {
        Some((dt, dr)) => {
            SensorOffset { translation: o.translation + dt * a, rotation: o.rotation * rotation::exp(&(dr * a)) }
        }
        None => *o,
    }));
    out
}

/// One synthetic sequence: calibrated readings (subject's estimated mean offsets
/// removed), presence, and the true world poses.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// frames x sensors.
    pub readings: Vec<SensorReading>,
    /// Presence, frames x sensors.
    pub mask: Vec<bool>,
    /// True poses (world).
    pub truth: Vec<Pose>,
}

/// What the sensors delivered over one sequence, from [`Synthesis::read_sensors`].
pub(crate) struct SensorTrack {
    /// True poses, one per frame.
    pub truth: Vec<Pose>,
    /// frames x sensors, with the offsets as worn.
    pub readings: Vec<SensorReading>,
    /// Presence, frames x sensors.
    pub mask: Vec<bool>,
    /// Through the EM tracker: its clean sensors and flags (ideal readings are clean).
    pub em: Option<(Vec<SensorReading>, Vec<u8>)>,
}

/// The sensors of a checkpoint, plus the emitter for EM simulation.
pub struct Sensors {
    /// Sensors in input order.
    pub rig: SensorRig,
    /// The same sensors with the emitter as one more, last.
    with_emitter: SensorRig,
}

impl Sensors {
    /// The built-in placement's `names` on `model`, with its emitter.
    pub fn new(model: &BodyModel, names: &[String]) -> Result<Self> {
        Self::from_placement(model, &Placement::builtin(&model.id)?.select(names)?)
    }

    /// The sensors of a placement table on `model`, with the emitter it names.
    pub fn from_placement(model: &BodyModel, placement: &Placement) -> Result<Self> {
        let rig = SensorRig::new(model, placement)?;
        let emitter = placement
            .emitter
            .clone()
            .with_context(|| format!("the sensor placement for '{}' names no [emitter] location", model.id))?;
        let mut specs = placement.sensors.clone();
        specs.push(SensorSpec { name: "emitter".into(), vertex: emitter.vertex, neighbor: emitter.neighbor });
        let with_emitter = SensorRig::new(model, &Placement { sensors: specs, ..placement.clone() })?;
        Ok(Self { rig, with_emitter })
    }

    /// The solver's hemisphere prior: where each sensor, worn with `worn`, sits
    /// relative to the emitter at rest (emitter frame).
    pub(crate) fn emitter_prior(&self, model: &BodyModel, worn: &[SensorOffset]) -> Vec<Vec3> {
        let s = self.rig.len();
        let mut full = worn.to_vec();
        full.resize(s + 1, SensorOffset::default());
        let mut st = RigState::default();
        self.with_emitter.read(model, &Pose::rest(model), &full, &mut st);
        let e0 = st.readings[s];
        st.readings[..s].iter().map(|r| e0.rotation.transpose() * (r.position - e0.position)).collect()
    }

    /// The EM tracker's view of these sensors over `duration` seconds at `fps`:
    /// `read(t, rig, state)` poses the sensors and the emitter (`rig` holds both,
    /// the emitter last) at time t.
    pub(crate) fn through_em(
        &self,
        config: &EmConfig,
        prior: &[Vec3],
        duration: f64,
        fps: f64,
        seed: u64,
        mut read: impl FnMut(f64, &SensorRig, &mut RigState),
    ) -> empose_em::Simulated {
        let s = self.rig.len();
        let mut st = RigState::default();
        empose_em::simulate(config, duration, fps, prior, seed, |t, world| {
            read(t, &self.with_emitter, &mut st);
            world.copy_from_slice(&st.readings[..s]);
            st.readings[s]
        })
    }
}

fn gaussian(rng: &mut impl Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// The clip's pose at time t (interpolated) as a body pose with shape `betas`.
pub fn pose_at(model: &BodyModel, clip: &MotionClip, t: f64, betas: &[f64]) -> Pose {
    let (rot, trans) = clip.sample(t);
    Pose::from_parts(model, &rot, trans, betas)
}

impl Synthesis {
    /// A sequence of `frames` frames from `clip` starting at `start` seconds.
    pub fn sequence(
        &self,
        model: &BodyModel,
        sensors: &Sensors,
        clip: &MotionClip,
        start: f64,
        frames: usize,
        seed: u64,
    ) -> Result<Sequence> {
        self.sequence_with_arms(model, sensors, clip, start, frames, seed, None)
    }

    /// [`Synthesis::sequence`] with the arms of another window (`arms`; its
    /// start moves earlier as this one's does where a faster playback would run
    /// past the donor's end). Without `arms` the two are the same sequence.
    #[allow(clippy::too_many_arguments)]
    pub fn sequence_with_arms(
        &self,
        model: &BodyModel,
        sensors: &Sensors,
        clip: &MotionClip,
        start: f64,
        frames: usize,
        seed: u64,
        arms: Option<Arms<'_>>,
    ) -> Result<Sequence> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let s = sensors.rig.len();
        let mut draw = self.draw(model, &sensors.rig.names, clip, &mut rng)?;
        let mut aug = augment_rng(seed);
        let speed = self.augment.speed(&mut aug);
        draw.drift = self.augment.drift(s, &mut aug);
        let bends = match (&self.turnable, self.augment.pose > 0.0) {
            (Some(turnable), true) => Some((turnable, Bends::draw(turnable, self.augment.pose, &mut aug))),
            (None, true) => bail!("the pose augmentation needs the body model's anatomical limits"),
            _ => None,
        };
        let em = match (&self.em, self.augment.drops > 0.0) {
            (Some(c), true) => Some(self.augment.lossy(c, self.augment.lossy_share(arms.is_some()), &mut aug)),
            (None, true) => bail!("the packet-loss augmentation needs the EM tracker (ideal sensors drop nothing)"),
            (em, false) => *em,
        };
        let duration = (frames.max(1) - 1) as f64 / self.fps;
        // A faster playback covers more of the clip: start earlier so it still fits.
        let fit = |clip: &MotionClip, start: f64| {
            if speed > 1.0 {
                start.min(((clip.frames().max(1) - 1) as f64 / clip.fps - duration * speed).max(0.0))
            } else {
                start
            }
        };
        let start = fit(clip, start);
        let arms = arms.map(|a| Arms { start: fit(a.clip, a.start), ..a });
        let pose = |t: f64| {
            let mut p = match &arms {
                None => pose_at(model, clip, start + t * speed, &draw.betas),
                Some(arms) => {
                    let (mut rot, trans) = clip.sample(start + t * speed);
                    arms.apply(t * speed, &mut rot);
                    Pose::from_parts(model, &rot, trans, &draw.betas)
                }
            };
            if let Some((turnable, bends)) = &bends {
                bends.apply(turnable, &mut p, (t / duration.max(1e-9)).clamp(0.0, 1.0));
            }
            p
        };
        let read = self.read_sensors(model, sensors, em.as_ref(), &draw, pose, frames, seed);
        let mut readings: Vec<SensorReading> =
            read.readings.iter().enumerate().map(|(i, r)| draw.calibrated[i % s].remove(r)).collect();
        let mut mask = read.mask;
        if self.augment.subsets > 0 {
            let (min, share) = (self.augment.subsets, self.augment.preset_share);
            let kept = crate::subsets::training_subset(&sensors.rig.names, min, share, &mut aug)?;
            crate::subsets::wear(&kept, &mut readings, &mut mask);
        }
        Ok(Sequence { readings, mask, truth: read.truth })
    }

    /// What `sensors`, worn as `draw` says (offsets slipping by its drift over
    /// the sequence), deliver over `frames` frames at this rate of the body
    /// posed by `pose(t)`: ideal virtual sensors, or through the EM tracker `em`
    /// (this synthesis's, or one sequence's [`Augment::lossy`] version of it).
    /// One path for training windows and whole recordings.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn read_sensors(
        &self,
        model: &BodyModel,
        sensors: &Sensors,
        em: Option<&EmConfig>,
        draw: &Draw,
        pose: impl Fn(f64) -> Pose,
        frames: usize,
        seed: u64,
    ) -> SensorTrack {
        let (s, worn, drift) = (sensors.rig.len(), &draw.worn, &draw.drift);
        let duration = (frames.max(1) - 1) as f64 / self.fps;
        let truth: Vec<Pose> = (0..frames).map(|f| pose(f as f64 / self.fps)).collect();
        let mut slip_buf = Vec::with_capacity(s + 1);
        match em {
            None => {
                let mut state = RigState::default();
                let mut readings = Vec::with_capacity(frames * s);
                for (f, p) in truth.iter().enumerate() {
                    let worn = slipped(worn, drift, f as f64 / self.fps / duration.max(1e-9), &mut slip_buf);
                    sensors.rig.read(model, p, worn, &mut state);
                    readings.extend_from_slice(&state.readings);
                }
                SensorTrack { truth, readings, mask: vec![true; frames * s], em: None }
            }
            Some(config) => {
                let mut full = worn.to_vec();
                full.push(SensorOffset::default());
                let prior = sensors.emitter_prior(model, worn);
                let mut sim = sensors.through_em(config, &prior, duration, self.fps, seed, |t, rig, st| {
                    let worn = slipped(&full, drift, t / duration.max(1e-9), &mut slip_buf);
                    rig.read(model, &pose(t), worn, st);
                });
                // The tracker's last sample can fall short of the last frame: missing there.
                let absent = SensorReading::absent();
                sim.readings.resize(frames * s, absent);
                sim.clean.resize(frames * s, absent);
                sim.mask.resize(frames * s, false);
                sim.flags.resize(frames * s, empose_em::simulate::flags::DROPPED);
                SensorTrack { truth, readings: sim.readings, mask: sim.mask, em: Some((sim.clean, sim.flags)) }
            }
        }
    }

    /// The body and sensor offsets of one sequence. The draws come in a fixed
    /// order from `rng` (shape, even for a clip with its own betas; then, unless
    /// the sensors are on the skin, subject, offsets, calibration error), so that
    /// one seed and wearer give one subject.
    pub(crate) fn draw(
        &self,
        model: &BodyModel,
        names: &[String],
        clip: &MotionClip,
        rng: &mut impl Rng,
    ) -> Result<Draw> {
        let mut betas: Vec<f64> =
            (0..model.shape_dims).map(|_| (self.shape_sigma * gaussian(rng)).clamp(-3.0, 3.0)).collect();
        if !clip.betas.is_empty() {
            betas.iter_mut().zip(clip.betas.iter().chain(std::iter::repeat(&0.0))).for_each(|(b, c)| *b = *c);
        }
        let subject = match &self.wearer {
            // "no [R|t]" trains on the skin whoever the wearer.
            Wearer::Skin => return Ok(Draw::on_skin(betas, names.len())),
            _ if self.offset_model == OffsetModel::Raw => return Ok(Draw::on_skin(betas, names.len())),
            Wearer::Random => std::borrow::Cow::Owned(Subject::random(names, rng)),
            Wearer::OneOf(subjects) if subjects.is_empty() => bail!("no subjects to pick a wearer from"),
            // One subject draws nothing to pick it: its sequences are those it always gave.
            Wearer::OneOf(subjects) if subjects.len() == 1 => std::borrow::Cow::Borrowed(&subjects[0]),
            Wearer::OneOf(subjects) => std::borrow::Cow::Borrowed(&subjects[rng.random_range(0..subjects.len())]),
        };
        // "no t": the subject's translations are zero, as worn and as calibrated
        // (the one rule the estimator applies too: `OffsetModel::modelled`).
        let worn = self.offset_model.modelled(&subject.sample_offsets(names, rng)?);
        let mean = subject.mean_offsets(names)?;
        let (st, sr) = self.calibration_sigma;
        let calibrated: Vec<SensorOffset> = match &self.calibration {
            Some(c) => c.mean_offsets(names).context("the calibration given")?,
            None => mean
                .iter()
                .map(|o| {
                    let dt = Vec3::new(gaussian(rng), gaussian(rng), gaussian(rng)) * st;
                    let dr = Vec3::new(gaussian(rng), gaussian(rng), gaussian(rng)) * sr;
                    SensorOffset { translation: o.translation + dt, rotation: o.rotation * rotation::exp(&dr) }
                })
                .collect(),
        };
        let calibrated = self.offset_model.modelled(&calibrated);
        let covs = names
            .iter()
            .map(|n| {
                let x = subject.sensors.iter().find(|x| &x.name == n).expect("offsets were drawn for every name");
                Mat3::from_fn(|r, c| x.translation_cov[r][c])
            })
            .collect();
        Ok(Draw { betas, worn, calibrated, covs, drift: Vec::new() })
    }
}

/// One sequence made ready for the network: inputs, normalised frames (for the
/// gradient input and L_r), and the targets in the normalised frame.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// frames x D network input.
    pub x: Vec<f32>,
    /// Normalised frames.
    pub frames: Vec<Normalised>,
    /// frames x |Omega| targets.
    pub targets: Vec<f32>,
    /// Target joint positions per frame (layout joints, zero translation).
    pub joints: Vec<Vec<Vec3>>,
}

/// Normalises a sequence and expresses its truth in the normalised frames.
pub fn prepare(model: &BodyModel, layout: &ParamLayout, normaliser: &Normaliser, seq: &Sequence, s: usize) -> Prepared {
    let mut norm = normaliser.clone();
    norm.reset();
    let root = model.order[0];
    let mut scratch = Scratch::default();
    let (mut x, mut frames, mut targets, mut joints) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (f, truth) in seq.truth.iter().enumerate() {
        let n = norm.push(&seq.readings[f * s..(f + 1) * s], &seq.mask[f * s..(f + 1) * s]);
        let mut local = truth.clone();
        local.rotations[root] = rotation::log(&(n.rotation.transpose() * rotation::exp(&truth.rotations[root])));
        let t = layout.from_pose(&local);
        joints.push(joint_positions(model, layout, &t, &mut scratch));
        x.extend_from_slice(&n.x);
        targets.extend_from_slice(&t);
        frames.push(n);
    }
    Prepared { x, frames, targets, joints }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (BodyModel, Sensors, MotionClip) {
        let model = BodyModel::open_default();
        let names: Vec<String> =
            ["back", "head", "left_lower_arm", "right_lower_arm", "left_lower_leg", "right_lower_leg"]
                .map(String::from)
                .into();
        let sensors = Sensors::new(&model, &names).unwrap();
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
        (model, sensors, MotionClip::read(&path).unwrap())
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn clamping_the_feet_frees_the_frames_only_the_feet_held_out() {
        let (model, _, clip) = setup();
        let target = crate::target_skeleton(&model);
        let limits = empose_motion::JointLimits::open_model(&target).unwrap();
        let (foot, knee) = (target.index("LeftFoot").unwrap(), target.index("RightLeg").unwrap());
        let n = clip.joints();
        let mut bent = clip.clone();
        // The left foot folded onto the shin (120° about X) on frames 10..20; the right
        // knee bent backwards on frame 15 too.
        for f in 10..20 {
            let p = &mut bent.poses[f * n + foot];
            *p = rotation::log(&(rotation::exp(&Vec3::new(-2.1, 0.0, 0.0)) * rotation::exp(p)));
        }
        bent.poses[15 * n + knee] = Vec3::new(-0.9, 0.0, 0.0);
        let outside = |c: &MotionClip, f: usize| {
            !limits.violations(&c.frame(f).iter().map(rotation::exp).collect::<Vec<_>>()).is_empty()
        };
        assert!((10..20).all(|f| outside(&bent, f)), "the fold must cross the limits to test anything");
        assert!(!outside(&clip, 15), "the demo walk is inside");
        let mut clips = Clips::new(vec![bent.clone()], vec!["bent.npz".into()]);
        clips.left_out = vec![vec![[10, 20]]];
        let feet: Vec<usize> = ["LeftFoot", "RightFoot"].map(|j| target.index(j).unwrap()).into();
        let (changed, freed) = clips.clamp_into_limits(&limits, &target.names, &feet).unwrap();
        assert_eq!((changed, freed), (10, 9));
        assert_eq!(clips.left_out[0], [[15, 16]], "the knee still holds frame 15 out");
        let c = &clips.clips[0];
        assert!((10..20).filter(|&f| f != 15).all(|f| !outside(c, f)));
        for f in 0..c.frames() {
            for j in 0..n {
                let moved = (c.poses[f * n + j] - bent.poses[f * n + j]).norm() > 0.0;
                assert_eq!(moved, j == foot && (10..20).contains(&f), "frame {f} joint {j}");
            }
        }
        // A clip on another skeleton is refused by name.
        let mut other = Clips::new(vec![bent], vec!["other.npz".into()]);
        other.left_out = vec![vec![[10, 20]]];
        other.clips[0].joint_names[0] = "Pelvis".into();
        let err = other.clamp_into_limits(&limits, &target.names, &feet).unwrap_err().to_string();
        assert!(err.contains("other.npz"), "{err}");
    }

    #[test]
    fn clips_load_by_split_and_dataset() {
        let (_, _, clip) = setup();
        let dir = tempfile::tempdir().unwrap();
        let mut entries = Vec::new();
        for (file, dataset, split, quarantined) in [
            ("a.npz", "studio-a", "train", false),
            ("b.npz", "studio-b", "train", false),
            ("c.npz", "studio-b", "train", true),
            ("d.npz", "studio-b", "test", false),
        ] {
            clip.write(&dir.path().join(file)).unwrap();
            entries.push(
                serde_json::json!({"file": file, "dataset": dataset, "split": split, "quarantined": quarantined}),
            );
        }
        let manifest = serde_json::json!({ "clips": entries });
        std::fs::write(dir.path().join("manifest.json"), manifest.to_string()).unwrap();
        let names = |split: &str, datasets: &[&str]| {
            let d: Vec<String> = datasets.iter().map(|s| s.to_string()).collect();
            Clips::load(dir.path(), split.parse().unwrap(), None, &d).map(|c| c.names)
        };
        assert_eq!(names("train", &[]).unwrap(), ["a.npz", "b.npz"], "quarantined clips are not trained on");
        assert_eq!(names("train", &["studio-b"]).unwrap(), ["b.npz"]);
        assert_eq!(names("test", &["studio-b", "studio-a"]).unwrap(), ["d.npz"]);
        let e = names("test", &["studio-a"]).unwrap_err().to_string();
        assert!(e.contains("no clips of datasets") && e.contains("studio-b"), "{e}");
    }

    #[test]
    fn arms_from_another_window_move_the_arms_only() {
        let (model, sensors, clip) = setup();
        let joints = crate::arm_joints(&model).unwrap();
        let synth = Synthesis { augment: Augment { time_warp: 1.25, ..Augment::default() }, ..Synthesis::default() };
        // A seed whose speed is far from 1, so that a donor played at the wrong speed shows.
        let speed = |seed: u64| synth.augment.speed(&mut augment_rng(seed));
        let seed = (0..40u64).max_by(|&a, &b| speed(a).total_cmp(&speed(b))).unwrap();
        assert!(speed(seed) > 1.1, "{}", speed(seed));
        let own = synth.sequence(&model, &sensors, &clip, 0.5, 30, seed).unwrap();
        // The window's own arms as the donor: the same sequence, reading for reading.
        let same = Arms { clip: &clip, start: 0.5, joints: &joints };
        let again = synth.sequence_with_arms(&model, &sensors, &clip, 0.5, 30, seed, Some(same)).unwrap();
        assert_eq!(own.truth, again.truth);
        assert_eq!(own.readings, again.readings);
        // Arms from a second later in the clip: those joints are the donor's, at the same speed.
        let later = Arms { start: 1.5, ..same };
        let mixed = synth.sequence_with_arms(&model, &sensors, &clip, 0.5, 30, seed, Some(later)).unwrap();
        let mut moved = 0;
        for f in [0, 15, 29] {
            for j in 0..model.num_joints() {
                let (a, b) = (mixed.truth[f].rotations[j], own.truth[f].rotations[j]);
                if joints.contains(&j) {
                    moved += usize::from((a - b).norm() > 1e-3);
                } else {
                    assert!((a - b).norm() < 1e-12, "frame {f}: {} moved", model.joint_names[j]);
                }
            }
            assert_eq!(mixed.truth[f].trans, own.truth[f].trans);
        }
        assert!(moved > joints.len(), "the donor's arms differ from the window's own: {moved} changed");
        // Frame f is the donor's pose f / fps x speed seconds after its start.
        for f in [0, 29] {
            let (donor, _) = clip.sample(1.5 + f as f64 / synth.fps * speed(seed));
            for &j in &joints {
                assert!((mixed.truth[f].rotations[j] - donor[j]).norm() < 1e-9, "frame {f}: {}", model.joint_names[j]);
            }
        }
    }

    #[test]
    fn time_warp_plays_the_clip_at_the_drawn_speed() {
        let (model, sensors, clip) = setup();
        let synth = Synthesis { augment: Augment { time_warp: 1.25, ..Augment::default() }, ..Synthesis::default() };
        let mut speeds = Vec::new();
        for seed in 0..40u64 {
            let s = synth.augment.speed(&mut augment_rng(seed));
            assert!((0.8 - 1e-9..=1.25 + 1e-9).contains(&s), "speed {s}");
            speeds.push(s);
        }
        assert!(speeds.iter().any(|&s| s < 0.9) && speeds.iter().any(|&s| s > 1.1), "{speeds:?}");
        let seed = (0..40).max_by(|&a, &b| speeds[a].total_cmp(&speeds[b])).unwrap() as u64;
        let seq = synth.sequence(&model, &sensors, &clip, 0.5, 30, seed).unwrap();
        let plain = Synthesis::default().sequence(&model, &sensors, &clip, 0.5, 30, seed).unwrap();
        let betas = &seq.truth[0].betas;
        for f in [0, 10, 29] {
            let want = pose_at(&model, &clip, 0.5 + f as f64 / 60.0 * speeds[seed as usize], betas);
            for (a, b) in seq.truth[f].rotations.iter().zip(&want.rotations) {
                assert!((a - b).norm() < 1e-9, "frame {f}");
            }
        }
        // The same subject and frame 0, but later frames of the clip.
        let apart = |f: usize| -> f64 {
            seq.truth[f]
                .rotations
                .iter()
                .zip(&plain.truth[f].rotations)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max)
        };
        assert!(apart(0) < 1e-12 && apart(29) > 1e-2, "{} {}", apart(0), apart(29));
    }

    #[test]
    fn sensor_subsets_drop_whole_sensors_for_the_sequence_and_leave_the_rest_as_they_were() {
        let (model, sensors, clip) = setup();
        let synth = Synthesis { augment: Augment { subsets: 3, ..Augment::default() }, ..Synthesis::default() };
        let s = sensors.rig.len();
        let mut sizes = std::collections::BTreeSet::new();
        for seed in 0..24u64 {
            let a = synth.sequence(&model, &sensors, &clip, 0.2, 20, seed).unwrap();
            let b = Synthesis::default().sequence(&model, &sensors, &clip, 0.2, 20, seed).unwrap();
            let kept: Vec<bool> = a.mask[..s].to_vec();
            assert!(kept[0], "the anchor is always worn");
            for f in 0..20 {
                assert_eq!(&a.mask[f * s..(f + 1) * s], &kept[..], "one subset for the whole sequence");
                for (i, &worn) in kept.iter().enumerate() {
                    if worn {
                        assert_eq!(
                            a.readings[f * s + i],
                            b.readings[f * s + i],
                            "a worn sensor reads as without subsets"
                        );
                    }
                }
            }
            assert_eq!(a.truth, b.truth);
            sizes.insert(kept.iter().filter(|&&k| k).count());
        }
        assert!(sizes.len() >= 3 && sizes.iter().all(|&k| k >= 3), "subset sizes {sizes:?}");
    }

    #[test]
    fn packet_loss_drops_more_samples_in_half_the_sequences_and_nothing_else() {
        let (model, sensors, clip) = setup();
        let em = Synthesis { em: Some(EmConfig::default()), ..Synthesis::default() };
        let lossy = Synthesis { augment: Augment { drops: 0.6, ..Augment::default() }, ..em.clone() };
        let e = Synthesis { augment: lossy.augment, ..Synthesis::default() }
            .sequence(&model, &sensors, &clip, 0.2, 8, 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("EM tracker"), "{e}");
        let missing = |q: &Sequence| q.mask.iter().filter(|&&m| !m).count() as f64 / q.mask.len() as f64;
        let (mut raised, mut kept) = (Vec::new(), 0);
        for seed in 0..16u64 {
            let a = lossy.sequence(&model, &sensors, &clip, 0.2, 60, seed).unwrap();
            let b = em.sequence(&model, &sensors, &clip, 0.2, 60, seed).unwrap();
            assert_eq!(a.truth, b.truth, "seed {seed}: the body is the same");
            if a.mask == b.mask {
                assert_eq!(a.readings, b.readings, "seed {seed}: a sequence without more loss is as before");
                kept += 1;
            } else {
                raised.push(missing(&a));
            }
        }
        assert!((4..=12).contains(&kept), "about half keep the tracker's loss: {kept} of 16");
        let mean = raised.iter().sum::<f64>() / raised.len() as f64;
        assert!((0.15..0.45).contains(&mean), "mean share missing {mean} (uniform in [0, 0.6]: 0.3) of {raised:?}");
    }

    #[test]
    fn the_lossy_draw_decides_at_one_half_as_random_bool_did() {
        // Runs without `arm_swap_intact` must keep the batches they drew before
        // `lossy` replaced `random_bool(0.5)` with a comparison of one draw.
        let mut differ = 0;
        for seed in 0..2000u64 {
            let old = rand::rngs::StdRng::seed_from_u64(seed).random_bool(0.5);
            let new = rand::rngs::StdRng::seed_from_u64(seed).random::<f64>() < 0.5;
            differ += usize::from(old != new);
        }
        assert_eq!(differ, 0);
        let plain = Augment { drops: 0.5, arm_swap: 0.5, ..Augment::default() };
        assert_eq!((plain.lossy_share(true), plain.lossy_share(false)), (0.5, 0.5));
        let intact = Augment { arm_swap_intact: true, ..plain };
        assert_eq!((intact.lossy_share(true), intact.lossy_share(false)), (0.0, 1.0));
        let quarter = Augment { arm_swap: 0.25, ..intact };
        assert!((quarter.lossy_share(false) - 2.0 / 3.0).abs() < 1e-12, "0.75 x 2/3 keeps half of all lossy");
        let most = Augment { arm_swap: 0.8, ..intact };
        assert_eq!(most.lossy_share(false), 1.0);
    }

    #[test]
    fn intact_arm_swaps_lose_nothing_beyond_the_tracker_and_the_others_carry_the_loss() {
        let (model, sensors, clip) = setup();
        let joints = crate::arm_joints(&model).unwrap();
        let donor = Arms { clip: &clip, start: 1.5, joints: &joints };
        let em = Synthesis { em: Some(EmConfig::default()), ..Synthesis::default() };
        let augment = Augment { drops: 0.6, arm_swap: 0.5, arm_swap_intact: true, ..Augment::default() };
        let intact = Synthesis { augment, ..em.clone() };
        let plain = Synthesis { augment: Augment { arm_swap_intact: false, ..augment }, ..em.clone() };
        let (mut plain_lossy_swaps, mut lossy_own, mut plain_lossy_own) = (0, 0, 0);
        for seed in 0..16u64 {
            let base = em.sequence_with_arms(&model, &sensors, &clip, 0.2, 60, seed, Some(donor)).unwrap();
            let swapped = intact.sequence_with_arms(&model, &sensors, &clip, 0.2, 60, seed, Some(donor)).unwrap();
            assert_eq!(swapped.mask, base.mask, "seed {seed}: a swapped window loses only the tracker's samples");
            assert_eq!(swapped.readings, base.readings, "seed {seed}");
            let p = plain.sequence_with_arms(&model, &sensors, &clip, 0.2, 60, seed, Some(donor)).unwrap();
            plain_lossy_swaps += usize::from(p.mask != base.mask);
            let own_base = em.sequence(&model, &sensors, &clip, 0.2, 60, seed).unwrap();
            let own = intact.sequence(&model, &sensors, &clip, 0.2, 60, seed).unwrap();
            assert_eq!(own.truth, own_base.truth, "seed {seed}: the body is the same");
            lossy_own += usize::from(own.mask != own_base.mask);
            plain_lossy_own +=
                usize::from(plain.sequence(&model, &sensors, &clip, 0.2, 60, seed).unwrap().mask != own_base.mask);
        }
        assert!(
            (4..=12).contains(&plain_lossy_swaps),
            "without the flag half the swaps are lossy: {plain_lossy_swaps}"
        );
        // Every window with its own arms is lossy at a swap share of one half; a
        // lossy draw of a small share may still lose no sample more than the tracker.
        assert!(lossy_own >= 14, "{lossy_own} of 16 windows with their own arms lose more");
        assert!((4..=12).contains(&plain_lossy_own), "without the flag about half: {plain_lossy_own}");
    }

    #[test]
    fn long_bursts_draw_their_length_and_keep_the_share_lost() {
        let config = EmConfig::default();
        let long = Augment { drops: 0.5, drop_burst_ms: 1000.0, ..Augment::default() };
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut lengths = Vec::new();
        for _ in 0..2000 {
            let c = long.lossy(&config, 0.5, &mut rng);
            if c.burst_start_prob == config.burst_start_prob {
                assert_eq!(c.mean_burst_len, config.mean_burst_len, "a sequence kept as configured");
                continue;
            }
            assert!((6.0..=120.0).contains(&c.mean_burst_len), "{}", c.mean_burst_len);
            let (l, p) = (c.mean_burst_len, c.burst_start_prob);
            let f = p * l / (p * l + 1.0 - p);
            // at most the drawn 0.5, plus the little more the shortest bursts lose (0.545 at `L` = 6)
            assert!(f < 0.546, "share lost {f}: the rate follows the drawn length");
            lengths.push(c.mean_burst_len);
        }
        lengths.sort_by(f64::total_cmp);
        let median = lengths[lengths.len() / 2];
        // log-uniform on [6, 120] samples: median sqrt(6 * 120) = 26.8
        assert!((22.0..32.0).contains(&median), "median mean burst {median}");
        assert!(lengths[lengths.len() / 20] < 8.0 && lengths[lengths.len() * 19 / 20] > 90.0, "spread");

        // In sequences: the sensors stay lost for longer at the same share.
        let (model, sensors, clip) = setup();
        let em = Synthesis { em: Some(EmConfig::default()), ..Synthesis::default() };
        let runs = |augment: Augment| {
            let with = Synthesis { augment, ..em.clone() };
            let s = sensors.rig.len();
            let (mut lost, mut run_starts) = (0usize, 0usize);
            for seed in 0..24u64 {
                let q = with.sequence(&model, &sensors, &clip, 0.2, 60, seed).unwrap();
                for i in 0..s {
                    for f in 0..60 {
                        if !q.mask[f * s + i] {
                            lost += 1;
                            run_starts += usize::from(f == 0 || q.mask[(f - 1) * s + i]);
                        }
                    }
                }
            }
            lost as f64 / run_starts.max(1) as f64
        };
        let short = runs(Augment { drops: 0.5, ..Augment::default() });
        let longer = runs(long);
        assert!(longer > 2.5 * short, "mean outage {longer} frames against {short}");
    }

    #[test]
    fn slipping_sensors_start_where_calibrated_and_drift_away() {
        let (model, sensors, clip) = setup();
        let slip = Synthesis { augment: Augment { slip: (0.005, 0.05), ..Augment::default() }, ..Synthesis::default() };
        let a = slip.sequence(&model, &sensors, &clip, 0.2, 32, 3).unwrap();
        let b = Synthesis::default().sequence(&model, &sensors, &clip, 0.2, 32, 3).unwrap();
        let s = sensors.rig.len();
        let moved = |f: usize| -> f64 {
            (0..s).map(|i| (a.readings[f * s + i].position - b.readings[f * s + i].position).norm()).fold(0.0, f64::max)
        };
        assert!(moved(0) < 1e-12, "no slip at the start: {}", moved(0));
        assert!(moved(16) > 1e-4 && moved(31) > moved(16), "{} {}", moved(16), moved(31));
        assert!(moved(31) < 0.05, "a few mm, not a different body: {}", moved(31));
    }

    #[test]
    fn turned_poses_are_the_truth_the_sensors_read_and_need_the_limits() {
        let (model, sensors, clip) = setup();
        let augment = Augment { pose: 0.5, ..Augment::default() };
        let no_limits = Synthesis { augment, wearer: Wearer::Skin, ..Synthesis::default() };
        let e = no_limits.sequence(&model, &sensors, &clip, 0.2, 32, 3).unwrap_err().to_string();
        assert!(e.contains("anatomical limits"), "{e}");
        let limits = empose_motion::JointLimits::built_in(&model.id, &crate::target_skeleton(&model)).unwrap().unwrap();
        let turnable = crate::bends::Turnable::new(&model, &sensors.rig, limits.clone());
        let turned = Synthesis { turnable: Some(Arc::new(turnable)), ..no_limits };
        let a = turned.sequence(&model, &sensors, &clip, 0.2, 32, 3).unwrap();
        let b = Synthesis { wearer: Wearer::Skin, ..Synthesis::default() }
            .sequence(&model, &sensors, &clip, 0.2, 32, 3)
            .unwrap();
        let s = sensors.rig.len();
        let mut state = RigState::default();
        let zero = vec![SensorOffset::default(); s];
        let mut moved: f64 = 0.0;
        for f in 0..32 {
            assert!(limits.violations(&a.truth[f].local_matrices()).is_empty(), "frame {f} outside the limits");
            sensors.rig.read(&model, &a.truth[f], &zero, &mut state);
            for i in 0..s {
                let (got, want) = (&a.readings[f * s + i], &state.readings[i]);
                assert!((got.position - want.position).norm() < 1e-12, "frame {f} sensor {i}");
                assert!((got.rotation - want.rotation).norm() < 1e-12, "frame {f} sensor {i}");
            }
            for i in 0..s {
                moved = moved.max((a.readings[f * s + i].position - b.readings[f * s + i].position).norm());
            }
        }
        assert!(moved > 0.02, "a turned body reads elsewhere: {moved} m");
    }

    #[test]
    fn the_network_input_does_not_see_the_heading() {
        // Random heading is no augmentation here: the input is expressed in the
        // anchor sensor's frame and the EM emitter is worn, so turning the whole
        // motion about the vertical changes nothing the network sees.
        let (model, sensors, clip) = setup();
        let turn = rotation::exp(&Vec3::new(0.0, 1.3, 0.0));
        let root = clip.joint_names.iter().position(|n| n == &model.joint_names[model.order[0]]).unwrap();
        let mut turned = clip.clone();
        for f in 0..clip.frames() {
            let k = f * clip.joints() + root;
            turned.poses[k] = rotation::log(&(turn * rotation::exp(&clip.poses[k])));
            turned.trans[f] = turn * clip.trans[f];
        }
        let layout = ParamLayout::articulated(&model);
        let normaliser = Normaliser::for_rig(
            &model,
            &sensors.rig,
            0,
            empose_model::Reference::Smoothed,
            empose_model::Inputs::default(),
            60.0,
        );
        for em in [None, Some(EmConfig::default())] {
            let synth = Synthesis { em, ..Synthesis::default() };
            let s = sensors.rig.len();
            let a =
                prepare(&model, &layout, &normaliser, &synth.sequence(&model, &sensors, &clip, 0.3, 40, 9).unwrap(), s);
            let b = prepare(
                &model,
                &layout,
                &normaliser,
                &synth.sequence(&model, &sensors, &turned, 0.3, 40, 9).unwrap(),
                s,
            );
            assert!(max_diff(&a.x, &b.x) < 2e-4, "input differs by {}", max_diff(&a.x, &b.x));
            assert!(max_diff(&a.targets, &b.targets) < 2e-4, "targets differ by {}", max_diff(&a.targets, &b.targets));
        }
    }
}
