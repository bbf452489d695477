//! Twist repair: moves twist that joint positions cannot observe along a limb
//! so that every joint of the limb is inside its anatomical limits.
//!
//! Why: a mocap solve or a rig conversion knows a nearly straight arm or a
//! pointed foot only by its joint positions, and those fix the *sum* of the
//! twists along the limb, not how it is shared. Converted CMU ballet and
//! climbing takes put 150–180° into the upper arm and take it back in the hand
//! (a "candy wrapper"), which no arm can do and which a sensor strapped to
//! that upper arm would never see.
//!
//! How: turning bone `k`'s world frame about its own bone by `delta_k`, with
//! every other bone's world rotation kept, moves no joint (the child joint lies
//! on that bone) and changes only the local rotations of `k` and its child:
//! `L_k <- L_k Rot(b_k, delta_k)`, `L_c <- Rot(b_k, -delta_k) L_c`, `b_k` the
//! bone in `k`'s rest frame. All joints of a chain but the last get a `delta`;
//! the last keeps its world rotation.
//!
//! Which turns: per frame, those that minimise the degrees outside the limits
//! (a tiny `|delta|^2` breaks ties, so an outside frame moves just inside). A
//! frame inside the limits whose neighbours need no turn is left exactly as it
//! is. Over time a beam search keeps a few candidates per frame (no turn, the
//! previous frame's turns carried over, a fresh search) and scores each by its
//! cheapest path, jumps between frames included, so that the output stays
//! continuous when a twist passes half a turn; a smoothing pass then spreads
//! what the limits pushed over the neighbouring frames.

use empose_math::{rotation, Mat3, Vec3};

use crate::anatomy::JointLimits;
use crate::retarget::TargetSkeleton;

/// Weight of `|delta|^2` (degrees) against degrees outside the limits: only a
/// tie-break among turns that are inside (a half turn of every bone costs 1°).
const NORM_WEIGHT: f64 = 1e-5;
/// Cost of a jump between frames, per squared degree of turn: a 10° jump
/// weighs as 30° outside the limits in one frame. Measured on the CMU takes, 0.1
/// let the path jump by up to 40° a frame, 1.0 left a wrap in the tests outside.
const JUMP_WEIGHT: f64 = 0.3;
/// Fastest easing of a carried turn back towards none, degrees per frame.
const EASE_DEG: f64 = 2.0;
/// Smoothing sweeps over a path of turns (a push spreads over about their square root in frames).
const SMOOTH_SWEEPS: usize = 100;
/// Candidate turns kept per frame.
const MAX_CANDIDATES: usize = 6;
/// The search aims this far inside the limits, so that where it stops (within its
/// last step) is inside them.
const MARGIN_DEG: f64 = 0.5;

/// One twist chain: its joints and each moved bone's direction in its rest frame.
#[derive(Debug, Clone)]
struct Chain {
    joints: Vec<usize>,
    bones: Vec<Vec3>,
}

/// What a repair changed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RepairReport {
    /// Frames in which any bone was turned.
    pub frames_changed: usize,
    /// Frames looked at.
    pub frames: usize,
    /// Largest turn of any bone, degrees.
    pub max_turn_deg: f64,
}

impl RepairReport {
    /// Fraction of frames changed.
    pub fn changed_frac(&self) -> f64 {
        self.frames_changed as f64 / self.frames.max(1) as f64
    }
}

/// Twist repair along the twist chains of a limits table.
#[derive(Debug, Clone)]
pub struct TwistRepair<'a> {
    limits: &'a JointLimits,
    chains: Vec<Chain>,
}

impl<'a> TwistRepair<'a> {
    /// Repair along `limits`' twist chains on `target` (the skeleton the limits were read for).
    pub fn new(limits: &'a JointLimits, target: &TargetSkeleton) -> Self {
        let rest = &target.rest_joints;
        let chains = limits
            .twist_chains()
            .iter()
            .map(|joints| Chain {
                bones: joints
                    .windows(2)
                    .map(|w| (rest[w[1]] - rest[w[0]]).try_normalize(1e-12).unwrap_or_else(Vec3::y))
                    .collect(),
                joints: joints.clone(),
            })
            .collect();
        Self { limits, chains }
    }

    /// Repairs a clip's local axis-angle poses (frame-major, `joints` per frame) in place.
    pub fn repair_poses(&self, poses: &mut [Vec3], joints: usize) -> RepairReport {
        let joints = joints.max(1);
        let frames = poses.len() / joints;
        let mut changed = vec![false; frames];
        let mut report = RepairReport { frames, ..Default::default() };
        for chain in &self.chains {
            let local: Vec<Vec<Mat3>> = poses
                .chunks_exact(joints)
                .map(|frame| chain.joints.iter().map(|&j| rotation::exp(&frame[j])).collect())
                .collect();
            let turns = self.chain_turns(chain, &local);
            for ((frame, delta), (local, changed)) in
                poses.chunks_exact_mut(joints).zip(&turns).zip(local.iter().zip(&mut changed))
            {
                if delta.iter().any(|d| *d != 0.0) {
                    *changed = true;
                    for (k, &j) in chain.joints.iter().enumerate() {
                        frame[j] = rotation::log(&turned(chain, local, delta, k));
                    }
                    report.max_turn_deg = delta.iter().fold(report.max_turn_deg, |m, d| m.max(d.abs()));
                }
            }
        }
        report.frames_changed = changed.iter().filter(|c| **c).count();
        report
    }

    /// The turns (degrees) of one chain in every frame, by a beam search over time:
    /// each frame's candidates are no turn, the previous frame's candidates followed
    /// and (where the frame is outside) a fresh search; each is scored by its
    /// cheapest path so far, a jump between frames costing [`JUMP_WEIGHT`] per
    /// squared degree, and the cheapest [`MAX_CANDIDATES`] are kept.
    fn chain_turns(&self, chain: &Chain, local: &[Vec<Mat3>]) -> Vec<Vec<f64>> {
        let zero = vec![0.0; chain.bones.len()];
        let jump = |a: &[f64], b: &[f64]| JUMP_WEIGHT * a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
        // Per frame: (turns, cost of the cheapest path ending here, index of its previous candidate).
        let mut beams: Vec<Vec<(Vec<f64>, f64, usize)>> = Vec::with_capacity(local.len());
        for frame in local {
            let clean = self.outside(chain, frame, &zero, 0.0) == 0.0;
            let previous = beams.last().map_or(&[][..], |c| c.as_slice());
            if clean && previous.iter().all(|(d, _, _)| *d == zero) {
                let i = (0..previous.len()).min_by(|a, b| previous[*a].1.total_cmp(&previous[*b].1)).unwrap_or(0);
                let acc = previous.get(i).map_or(0.0, |p| p.1);
                beams.push(vec![(zero.clone(), acc, i)]);
                continue;
            }
            let inside = |d: &[f64]| self.outside(chain, frame, d, MARGIN_DEG);
            let cost = |d: &[f64]| {
                if clean && d == zero.as_slice() {
                    return 0.0;
                }
                inside(d) + NORM_WEIGHT * d.iter().map(|x| x * x).sum::<f64>()
            };
            let mut found: Vec<Vec<f64>> = vec![zero.clone()];
            found.extend(previous.iter().map(|(d, _, _)| follow(&inside, d)));
            if !clean {
                found.push(pattern_search(&cost, coarse_search(&cost, zero.clone()), 8.0));
            }
            let mut beam: Vec<(Vec<f64>, f64, usize)> = Vec::new();
            for d in found {
                if beam.iter().any(|(e, _, _)| e.iter().zip(&d).all(|(a, b)| (a - b).abs() < 0.5)) {
                    continue;
                }
                let (acc, from) = previous
                    .iter()
                    .enumerate()
                    .map(|(i, (e, acc, _))| (acc + jump(&d, e), i))
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .unwrap_or((0.0, 0));
                let c = cost(&d);
                beam.push((d, acc + c, from));
            }
            beam.sort_by(|a, b| a.1.total_cmp(&b.1));
            beam.truncate(MAX_CANDIDATES);
            beams.push(beam);
        }
        let mut path = vec![Vec::new(); beams.len()];
        let mut i = 0; // each beam is sorted: its first candidate ends the cheapest path
        for t in (0..beams.len()).rev() {
            path[t] = beams[t][i].0.clone();
            i = beams[t][i].2;
        }
        self.smooth(chain, local, &mut path);
        path
    }

    /// Smooths a path of turns where the limits allow: a frame's turns become the
    /// mean of its neighbours' unless that takes it further outside. The beam search
    /// moves a turn only when the limits push it, which can be several degrees a
    /// frame; this spreads such pushes over the frames before and after.
    fn smooth(&self, chain: &Chain, local: &[Vec<Mat3>], path: &mut [Vec<f64>]) {
        let zero = |d: &[f64]| d.iter().all(|x| *x == 0.0);
        for _ in 0..SMOOTH_SWEEPS {
            for t in 1..path.len().saturating_sub(1) {
                if zero(&path[t - 1]) && zero(&path[t]) && zero(&path[t + 1]) {
                    continue;
                }
                let mean: Vec<f64> = path[t - 1].iter().zip(&path[t + 1]).map(|(a, b)| (a + b) / 2.0).collect();
                let limit = self.outside(chain, &local[t], &path[t], MARGIN_DEG);
                if self.outside(chain, &local[t], &mean, MARGIN_DEG) <= limit {
                    path[t] = mean;
                }
            }
        }
        // What diffused into clean frames below a hundredth of a degree is no repair.
        for d in path.iter_mut().filter(|d| d.iter().all(|x| x.abs() < 0.01)) {
            d.iter_mut().for_each(|x| *x = 0.0);
        }
    }

    /// Degrees outside the limits (narrowed by `margin`) of the chain's joints after turns `delta`.
    fn outside(&self, chain: &Chain, local: &[Mat3], delta: &[f64], margin: f64) -> f64 {
        (0..chain.joints.len())
            .map(|k| self.limits.excess_deg(chain.joints[k], &turned(chain, local, delta, k), margin).unwrap_or(0.0))
            .sum()
    }
}

/// Local rotation of the chain's joint `k` after turning bones `0..` by `delta` (degrees):
/// its own turn on the right, its parent bone's turn undone on the left.
fn turned(chain: &Chain, local: &[Mat3], delta: &[f64], k: usize) -> Mat3 {
    let turn = |i: usize, sign: f64| rotation::exp(&(chain.bones[i] * (sign * delta[i].to_radians())));
    let mut r = local[k];
    if k < delta.len() {
        r *= turn(k, 1.0);
    }
    if k > 0 {
        r = turn(k - 1, -1.0) * r;
    }
    r
}

/// The previous frame's turns carried into this frame: moved only as far as the
/// limits push them (so that they stay on their branch), then eased back
/// towards no turn by at most [`EASE_DEG`] where the limits allow it.
fn follow(outside: &dyn Fn(&[f64]) -> f64, previous: &[f64]) -> Vec<f64> {
    let pushed = pattern_search(outside, previous.to_vec(), 4.0);
    let norm = pushed.iter().map(|x| x * x).sum::<f64>().sqrt();
    let limit = outside(&pushed);
    let mut ease = EASE_DEG.min(norm);
    while ease > 0.1 {
        let eased: Vec<f64> = pushed.iter().map(|x| x - x / norm * ease).collect();
        if outside(&eased) <= limit {
            return eased;
        }
        ease /= 2.0;
    }
    pushed
}

/// Coordinate-wise scan of whole turns in 30° steps, twice over: finds the basin
/// a search from zero would miss when the twist is near half a turn.
fn coarse_search(cost: &dyn Fn(&[f64]) -> f64, mut x: Vec<f64>) -> Vec<f64> {
    for _ in 0..2 {
        for i in 0..x.len() {
            let best = (-6..=6)
                .map(|s| f64::from(s) * 30.0)
                .map(|v| {
                    let mut y = x.clone();
                    y[i] = v;
                    (cost(&y), v)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map_or(0.0, |b| b.1);
            x[i] = best;
        }
    }
    x
}

/// Pattern search from `x` along every direction of {-1, 0, 1}^m (the diagonals
/// let it follow an edge where two joints' limits meet), steps halving from `step` to 1/8°.
fn pattern_search(cost: &dyn Fn(&[f64]) -> f64, mut x: Vec<f64>, mut step: f64) -> Vec<f64> {
    let m = x.len() as u32;
    let directions: Vec<Vec<f64>> = (0..3usize.pow(m))
        .filter(|&code| code != (3usize.pow(m) - 1) / 2)
        .map(|code| (0..m).map(|i| (code / 3usize.pow(i) % 3) as f64 - 1.0).collect())
        .collect();
    let mut best = cost(&x);
    while step >= 0.125 {
        let mut moved = false;
        for d in &directions {
            let y: Vec<f64> = x.iter().zip(d).map(|(a, b)| a + b * step).collect();
            let c = cost(&y);
            if c < best {
                (best, x, moved) = (c, y, true);
                break;
            }
        }
        if !moved {
            step /= 2.0;
        }
    }
    x
}
