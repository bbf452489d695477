//! Forward kinematics along a kinematic tree: the one implementation every
//! skeleton in empose (body models, BVH hierarchies, retargeting) is posed with.

use crate::{Mat3, Vec3};

/// Poses a tree: for each joint j in `order` (parents before children),
/// `global[j] = global[parent] local[j]` and
/// `position[j] = position[parent] + global[parent] bone(j)`; a root takes
/// `global = local` and `position = root_position(j)`. Joints not in `order` are
/// left untouched.
pub fn forward(
    order: &[usize],
    parents: &[Option<usize>],
    local: &[Mat3],
    mut bone: impl FnMut(usize) -> Vec3,
    mut root_position: impl FnMut(usize) -> Vec3,
    global: &mut [Mat3],
    position: &mut [Vec3],
) {
    for &j in order {
        match parents[j] {
            None => {
                global[j] = local[j];
                position[j] = root_position(j);
            }
            Some(p) => {
                global[j] = global[p] * local[j];
                position[j] = position[p] + global[p] * bone(j);
            }
        }
    }
}

/// Joints ordered so that each parent comes before its children (breadth-first
/// from every root, in index order).
pub fn topological_order(parents: &[Option<usize>]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..parents.len()).filter(|&j| parents[j].is_none()).collect();
    let mut i = 0;
    while i < order.len() {
        let p = order[i];
        order.extend((0..parents.len()).filter(|&c| parents[c] == Some(p)));
        i += 1;
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation;

    #[test]
    fn two_bone_chain() {
        let parents = [None, Some(0), Some(1)];
        let local =
            [rotation::exp(&Vec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)), Mat3::identity(), Mat3::identity()];
        let mut g = [Mat3::zeros(); 3];
        let mut p = [Vec3::zeros(); 3];
        let order = topological_order(&parents);
        assert_eq!(order, vec![0, 1, 2]);
        forward(&order, &parents, &local, |_| Vec3::new(1.0, 0.0, 0.0), |_| Vec3::new(0.0, 0.0, 5.0), &mut g, &mut p);
        // The root turns +X into +Y: the chain runs up the Y axis.
        assert!((p[2] - Vec3::new(0.0, 2.0, 5.0)).norm() < 1e-12);
        assert!((g[2] - local[0]).norm() < 1e-12);
    }
}
