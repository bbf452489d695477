//! Sensor accuracy analysis (paper Sec. 6.1, Fig. 6): two 6-DoF tracks of the same
//! rigid body (e.g. EM and optical), in different world frames and with different
//! mounting points, are aligned by a constant world transform X and a constant
//! body offset Y (`pose_b = X pose_a Y`), fitted by alternating orthogonal
//! Procrustes and linear least squares; then per-frame position and angle errors.

use empose_math::rotation::nearest_rotation;
use empose_math::{Mat3, Vec3};

/// A rigid transform x -> R x + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation.
    pub rotation: Mat3,
    /// Translation.
    pub translation: Vec3,
}

/// The fitted alignment and the residual errors.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// World transform from track a's frame to track b's.
    pub world: Rigid,
    /// Body offset: b's mounting point and axes in a's body frame.
    pub offset: Rigid,
    /// Per-frame position error, metres (frames present in both tracks).
    pub position_errors: Vec<f64>,
    /// Per-frame angle error, degrees.
    pub angle_errors: Vec<f64>,
}

/// Orthogonal Procrustes: the rigid transform minimising sum |b_i - (R a_i + t)|^2.
pub fn procrustes(a: &[Vec3], b: &[Vec3]) -> Rigid {
    let fit = empose_math::procrustes::procrustes(a, b, false);
    Rigid { rotation: fit.rotation, translation: fit.translation }
}

/// Median of a list (NaN-free); 0 for an empty list.
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        0.5 * (s[m - 1] + s[m])
    }
}

/// Aligns track b to track a; `None` entries (missing samples) are skipped.
/// Returns `None` when fewer than three frames are present in both.
pub fn align(a: &[Option<(Vec3, Mat3)>], b: &[Option<(Vec3, Mat3)>]) -> Option<Alignment> {
    let pairs: Vec<((Vec3, Mat3), (Vec3, Mat3))> = a.iter().zip(b).filter_map(|(x, y)| Some(((*x)?, (*y)?))).collect();
    if pairs.len() < 3 {
        return None;
    }
    let mut lever = Vec3::zeros();
    let mut world = Rigid { rotation: Mat3::identity(), translation: Vec3::zeros() };
    let mut offset_rot = Mat3::identity();
    for _ in 0..10 {
        // X from the lever-corrected points of a onto b.
        let pa: Vec<Vec3> = pairs.iter().map(|((p, r), _)| p + r * lever).collect();
        let pb: Vec<Vec3> = pairs.iter().map(|(_, (p, _))| *p).collect();
        world = procrustes(&pa, &pb);
        // Y's rotation: chordal mean of R_a^T R_X^T R_b.
        let sum = pairs
            .iter()
            .fold(Mat3::zeros(), |s, ((_, ra), (_, rb))| s + ra.transpose() * world.rotation.transpose() * rb);
        offset_rot = nearest_rotation(&sum);
        // Lever arm and world translation by least squares: p_b - R_X p_a = R_X R_a l + t.
        let (mut ata, mut atb) = (nalgebra::Matrix6::<f64>::zeros(), nalgebra::Vector6::<f64>::zeros());
        for ((p, ra), (q, _)) in &pairs {
            let m = world.rotation * ra;
            let mut row = nalgebra::Matrix3x6::<f64>::zeros();
            row.fixed_view_mut::<3, 3>(0, 0).copy_from(&m);
            row.fixed_view_mut::<3, 3>(0, 3).copy_from(&Mat3::identity());
            let rhs = q - world.rotation * p;
            ata += row.transpose() * row;
            atb += row.transpose() * rhs;
        }
        if let Some(x) = ata.lu().solve(&atb) {
            lever = Vec3::new(x[0], x[1], x[2]);
            world.translation = Vec3::new(x[3], x[4], x[5]);
        }
    }
    let mut position_errors = Vec::with_capacity(pairs.len());
    let mut angle_errors = Vec::with_capacity(pairs.len());
    for ((p, ra), (q, rb)) in &pairs {
        let predicted = world.rotation * (p + ra * lever) + world.translation;
        position_errors.push((q - predicted).norm());
        let rel = (world.rotation * ra * offset_rot).transpose() * rb;
        angle_errors.push(empose_math::rotation::log(&rel).norm().to_degrees());
    }
    Some(Alignment { world, offset: Rigid { rotation: offset_rot, translation: lever }, position_errors, angle_errors })
}
