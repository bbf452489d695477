//! The open body model is left-right symmetric: its mesh, its shape space, its
//! joints and its skin weights. The cmu_mb rig's own are not (skin weights: 451
//! vertices off by more than 0.02, up to 0.26, so the left shin sensor followed
//! the foot and the right one did not; joints: the upper neck joint 0.87 mm off
//! the midline), so tools/export_open_body.py averages each with its mirror;
//! these tests fail on the assets exported before that.

use empose_body::BodyModel;
use empose_math::Vec3;
use std::collections::HashMap;

/// The joint on the other side, or the joint itself on the midline (the rule
/// the mirroring augmentation uses).
fn mirror_name(name: &str) -> String {
    empose_motion::resample::mirror_name(name).unwrap_or_else(|| name.to_string())
}

/// Each vertex's mirror vertex (the body's left is +X) and the largest distance
/// between a mirrored vertex and its partner, m.
fn mirror_vertices(verts: &[Vec3]) -> (Vec<usize>, f64) {
    const CELL: f64 = 1e-3;
    let cell = |p: Vec3| [(p.x / CELL).floor() as i64, (p.y / CELL).floor() as i64, (p.z / CELL).floor() as i64];
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    for (i, &v) in verts.iter().enumerate() {
        grid.entry(cell(v)).or_default().push(i);
    }
    let mut worst: f64 = 0.0;
    let partner = verts
        .iter()
        .map(|&v| {
            let m = Vec3::new(-v.x, v.y, v.z);
            let c = cell(m);
            let mut best = (f64::INFINITY, usize::MAX);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        for &j in grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]).into_iter().flatten() {
                            let d = (verts[j] - m).norm();
                            if d < best.0 {
                                best = (d, j);
                            }
                        }
                    }
                }
            }
            worst = worst.max(best.0);
            best.1
        })
        .collect();
    (partner, worst)
}

#[test]
fn the_mesh_and_the_joints_mirror() {
    let m = BodyModel::open_default();
    let (partner, gap) = mirror_vertices(&m.v_template);
    assert!(gap < 1e-4, "a vertex is {:.3} mm from the mirror of another", gap * 1e3);
    assert!(partner.iter().enumerate().all(|(i, &p)| partner[p] == i), "the mirror map is an involution");
    let betas: Vec<f64> = (0..m.shape_dims).map(|k| if k % 2 == 0 { 1.5 } else { -1.5 }).collect();
    let joints = m.shaped_joints(&betas);
    for (j, name) in m.joint_names.iter().enumerate() {
        let other = m.joint(&mirror_name(name)).unwrap_or_else(|| panic!("no mirror joint of {name}"));
        let (a, b) = (joints[j], joints[other]);
        assert!((Vec3::new(-a.x, a.y, a.z) - b).norm() < 1e-4, "{name} at {a:?}, its mirror at {b:?}");
    }
    let worst = (0..m.num_vertices())
        .map(|v| {
            let (a, b) = (m.shaped_vertex(v, &betas), m.shaped_vertex(partner[v], &betas));
            (Vec3::new(-a.x, a.y, a.z) - b).norm()
        })
        .fold(0.0, f64::max);
    assert!(worst < 2e-4, "a shaped vertex is {:.3} mm from its mirror's mirror", worst * 1e3);
}

#[test]
fn the_skin_weights_mirror() {
    let m = BodyModel::open_default();
    let (partner, _) = mirror_vertices(&m.v_template);
    let swap: Vec<usize> = m.joint_names.iter().map(|n| m.joint(&mirror_name(n)).unwrap()).collect();
    let dense = |v: usize| {
        let mut w = vec![0.0; m.num_joints()];
        for &(j, x) in &m.weights[v] {
            w[j as usize] = x;
        }
        w
    };
    let (mut off, mut worst) = (0, (0.0, 0));
    for (v, &p) in partner.iter().enumerate() {
        let (a, b) = (dense(v), dense(p));
        let d = (0..m.num_joints()).map(|j| (a[j] - b[swap[j]]).abs()).fold(0.0, f64::max);
        off += usize::from(d > 1e-4);
        if d > worst.0 {
            worst = (d, v);
        }
    }
    assert_eq!(
        off, 0,
        "{off} vertices' weights differ from their mirror's, the most {:.3} at vertex {}",
        worst.0, worst.1
    );
}
