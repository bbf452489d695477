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
//! Which turns: those of the cheapest path over the whole clip, the cost of a
//! frame being the degrees outside the limits (`OUTSIDE_WEIGHT` each; a small
//! `|delta|^2` term breaks ties, so an outside frame moves just inside) and a
//! jump between frames costing `JUMP_WEIGHT` per squared degree. The path is found by dynamic programming
//! (Viterbi) over a grid of turns: first the whole circle in 10° steps, so that
//! the branch on which a twist passes half a turn is chosen over the whole clip
//! and not frame by frame, then in 1° and 0.1° steps within 10 steps of the
//! coarser path. Each level is solved exactly on its grid, so the result is a
//! steady function of the input: a tiny change of the rotations can change it
//! only where two paths on a grid cost the same to rounding. The jump is a squared distance, so
//! the minimum over the previous frame's turns is a distance transform, linear in
//! the grid's size per axis. Frames further than `PAD_FRAMES` from any frame
//! outside the limits are left exactly as they are.

use empose_math::{rotation, Mat3, Vec3};

use crate::anatomy::JointLimits;
use crate::retarget::TargetSkeleton;

/// Cost of a degree outside the limits in one frame. Against [`JUMP_WEIGHT`]: a
/// 10° jump costs as much as 10° outside. Measured on the tests and the CMU
/// takes: at 1 the cheapest path cuts the corner where a wrap peaks (the test's
/// arm up to 8° outside on 7% of its frames, to move less); at 10 or 100, where
/// no turn brings a joint inside, it chases small gains with jumps (frames whose
/// largest step grows by over 10° against the source's: 139 at 10, 206 at 100,
/// 62 at 3).
const OUTSIDE_WEIGHT: f64 = 3.0;
/// Weight of `|delta|^2` (degrees): only a tie-break among turns that are inside.
const NORM_WEIGHT: f64 = 1e-4;
/// Cost of a jump between frames, per squared degree of turn.
const JUMP_WEIGHT: f64 = 0.3;
/// The grid's unit: every turn is a whole number of these.
const UNIT_DEG: f64 = 0.1;
/// The coarsest grid's step over the whole circle, in units.
const COARSE_STEP: i64 = 100;
/// The finer grids: their step (units) and how many steps either side of the coarser path they reach.
const FINE_LEVELS: [(i64, i64); 2] = [(10, 10), (1, 10)];
/// A full turn, in units.
const TURN: i64 = 3600;
/// Frames before and after a frame outside the limits over which a path may ease its turns in and out.
const PAD_FRAMES: usize = 90;
/// The search aims this far inside the limits (for turned joints), so that
/// rounding in writing the rotations back leaves them inside.
const MARGIN_DEG: f64 = 0.05;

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

    /// The turns (degrees) of one chain in every frame: zero away from frames
    /// outside the limits, the cheapest path over each stretch that holds some.
    fn chain_turns(&self, chain: &Chain, local: &[Vec<Mat3>]) -> Vec<Vec<f64>> {
        let m = chain.bones.len();
        let zero = vec![0.0; m];
        let outside: Vec<bool> = local.iter().map(|f| self.outside(chain, f)).collect();
        let mut turns = vec![zero; local.len()];
        for (start, end) in stretches(&outside, PAD_FRAMES) {
            let frames = &local[start..end];
            let ends = (start > 0, end < local.len());
            let mut path = self.cheapest_path(chain, frames, &Grid::circle(m, frames.len(), COARSE_STEP), ends);
            unwrap_turns(&mut path);
            for (step, reach) in FINE_LEVELS {
                path = self.cheapest_path(chain, frames, &Grid::around(&path, step, reach), ends);
            }
            for (turn, units) in turns[start..end].iter_mut().zip(&path) {
                *turn = units.iter().map(|u| wrapped(*u) as f64 * UNIT_DEG).collect();
            }
        }
        turns
    }

    /// The cheapest path (turns in units, per frame) over `frames` on `grid`.
    /// `ends`: whether the frame before and the frame after the stretch exist
    /// (they keep their rotations, so a jump to them is paid for).
    fn cheapest_path(&self, chain: &Chain, frames: &[Vec<Mat3>], grid: &Grid, ends: (bool, bool)) -> Vec<Vec<i64>> {
        let states = viterbi(grid, frames.len(), |t| self.frame_costs(chain, &frames[t], grid, t), ends);
        states.iter().enumerate().map(|(t, &s)| grid.turns(t, s)).collect()
    }

    /// Cost of every state of frame `t` of `grid`: the degrees outside the limits,
    /// weighted, plus the tie-break. Joint `k`'s local rotation depends only on the turns of bones
    /// `k - 1` and `k`, so the costs are sums of per-joint tables over one or two axes.
    fn frame_costs(&self, chain: &Chain, local: &[Mat3], grid: &Grid, t: usize) -> Vec<f64> {
        let (m, n) = (chain.bones.len(), grid.n);
        let values: Vec<Vec<i64>> = (0..m).map(|k| (0..n).map(|i| grid.value(t, k, i)).collect()).collect();
        let turn: Vec<Vec<Mat3>> = (0..m)
            .map(|k| {
                let b = chain.bones[k];
                values[k].iter().map(|u| rotation::exp(&(b * (*u as f64 * UNIT_DEG).to_radians()))).collect()
            })
            .collect();
        let j = |k: usize| chain.joints[k];
        // A joint inside its limits unturned costs nothing there; turned, it aims MARGIN_DEG inside.
        let excess = |k: usize, r: &Mat3, unturned: bool| {
            let margin = if unturned { 0.0 } else { MARGIN_DEG };
            OUTSIDE_WEIGHT * self.limits.excess_deg(j(k), r, margin).unwrap_or(0.0)
        };
        // A whole number of turns is no turn.
        let still = |k: usize, i: usize| wrapped(values[k][i]) == 0;
        let first: Vec<f64> = (0..n).map(|i| excess(0, &(local[0] * turn[0][i]), still(0, i))).collect();
        let last: Vec<f64> =
            (0..n).map(|i| excess(m, &(turn[m - 1][i].transpose() * local[m]), still(m - 1, i))).collect();
        let pairs: Vec<Vec<f64>> = (1..m)
            .map(|k| {
                (0..n * n)
                    .map(|ij| {
                        let (i, i2) = (ij / n, ij % n);
                        let r = turn[k - 1][i].transpose() * local[k] * turn[k][i2];
                        excess(k, &r, still(k - 1, i) && still(k, i2))
                    })
                    .collect()
            })
            .collect();
        let norm: Vec<Vec<f64>> = values
            .iter()
            .map(|v| v.iter().map(|u| NORM_WEIGHT * (wrapped(*u) as f64 * UNIT_DEG).powi(2)).collect())
            .collect();
        let mut costs = vec![0.0; grid.states()];
        let mut idx = vec![0usize; m];
        for c in costs.iter_mut() {
            let mut sum = first[idx[0]] + last[idx[m - 1]];
            for k in 1..m {
                sum += pairs[k - 1][idx[k - 1] * n + idx[k]];
            }
            *c = sum + (0..m).map(|k| norm[k][idx[k]]).sum::<f64>();
            // The next state: bone 0's index varies fastest.
            for i in idx.iter_mut() {
                *i += 1;
                if *i < n {
                    break;
                }
                *i = 0;
            }
        }
        costs
    }

    /// Whether any joint of the chain is outside its limits as the frame stands.
    fn outside(&self, chain: &Chain, local: &[Mat3]) -> bool {
        chain.joints.iter().zip(local).any(|(&j, r)| self.limits.excess_deg(j, r, 0.0).is_some_and(|e| e > 0.0))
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

/// Frames per block of [`viterbi`]'s backtracking: where each state's best came
/// from is kept for one block at a time (a frame of a leg's coarsest grid holds
/// 140 kB of it), the path's running costs at each block's start.
const BLOCK_FRAMES: usize = 512;

/// The cheapest path's state per frame on `grid`, by Viterbi: a frame's cost
/// (`cost(t)`, per state) plus [`JUMP_WEIGHT`] per squared degree between frames,
/// and between the stretch and the unturned frames beside it where `ends` says they exist.
fn viterbi(grid: &Grid, frames: usize, cost: impl Fn(usize) -> Vec<f64>, ends: (bool, bool)) -> Vec<usize> {
    viterbi_in_blocks(grid, frames, cost, ends, BLOCK_FRAMES)
}

/// [`viterbi`] with `block` frames per block: a stretch longer than a block is
/// run forward twice, once for the costs at each block's start and once per
/// block, last to first, for where its states came from.
fn viterbi_in_blocks(
    grid: &Grid,
    frames: usize,
    cost: impl Fn(usize) -> Vec<f64>,
    ends: (bool, bool),
    block: usize,
) -> Vec<usize> {
    let jump = JUMP_WEIGHT * (grid.step as f64 * UNIT_DEG).powi(2);
    let to_zero = |t: usize, state: usize| {
        let d = grid.turns(t, state);
        JUMP_WEIGHT * d.iter().map(|u| (wrapped(*u) as f64 * UNIT_DEG).powi(2)).sum::<f64>()
    };
    // From the running costs at frame `from` to those at `to`, and (if `keep`)
    // per frame after `from` and per pass over an axis, where each state's best came from.
    let run = |mut acc: Vec<f64>, from: usize, to: usize, keep: bool| {
        let mut came_from: Vec<Vec<Vec<u8>>> = Vec::new();
        for t in from + 1..=to {
            let (best, from) = grid.distance_transform(&acc, t, jump);
            acc = cost(t);
            acc.iter_mut().zip(&best).for_each(|(a, b)| *a += b);
            if keep {
                came_from.push(from);
            }
        }
        (acc, came_from)
    };
    let mut acc = cost(0);
    if ends.0 {
        acc.iter_mut().enumerate().for_each(|(s, a)| *a += to_zero(0, s));
    }
    let spans: Vec<(usize, usize)> = (0..frames.saturating_sub(1).div_ceil(block).max(1))
        .map(|b| (b * block, ((b + 1) * block).min(frames - 1)))
        .collect();
    let single = spans.len() == 1;
    let mut starts = Vec::with_capacity(spans.len());
    let mut kept = Vec::new();
    for &(from, to) in &spans {
        if !single {
            starts.push(acc.clone());
        }
        (acc, kept) = run(acc, from, to, single);
    }
    if ends.1 {
        acc.iter_mut().enumerate().for_each(|(s, a)| *a += to_zero(frames - 1, s));
    }
    // The first cheapest state: ties go to the lowest index.
    let mut state = (0..acc.len()).fold(0, |b, s| if acc[s] < acc[b] { s } else { b });
    let mut path = vec![0; frames];
    for (b, &(from, to)) in spans.iter().enumerate().rev() {
        let came_from = if single { std::mem::take(&mut kept) } else { run(starts[b].clone(), from, to, true).1 };
        for t in (from + 1..=to).rev() {
            path[t] = state;
            state = grid.previous_state(state, &came_from[t - from - 1]);
        }
    }
    path[0] = state;
    path
}

/// `u` units brought into half a turn either side of zero.
fn wrapped(u: i64) -> i64 {
    u - TURN * (u + TURN / 2).div_euclid(TURN)
}

/// Stretches `[start, end)` that hold every frame outside the limits with
/// `pad` frames either side, merged where they meet.
fn stretches(outside: &[bool], pad: usize) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for t in (0..outside.len()).filter(|t| outside[*t]) {
        let (start, end) = (t.saturating_sub(pad), (t + pad + 1).min(outside.len()));
        match out.last_mut() {
            Some(last) if start <= last.1 => last.1 = end,
            _ => out.push((start, end)),
        }
    }
    out
}

/// A path's turns made continuous: each frame's turn taken the way round that is
/// nearest the frame before (the circle's grid gives them within half a turn of zero).
fn unwrap_turns(path: &mut [Vec<i64>]) {
    for t in 1..path.len() {
        let (before, now) = path.split_at_mut(t);
        for (u, p) in now[0].iter_mut().zip(&before[t - 1]) {
            *u = p + wrapped(*u - p);
        }
    }
}

/// A grid of turns per frame: `n` values per bone, `value = origin + i * step`
/// (units), the same for every frame on the circle, centred on a coarser path otherwise.
struct Grid {
    n: usize,
    m: usize,
    step: i64,
    cyclic: bool,
    /// Per frame and bone, the turn of index 0, units.
    origins: Vec<Vec<i64>>,
}

impl Grid {
    /// The whole circle in `step`s (a divisor of a turn), the same in every frame.
    fn circle(m: usize, frames: usize, step: i64) -> Self {
        let origins = vec![vec![-TURN / 2; m]; frames];
        Self { n: (TURN / step) as usize, m, step, cyclic: true, origins }
    }

    /// `reach` steps of `step` either side of `path` (whole steps, so that frames' grids line up).
    fn around(path: &[Vec<i64>], step: i64, reach: i64) -> Self {
        debug_assert!(path.iter().flatten().all(|u| u % step == 0));
        let origins = path.iter().map(|d| d.iter().map(|u| u - reach * step).collect()).collect();
        Self { n: (2 * reach + 1) as usize, m: path[0].len(), step, cyclic: false, origins }
    }

    fn states(&self) -> usize {
        self.n.pow(self.m as u32)
    }

    /// Per bone, the index of `state` (bone 0 varies fastest).
    fn indices(&self, state: usize) -> Vec<usize> {
        (0..self.m).map(|k| state / self.n.pow(k as u32) % self.n).collect()
    }

    fn value(&self, t: usize, k: usize, i: usize) -> i64 {
        self.origins[t][k] + i as i64 * self.step
    }

    /// The turns of `state` in frame `t`, units.
    fn turns(&self, t: usize, state: usize) -> Vec<i64> {
        self.indices(state).iter().enumerate().map(|(k, &i)| self.value(t, k, i)).collect()
    }

    /// For every state of frame `t`: the least of `acc` (frame `t - 1`) plus `jump`
    /// per squared step between them, and per axis pass where it came from.
    fn distance_transform(&self, acc: &[f64], t: usize, jump: f64) -> (Vec<f64>, Vec<Vec<u8>>) {
        let n = self.n;
        let mut values = acc.to_vec();
        let mut out = vec![0.0; values.len()];
        let mut from = Vec::with_capacity(self.m);
        let mut envelope = Envelope::default();
        let mut line = vec![0.0; n];
        for k in 0..self.m {
            let stride = n.pow(k as u32);
            // Where frame t's index i lies on frame t - 1's axis: i + shift.
            let shift = (self.origins[t][k] - self.origins[t - 1][k]) / self.step;
            let mut arg = vec![0u8; values.len()];
            for base in (0..values.len()).step_by(stride * n).flat_map(|b| b..b + stride) {
                for (i, v) in line.iter_mut().enumerate() {
                    *v = values[base + i * stride];
                }
                envelope.fit(&line, jump, self.cyclic);
                for i in 0..n {
                    let (best, j) = envelope.at(i as i64 + shift);
                    out[base + i * stride] = best;
                    arg[base + i * stride] = j as u8;
                }
            }
            std::mem::swap(&mut values, &mut out);
            from.push(arg);
        }
        (values, from)
    }

    /// The state of the frame before from which `state`'s best came, undoing the passes last to first.
    fn previous_state(&self, state: usize, from: &[Vec<u8>]) -> usize {
        let mut s = state;
        for k in (0..self.m).rev() {
            let stride = self.n.pow(k as u32);
            let i = s / stride % self.n;
            s = s - i * stride + from[k][s] as usize * stride;
        }
        s
    }
}

/// The lower envelope of the parabolas `f[j] + a (x - j)^2` (Felzenszwalb and
/// Huttenlocher, "Distance transforms of sampled functions", 2012): the least of
/// them at any `x` in time linear in their number. On a circle `j` also runs half
/// a lap either side (no path jumps further), so that the distance is the shorter
/// way round. Its buffers are kept from line to line.
#[derive(Default)]
struct Envelope {
    /// Per parabola from `lo`: `f[j] + a j^2`.
    lifted: Vec<f64>,
    a: f64,
    n: i64,
    lo: i64,
    /// The parabolas on the envelope (their `j`) and where each starts.
    v: Vec<i64>,
    z: Vec<f64>,
    /// Where the last query was answered, for queries in increasing order.
    k: usize,
}

impl Envelope {
    fn fit(&mut self, f: &[f64], a: f64, cyclic: bool) {
        let n = f.len() as i64;
        let (lo, hi) = if cyclic { (-n / 2, n + n / 2) } else { (0, n) };
        (self.a, self.n, self.lo, self.k) = (a, n, lo, 0);
        self.lifted.clear();
        self.lifted.extend((lo..hi).map(|j| f[j.rem_euclid(n) as usize] + a * (j * j) as f64));
        self.v.clear();
        self.z.clear();
        for q in lo..hi {
            while let Some(&p) = self.v.last() {
                if self.meet(p, q) <= self.z[self.z.len() - 1] {
                    self.v.pop();
                    self.z.pop();
                } else {
                    break;
                }
            }
            let start = self.v.last().map_or(f64::NEG_INFINITY, |&p| self.meet(p, q));
            self.z.push(start);
            self.v.push(q);
        }
    }

    /// Where the parabolas of `p` and `q` cross.
    fn meet(&self, p: i64, q: i64) -> f64 {
        let lift = |j: i64| self.lifted[(j - self.lo) as usize];
        (lift(q) - lift(p)) / (2.0 * self.a * (q - p) as f64)
    }

    /// The envelope at `x` and the `j` (within `0..n`) it takes there. Queries of one fit must rise.
    fn at(&mut self, x: i64) -> (f64, usize) {
        while self.k + 1 < self.v.len() && self.z[self.k + 1] < x as f64 {
            self.k += 1;
        }
        let j = self.v[self.k];
        let value = self.lifted[(j - self.lo) as usize] - self.a * (j * j) as f64;
        (value + self.a * ((x - j) * (x - j)) as f64, j.rem_euclid(self.n) as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic spread of values in [0, 1).
    fn values(n: usize, seed: u64) -> Vec<f64> {
        (0..n as u64).map(|i| ((i * 7919 + seed * 104_729) % 1000) as f64 / 1000.0 * 50.0).collect()
    }

    #[test]
    fn viterbi_finds_the_cheapest_path_of_all() {
        let frames = 4;
        // Two bones, three values each, on the circle and on grids that move between frames.
        let path: Vec<Vec<i64>> = vec![vec![0, 30], vec![30, 0], vec![60, -60], vec![0, 0]];
        let grids = [
            Grid::circle(2, frames, 1200),
            Grid::circle(1, frames, 600),
            Grid::around(&path, 10, 1),
            Grid::around(&path, 30, 1),
        ];
        for (g, grid) in grids.iter().enumerate() {
            for seed in 0..5 {
                let n = grid.states();
                let costs: Vec<Vec<f64>> = (0..frames).map(|t| values(n, seed * 10 + t as u64)).collect();
                for ends in [(false, false), (true, false), (true, true)] {
                    let found = viterbi(grid, frames, |t| costs[t].clone(), ends);
                    for block in [1, 2, 3] {
                        let blocked = viterbi_in_blocks(grid, frames, |t| costs[t].clone(), ends, block);
                        assert_eq!(blocked, found, "in blocks of {block}");
                    }
                    let jump = |a: &[i64], b: &[i64]| {
                        JUMP_WEIGHT
                            * a.iter().zip(b).map(|(x, y)| (wrapped(x - y) as f64 * UNIT_DEG).powi(2)).sum::<f64>()
                    };
                    let total = |p: &[usize]| {
                        let turns: Vec<Vec<i64>> = p.iter().enumerate().map(|(t, &s)| grid.turns(t, s)).collect();
                        let zero = [0, 0];
                        let mut c: f64 = p.iter().enumerate().map(|(t, &s)| costs[t][s]).sum();
                        c += turns.windows(2).map(|w| jump(&w[0], &w[1])).sum::<f64>();
                        c += if ends.0 { jump(&turns[0], &zero) } else { 0.0 };
                        c + if ends.1 { jump(&turns[frames - 1], &zero) } else { 0.0 }
                    };
                    let best = (0..n.pow(frames as u32))
                        .map(|code| (0..frames).map(|t| code / n.pow(t as u32) % n).collect::<Vec<_>>())
                        .map(|p| total(&p))
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        (total(&found) - best).abs() < 1e-6,
                        "grid {g} seed {seed} {ends:?}: {} vs {best}",
                        total(&found)
                    );
                }
            }
        }
    }

    #[test]
    fn the_lower_envelope_is_the_brute_force_minimum() {
        for (n, shift, cyclic) in
            [(21, 0, false), (21, 3, false), (21, -7, false), (21, 25, false), (36, 0, true), (7, 0, true)]
        {
            for seed in 0..20 {
                let f = values(n, seed);
                let a = 0.37 * (1 + seed % 3) as f64;
                let mut envelope = Envelope::default();
                envelope.fit(&f, a, cyclic);
                let (best, arg): (Vec<f64>, Vec<usize>) = (0..n as i64).map(|i| envelope.at(i + shift)).unzip();
                for i in 0..n as i64 {
                    let x = i + shift;
                    let cost = |j: i64| {
                        let d =
                            if cyclic { (x - j).rem_euclid(n as i64).min((j - x).rem_euclid(n as i64)) } else { x - j };
                        f[j as usize] + a * (d * d) as f64
                    };
                    let want = (0..n as i64).map(cost).fold(f64::INFINITY, f64::min);
                    assert!(
                        (best[i as usize] - want).abs() < 1e-9,
                        "n {n} shift {shift} i {i}: {} vs {want}",
                        best[i as usize]
                    );
                    assert!((cost(arg[i as usize] as i64) - want).abs() < 1e-9, "its argmin");
                }
            }
        }
    }
}
