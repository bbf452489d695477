//! Per-frame fits of the body to the sensors (paper Table 1's `pos+ori` and
//! `pos-only`): each frame minimises a negative log posterior over Omega,
//!
//! `L_r(Omega) + lambda_p E_prior(theta) + lambda_beta |beta|^2 / 2`,
//!
//! with L_r Eq. 6 in squared form, each term scaled by its noise
//! (`|p_m - p_v|^2 / 2 sigma_p^2 + |R_m - R_v|_F^2 / 4 sigma_R^2`, the second
//! being `angle^2 / 2 sigma_R^2` for small angles), the learned mixture prior
//! over the joint rotations and a unit Gaussian on shape. L-BFGS (argmin)
//! minimises it from the previous frame's solution, so the fit is causal; the
//! first frame starts from every rigid alignment of the rest pose to the sensors
//! and keeps the best.
//!
//! With an [`Anchor`] each frame's objective also holds Omega near a
//! prediction, `|Omega - Omega_pred|^2 / 2 sigma_a^2`: where a learned estimate
//! is refined ([`Fitter::refine`]), that estimate corrected as the previous
//! frame's was ([`predict`]); else the previous frame's solution. The sensors
//! then correct the prediction by a fraction of what they disagree with it each
//! frame, so a constant disagreement (a pose the learned estimate gets wrong) is
//! taken out over a few frames while the noise of one frame moves the pose little.

use std::cell::RefCell;

use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;

use empose_body::{rotation, BodyModel, Mat3, Pose, PoseGradient, Vec3};
use empose_math::procrustes::procrustes;
use empose_sensors::loss::{usable, Norm};
use empose_sensors::{LossConfig, Objective, RigState, SensorOffset, SensorReading, SensorRig};

use crate::correction::{Correction, Easing};
use crate::prior::PosePrior;
use crate::FitError;

/// Which sensor quantities the fit matches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitMethod {
    /// Positions and orientations (paper Table 1, "pos+ori").
    PosOri,
    /// Positions only, as MoSh fits markers (paper Table 1, "pos-only").
    PosOnly,
}

impl FitMethod {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::PosOri => "pos-ori",
            Self::PosOnly => "pos-only",
        }
    }

    /// Parses `pos-ori` or `pos-only`.
    pub fn parse(s: &str) -> Result<Self, FitError> {
        match s {
            "pos-ori" | "pos+ori" => Ok(Self::PosOri),
            "pos-only" => Ok(Self::PosOnly),
            other => Err(FitError::Settings(format!("method '{other}': expected pos-ori or pos-only"))),
        }
    }
}

/// Weights and budgets of a fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSettings {
    /// Position noise sigma_p, metres.
    pub position_sigma_m: f64,
    /// Orientation noise sigma_R, radians.
    pub orientation_sigma_rad: f64,
    /// lambda_p, the prior's weight.
    pub prior_weight: f64,
    /// lambda_beta, the shape regulariser's weight.
    pub shape_weight: f64,
    /// L-BFGS iterations per frame at most.
    pub iterations: u64,
    /// L-BFGS iterations of each start on the first frame.
    pub first_iterations: u64,
    /// How far each frame may move from its prediction; none: no such term.
    pub anchor: Option<Anchor>,
    /// When a refinement fits a frame; none: every frame.
    pub refit: Option<Refit>,
}

/// A refinement's consistency gate: a frame whose prediction puts every
/// present sensor within these bounds of its reading is kept as predicted,
/// any other frame is fitted (docs/fit.md, "Refitting only where the learned
/// estimate disagrees with its sensors").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refit {
    /// The largest position disagreement kept without a fit, metres.
    pub position_m: f64,
    /// The largest orientation disagreement kept without a fit, radians (pos-only: not read).
    pub orientation_rad: f64,
    /// Fit only frames where every sensor is present; the others keep their prediction.
    pub complete_frames_only: bool,
    /// k: a frame is fitted only where it and the k-1 frames before it all
    /// disagree (1: every frame that disagrees), or where it disagrees right
    /// after a fitted frame, so that one frame's error is not acted on while a
    /// lasting disagreement is, k-1 frames later.
    pub persistence: usize,
    /// Ease each correction into the output ([`Easing`], time constant in
    /// frames) instead of taking it in the frame it is fitted; none: at once.
    /// The gate and the fits read the corrections as fitted.
    pub easing_frames: Option<f64>,
}

/// The prediction term's standard deviations (its energy is
/// `|r - r_pred|^2 / 2 sigma_r^2` over the articulated joints' axis-angle
/// rotations and the shape coefficients, plus `|t - t_pred|^2 / 2 sigma_t^2`
/// on the root translation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// sigma_r: radians per rotation component, and units per shape coefficient.
    pub rotation_sigma_rad: f64,
    /// sigma_t: metres per translation component.
    pub translation_sigma_m: f64,
    /// gamma: the share of the previous frame's correction of a learned
    /// estimate that the next frame's prediction keeps (1: all of it; below 1
    /// a correction the sensors do not hold up decays, at gamma^n after n frames).
    pub memory: f64,
}

impl Default for FitSettings {
    /// Chosen on 5 Bandai validation clips with EM noise (docs/fit.md).
    fn default() -> Self {
        Self {
            position_sigma_m: 0.02,
            orientation_sigma_rad: 0.1,
            prior_weight: 0.1,
            shape_weight: 0.01,
            iterations: 40,
            first_iterations: 150,
            anchor: None,
            refit: None,
        }
    }
}

/// A per-frame optimisation baseline on one body model and sensor set.
#[derive(Debug, Clone)]
pub struct Fitter<'a> {
    /// The body model fitted.
    pub model: &'a BodyModel,
    /// The sensors, in the readings' order.
    pub rig: &'a SensorRig,
    /// The pose prior (bound to `model`).
    pub prior: &'a PosePrior,
    /// What the fit matches.
    pub method: FitMethod,
    /// Weights and budgets.
    pub settings: FitSettings,
}

/// Omega as the optimiser's vector: the articulated joints' axis-angle
/// rotations (root first, model order), translation, shape.
#[derive(Debug, Clone)]
struct Layout {
    joints: Vec<usize>,
}

impl Layout {
    fn new(model: &BodyModel) -> Self {
        Self { joints: (0..model.num_joints()).filter(|&j| model.articulated[j]).collect() }
    }

    fn write(&self, x: &[f64], pose: &mut Pose) {
        for (i, &j) in self.joints.iter().enumerate() {
            pose.rotations[j] = Vec3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2]);
        }
        let t = 3 * self.joints.len();
        pose.trans = Vec3::new(x[t], x[t + 1], x[t + 2]);
        pose.betas.copy_from_slice(&x[t + 3..]);
    }

    fn read(&self, pose: &Pose) -> Vec<f64> {
        let mut x: Vec<f64> = self.joints.iter().flat_map(|&j| pose.rotations[j].iter().copied()).collect();
        x.extend(pose.trans.iter());
        x.extend(&pose.betas);
        x
    }

    /// The inverse variances of the prediction term, per entry of Omega.
    fn anchor_weights(&self, a: &Anchor, shape_dims: usize) -> Vec<f64> {
        let (wr, wt) = (a.rotation_sigma_rad.powi(-2), a.translation_sigma_m.powi(-2));
        let mut w = vec![wr; 3 * self.joints.len()];
        w.extend([wt; 3]);
        w.extend(std::iter::repeat_n(wr, shape_dims));
        w
    }

    /// Adds a gradient over Omega, entry `i` of the optimiser's vector given by `x(i)`, to `g`.
    fn add_gradient(&self, g: &mut PoseGradient, x: impl Fn(usize) -> f64) {
        for (i, &j) in self.joints.iter().enumerate() {
            g.rotations[j] += Vec3::new(x(3 * i), x(3 * i + 1), x(3 * i + 2));
        }
        let t = 3 * self.joints.len();
        g.trans += Vec3::new(x(t), x(t + 1), x(t + 2));
        for (k, b) in g.betas.iter_mut().enumerate() {
            *b += x(t + 3 + k);
        }
    }

    fn gradient(&self, g: &PoseGradient) -> Vec<f64> {
        let mut x: Vec<f64> = self.joints.iter().flat_map(|&j| g.rotations[j].iter().copied()).collect();
        x.extend(g.trans.iter());
        x.extend(&g.betas);
        x
    }
}

/// The last point evaluated and the best one, shared with the optimiser.
struct Cache {
    x: Vec<f64>,
    value: f64,
    grad: Vec<f64>,
    best: Option<(f64, Vec<f64>)>,
    pose: Pose,
    pose_grad: PoseGradient,
    state: RigState,
}

/// One frame's objective, as argmin sees it.
struct FrameProblem<'p, 'a> {
    fitter: &'p Fitter<'a>,
    objective: Objective<'p>,
    layout: &'p Layout,
    measured: &'p [SensorReading],
    mask: &'p [bool],
    cache: &'p RefCell<Cache>,
    /// The prediction, as Omega, and the term's inverse variances (with an [`Anchor`]).
    anchor: Option<(Vec<f64>, Vec<f64>)>,
}

impl FrameProblem<'_, '_> {
    /// Evaluates E and its gradient at `x` unless `x` is the point last evaluated
    /// (argmin asks for cost and gradient of one point separately); the value.
    fn evaluate(&self, x: &[f64]) -> f64 {
        let mut c = self.cache.borrow_mut();
        if c.x.as_slice() != x {
            let Cache { pose, pose_grad, state, .. } = &mut *c;
            self.layout.write(x, pose);
            let s = &self.fitter.settings;
            let mut value = self.objective.loss_and_gradient(pose, self.measured, self.mask, state, pose_grad);
            value += self.fitter.prior.energy(pose, s.prior_weight, &mut pose_grad.rotations) * s.prior_weight;
            for (g, b) in pose_grad.betas.iter_mut().zip(&pose.betas) {
                value += 0.5 * s.shape_weight * b * b;
                *g += s.shape_weight * b;
            }
            if let Some((at, w)) = &self.anchor {
                let d = |i: usize| x[i] - at[i];
                value += 0.5 * (0..x.len()).map(|i| w[i] * d(i) * d(i)).sum::<f64>();
                self.layout.add_gradient(pose_grad, |i| w[i] * d(i));
            }
            let grad = self.layout.gradient(pose_grad);
            let finite = value.is_finite() && grad.iter().all(|g| g.is_finite());
            if finite && c.best.as_ref().is_none_or(|(b, _)| value < *b) {
                c.best = Some((value, x.to_vec()));
            }
            c.x.clear();
            c.x.extend_from_slice(x);
            // A non-finite point (a rotation through pi) is made merely bad, so the line search backs off.
            c.value = if finite { value } else { f64::MAX / 4.0 };
            c.grad = if finite { grad } else { vec![0.0; x.len()] };
        }
        c.value
    }
}

impl CostFunction for FrameProblem<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Vec<f64>) -> Result<f64, ArgminError> {
        Ok(self.evaluate(x))
    }
}

impl Gradient for FrameProblem<'_, '_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Vec<f64>) -> Result<Vec<f64>, ArgminError> {
        self.evaluate(x);
        Ok(self.cache.borrow().grad.clone())
    }
}

impl<'a> Fitter<'a> {
    /// The loss of the sensor term, per the method and noise settings.
    fn loss_config(&self) -> LossConfig {
        let s = &self.settings;
        LossConfig {
            norm: Norm::Squared,
            position_weight: 1.0 / (2.0 * s.position_sigma_m * s.position_sigma_m),
            orientation_weight: match self.method {
                FitMethod::PosOri => 1.0 / (4.0 * s.orientation_sigma_rad * s.orientation_sigma_rad),
                FitMethod::PosOnly => 0.0,
            },
        }
    }

    /// The objective of one frame at `pose` and its gradient dE/dOmega (model
    /// joints, translation, shape), with the prediction term about `predicted`
    /// where the settings have an [`Anchor`] and one is given.
    pub fn objective(
        &self,
        pose: &Pose,
        measured: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        predicted: Option<&Pose>,
    ) -> (f64, PoseGradient) {
        let layout = Layout::new(self.model);
        let cache = RefCell::new(self.cache(pose));
        let problem = self.problem(&layout, measured, mask, offsets, &cache, predicted);
        let value = problem.evaluate(&layout.read(pose));
        let g = cache.into_inner().pose_grad;
        (value, g)
    }

    fn cache(&self, pose: &Pose) -> Cache {
        Cache {
            x: Vec::new(),
            value: 0.0,
            grad: Vec::new(),
            best: None,
            pose: pose.clone(),
            pose_grad: PoseGradient::zeros(self.model),
            state: RigState::default(),
        }
    }

    fn problem<'p>(
        &'p self,
        layout: &'p Layout,
        measured: &'p [SensorReading],
        mask: &'p [bool],
        offsets: &'p [SensorOffset],
        cache: &'p RefCell<Cache>,
        predicted: Option<&Pose>,
    ) -> FrameProblem<'p, 'a> {
        let objective = Objective { model: self.model, rig: self.rig, offsets, config: self.loss_config() };
        let anchor = self
            .settings
            .anchor
            .zip(predicted)
            .map(|(a, p)| (layout.read(p), layout.anchor_weights(&a, self.model.shape_dims)));
        FrameProblem { fitter: self, objective, layout, measured, mask, cache, anchor }
    }

    /// Minimises one frame's objective from `start` (with the prediction term
    /// about `start` where the settings have an [`Anchor`] and `anchored`): the
    /// best point found and its value.
    fn minimise(
        &self,
        start: &Pose,
        measured: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        iterations: u64,
        anchored: bool,
    ) -> (Pose, f64) {
        let layout = Layout::new(self.model);
        let cache = RefCell::new(self.cache(start));
        let problem = self.problem(&layout, measured, mask, offsets, &cache, anchored.then_some(start));
        let x0 = layout.read(start);
        let v0 = problem.evaluate(&x0);
        let solver = LBFGS::new(MoreThuenteLineSearch::new(), 10);
        // A failed line search ends the frame's iterations; the best point evaluated stands.
        let _ = Executor::new(problem, solver).configure(|st| st.param(x0.clone()).max_iters(iterations)).run();
        let c = cache.into_inner();
        let (value, x) = c.best.unwrap_or((v0, x0));
        let mut pose = start.clone();
        layout.write(&x, &mut pose);
        (pose, value)
    }

    /// Base poses (`Pose::base`) rigidly aligned to the frame's sensors: by their positions
    /// (Kabsch), and for pos+ori also by each sensor's orientation.
    fn starts(&self, measured: &[SensorReading], mask: &[bool], offsets: &[SensorOffset]) -> Vec<Pose> {
        let rest = Pose::base(self.model);
        let mut state = RigState::default();
        self.rig.read(self.model, &rest, offsets, &mut state);
        let present: Vec<usize> = (0..measured.len()).filter(|&i| usable(&measured[i], mask[i])).collect();
        let root = (0..self.model.num_joints()).find(|&j| self.model.parents[j].is_none()).unwrap_or(0);
        let root_at = self.model.shaped_joint(root, &rest.betas);
        // Root rotation R and the translation that best puts R-rotated rest sensors on the measured ones.
        let pose_for = |r: Mat3| {
            let mut p = rest.clone();
            p.rotations[root] = rotation::log(&r);
            let n = present.len().max(1) as f64;
            let shift: Vec3 = present
                .iter()
                .map(|&i| measured[i].position - r * (state.readings[i].position - root_at) - root_at)
                .sum::<Vec3>()
                / n;
            p.trans = shift;
            p
        };
        let mut starts = Vec::new();
        if present.len() >= 3 {
            let a: Vec<Vec3> = present.iter().map(|&i| state.readings[i].position).collect();
            let b: Vec<Vec3> = present.iter().map(|&i| measured[i].position).collect();
            starts.push(pose_for(procrustes(&a, &b, false).rotation));
        }
        if self.method == FitMethod::PosOri {
            for &i in &present {
                starts.push(pose_for(measured[i].rotation * state.readings[i].rotation.transpose()));
            }
        }
        if starts.is_empty() {
            starts.push(pose_for(Mat3::identity()));
        }
        starts
    }

    /// Fits one frame from the previous frame's pose (`None`: the first frame,
    /// from every rigid start), held near it where the settings have an [`Anchor`].
    pub fn fit_frame(
        &self,
        previous: Option<&Pose>,
        measured: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
    ) -> Pose {
        let any = (0..measured.len()).any(|i| usable(&measured[i], mask[i]));
        match previous {
            Some(p) if !any => p.clone(),
            Some(p) => self.minimise(p, measured, mask, offsets, self.settings.iterations, true).0,
            None if !any => Pose::base(self.model),
            None => self
                .starts(measured, mask, offsets)
                .iter()
                .map(|s| self.minimise(s, measured, mask, offsets, self.settings.first_iterations, false))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(p, _)| p)
                .unwrap_or_else(|| Pose::base(self.model)),
        }
    }

    /// Fits every frame of `readings` (frames x sensors, with presence `mask`)
    /// in order, each from the previous one's solution: a causal estimate.
    pub fn fit(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
    ) -> Result<Vec<Pose>, FitError> {
        self.fit_reporting(readings, mask, offsets, || {})
    }

    /// [`Self::fit`], calling `frame_done` after each frame (for progress).
    pub fn fit_reporting(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        mut frame_done: impl FnMut(),
    ) -> Result<Vec<Pose>, FitError> {
        let (s, offsets) = self.checked(readings, mask, offsets)?;
        let mut out: Vec<Pose> = Vec::with_capacity(readings.len() / s);
        for (r, m) in readings.chunks(s).zip(mask.chunks(s)) {
            let pose = self.fit_frame(out.last(), r, m, &offsets);
            out.push(pose);
            frame_done();
        }
        Ok(out)
    }

    /// Refines a learned estimate (one pose per frame, `starts`). Without an
    /// [`Anchor`] or a [`Refit`] every frame is fitted from its own start; with
    /// either, frame t starts from a prediction, the estimate at t corrected as
    /// the refinement corrected it at t-1 ([`predict`], by the anchor's memory,
    /// else 1), so the refinement keeps the estimate's motion and carries its
    /// corrections (still causal: frame t reads nothing after t). An anchor holds
    /// each fit near its prediction; a refit gate fits only the frames whose
    /// prediction disagrees with a sensor (for as many frames in a row as its
    /// persistence asks) and keeps the others as predicted, and may ease its
    /// corrections into the output.
    pub fn refine(
        &self,
        starts: &[Pose],
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
    ) -> Result<Vec<Pose>, FitError> {
        Ok(self.refine_marked(starts, readings, mask, offsets)?.0)
    }

    /// [`Self::refine`], with whether each frame was fitted.
    pub fn refine_marked(
        &self,
        starts: &[Pose],
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
    ) -> Result<(Vec<Pose>, Vec<bool>), FitError> {
        let (s, offsets) = self.checked(readings, mask, offsets)?;
        if starts.len() * s != readings.len() {
            return Err(FitError::Settings(format!("{} starts for {} frames", starts.len(), readings.len() / s)));
        }
        let frames = readings.chunks(s).zip(mask.chunks(s)).zip(starts);
        let (anchor, refit) = (self.settings.anchor, self.settings.refit);
        if anchor.is_none() && refit.is_none() {
            let poses = frames.map(|((r, m), start)| self.fit_frame(Some(start), r, m, &offsets)).collect();
            return Ok((poses, vec![true; starts.len()]));
        }
        let memory = anchor.map_or(1.0, |a| a.memory);
        let mut state = RigState::default();
        let mut out: Vec<Pose> = Vec::with_capacity(starts.len());
        let mut fitted: Vec<bool> = Vec::with_capacity(starts.len());
        // Frames in a row, up to this one, whose predictions disagree with their sensors.
        let mut disagreeing = 0usize;
        for (t, ((r, m), start)) in frames.enumerate() {
            let predicted = match out.last() {
                Some(refined) => predict(refined, &starts[t - 1], start, memory),
                None => start.clone(),
            };
            let fit = match refit {
                None => true,
                Some(g) if g.complete_frames_only && m.contains(&false) => false,
                Some(g) => {
                    let disagrees = !self.agrees(&predicted, r, m, &offsets, &g, &mut state);
                    disagreeing = if disagrees { disagreeing + 1 } else { 0 };
                    disagrees && (disagreeing >= g.persistence || fitted.last() == Some(&true))
                }
            };
            out.push(if fit { self.fit_frame(Some(&predicted), r, m, &offsets) } else { predicted });
            fitted.push(fit);
        }
        if let (Some(tau), Some(first)) = (refit.and_then(|g| g.easing_frames), out.first()) {
            let mut easing = Easing::new(tau, Correction::between(&starts[0], first));
            out = out.iter().zip(starts).map(|(o, s)| easing.step(&Correction::between(s, o)).apply(s)).collect();
        }
        Ok((out, fitted))
    }

    /// Whether every present sensor of `pose`'s body (with `offsets`) is within
    /// `gate` of its reading `measured` (pos-only: positions alone); the virtual
    /// sensors are read into `state`, which a refinement reuses frame to frame.
    pub fn agrees(
        &self,
        pose: &Pose,
        measured: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        gate: &Refit,
        state: &mut RigState,
    ) -> bool {
        self.rig.read(self.model, pose, offsets, state);
        (0..measured.len()).filter(|&i| usable(&measured[i], mask[i])).all(|i| {
            let (m, v) = (&measured[i], &state.readings[i]);
            (m.position - v.position).norm() <= gate.position_m
                && (self.method == FitMethod::PosOnly
                    || rotation::angle_between(&m.rotation, &v.rotation) <= gate.orientation_rad)
        })
    }

    /// The sensor count, after checking the inputs' sizes, and one offset per sensor.
    fn checked(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
    ) -> Result<(usize, Vec<SensorOffset>), FitError> {
        let s = self.rig.len();
        if s == 0 || !readings.len().is_multiple_of(s) || mask.len() != readings.len() {
            return Err(FitError::Settings(format!(
                "{} readings and {} presence flags for {s} sensors",
                readings.len(),
                mask.len()
            )));
        }
        if !offsets.is_empty() && offsets.len() != s {
            return Err(FitError::Settings(format!("{} offsets for {s} sensors", offsets.len())));
        }
        let offsets = if offsets.is_empty() { vec![SensorOffset::default(); s] } else { offsets.to_vec() };
        Ok((s, offsets))
    }
}

/// The learned estimate `now` (frame t) corrected as frame t-1's refined pose
/// `refined` corrected the estimate `before` (t-1), the correction scaled by
/// `memory`: each joint `R_now (R_before^T R_refined)^memory` (the geodesic from
/// `R_now` to `R_now R_before^T R_refined`), the translation and shape
/// `now + memory (refined - before)`. At `memory` 1 it is `refined` moved by the
/// estimate's change from t-1 to t.
pub fn predict(refined: &Pose, before: &Pose, now: &Pose, memory: f64) -> Pose {
    let mut kept = Correction::none(now);
    kept.approach(&Correction::between(before, refined), memory);
    kept.apply(now)
}
