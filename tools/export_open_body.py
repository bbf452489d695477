#!/usr/bin/env python3
"""Export empose's open default body model from the CC0 MakeHuman assets in anny.

Exact command (run from the repository root, in a venv with anny 0.6.2 and torch):

    python tools/export_open_body.py --out assets/body/empose-open.npz \
        --golden crates/empose-body/tests/data/open_golden.npz --seed 7

What it does
  1. Loads anny.Anny(rig="cmu_mb") (31 bones, the CMU MotionBuilder hierarchy).
  2. Keeps the body mesh only: the first 13,380 base-mesh vertices (MakeHuman group
     "body"); eyes, tongue and the other helper geometry are dropped. The joint
     cubes are not part of the mesh but still define the joints (anny's bone heads).
  3. Samples adult phenotypes (gender, age 18-70, muscle, weight, height,
     proportions), evaluates anny's rest vertices and bone heads for each, and takes
     a PCA of the stacked (vertices, joints): 10 components ordered by variance,
     scaled to unit variance, coefficient 0 = the sample mean body. Joints and
     vertices share the coefficients, so joints are exactly linear in shape.
  4. Rotates anny's Z-up, -Y-forward frame to empose's Y-up, +Z-forward frame
     (SMPL's), so the body's left is +X.
  5. Makes the skeleton and the skin weights mirror-symmetric (each joint and
     bone tail averaged with its mirror's, each vertex's weights with its mirror
     vertex's, left and right bones swapped): the rig's own are not.
  6. Writes the SMPL-layout npz plus the extension keys (see docs/body-model.md).
  7. Writes a golden file: vertices and joints for random (shape, pose) pairs,
     evaluated by anny's own forward kinematics and skinning code on the exported
     (float32) data, in float64.
"""
import argparse
import json
import os
import tempfile
import time

import numpy as np
import torch

import anny
from anny.models import rigged_model
from anny.utils import kinematics

BODY_VERTICES = 13380  # MakeHuman base mesh group "body" is vertices [0, 13380)
SHAPE_DIMS = 10
# anny (x, y, z) Z-up, facing -Y  ->  empose (x, z, -y) Y-up, facing +Z
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# Bones that are not articulated: the CMU hip-joint bones (pelvis to hip, rigid in
# mocap) and the finger bones (hands are held fixed, as in the paper's SMPL setup).
FIXED = {"LHipJoint", "RHipJoint", "LThumb", "LeftFingerBase", "LeftHandFinger1",
         "RThumb", "RightFingerBase", "RightHandFinger1"}


def rodrigues(r):
    r = np.asarray(r, dtype=np.float64)
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def log_rot(R):
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    th = np.arccos(c)
    if th < 1e-9:
        return np.zeros(3)
    if np.pi - th < 1e-6:
        w, V = np.linalg.eigh((R + R.T) / 2)
        return V[:, -1] * th
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v * th / (2 * np.sin(th))


def euler_xyz(e):
    x, y, z = e
    Rx = rodrigues([x, 0, 0])
    Ry = rodrigues([0, y, 0])
    Rz = rodrigues([0, 0, z])
    return Rz @ Ry @ Rx  # Blender 'XYZ': X applied first


def sample_phenotypes(rng, n):
    # Beta(2, 2) on a sub-range: the extremes of MakeHuman's sliders are caricatures
    # (2.4 m tall, 1.1 m tall), not the adults who wear trackers.
    def beta(lo, hi):
        return lo + (hi - lo) * rng.beta(2.0, 2.0, n)

    return {
        "gender": rng.uniform(0.0, 1.0, n),
        "age": rng.uniform(0.5, 0.9, n),  # anny: 0.5 ~ 18 years, 0.9 ~ 70 years
        "muscle": beta(0.1, 0.9),
        "weight": beta(0.1, 0.9),
        "height": beta(0.2, 0.8),
        "proportions": beta(0.0, 1.0),
    }


def rest_states(model, phen):
    kwargs = {k: torch.as_tensor(v, dtype=torch.float64) for k, v in phen.items()}
    _, p, l, f = model.get_tensor_inputs(None, kwargs, None, None)
    coeffs = model._get_phenotype_blendshape_coefficients(p, l, f)
    rest = model.get_rest_model(coeffs)
    return (rest["rest_vertices"].numpy(), rest["rest_bone_heads"].numpy(),
            rest["rest_bone_tails"].numpy())


def mirror_name(name):
    """The bone on the other side: LeftArm <-> RightArm, LHipJoint <-> RHipJoint."""
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(a):
            return b + name[len(a):]
    if len(name) > 1 and name[0] in "LR" and name[1].isupper():
        return {"L": "R", "R": "L"}[name[0]] + name[1:]
    return name


def symmetric_weights(W, verts, base, names):
    """Skin weights made mirror-symmetric: each vertex's weights averaged with its
    mirror vertex's, bones swapped left for right.

    The cmu_mb rig's weights are not: 451 vertices differ from their mirror by more
    than 0.02 (up to 0.26), mostly on the shins and feet, so the left shin sensor
    (vertex 11353, 3.3% LeftFoot; its edge vertex 11372, 7.2%) followed the foot
    and the right one did not. The mirror of a vertex is MakeHuman's (its
    hm08.mirror table, which tools/place_open_sensors.py mirrors the sensors by);
    the mesh is symmetric under it (every vertex within 0.02 mm of its mirror's
    mirror image, asserted), so the averaged weights stay on the bones that move
    that region.
    """
    table = os.path.join(os.path.dirname(anny.__file__), "data/mpfb2/mesh_metadata/hm08.mirror")
    mirror = {}
    for line in open(table):
        a, b, _ = line.split()
        mirror[int(a)] = int(b)
    local = {int(b): i for i, b in enumerate(base)}
    partner = np.array([local[mirror[int(b)]] for b in base])
    mirrored = verts * np.array([-1.0, 1.0, 1.0])  # empose frame: the body's left is +X
    gap = np.linalg.norm(verts[partner] - mirrored, axis=1).max()
    assert gap < 1e-4, f"the mesh is not mirror-symmetric: a vertex is {gap * 1000:.3f} mm from its mirror"
    assert np.all(partner[partner] == np.arange(len(verts))), "the mirror map is not an involution"
    swap = [names.index(mirror_name(n)) for n in names]
    Wm = W[partner][:, swap]
    before = np.abs(W - Wm).max(1)
    S = 0.5 * (W + Wm)
    print(f"skin weights made symmetric: {(before > 0.02).sum()} vertices differed from their mirror by "
          f"more than 0.02 (largest {before.max():.3f}); every vertex within {gap * 1000:.3f} mm of its mirror")
    return S / S.sum(1, keepdims=True)


def symmetric_skeleton(X, nv, names):
    """Bone heads (the joints) and tails made mirror-symmetric in every sampled body.

    X holds (vertices, heads, tails) per sample in the empose frame. Each head and
    tail is averaged with the mirror image of its mirror bone's, so a bone on the
    midline lands on it. At the mean shape the rig's are symmetric within 0.1 mm
    but for the upper neck joint (Neck1), 0.87 mm left of the midline (up to 4.8 mm
    in the sampled bodies), which turned the head about a point that far off
    centre. Done before the PCA, so the shape directions of the joints are
    symmetric too.
    """
    nj = len(names)
    swap = [names.index(mirror_name(n)) for n in names]
    flip = np.array([-1.0, 1.0, 1.0])
    X = X.copy()
    for block in (slice(nv, nv + nj), slice(nv + nj, nv + 2 * nj)):
        B = X[:, block]
        S = 0.5 * (B + B[:, swap] * flip)
        moved = np.linalg.norm(S - B, axis=-1).max(0)
        worst = int(np.argmax(moved))
        kind = "joint" if block.start == nv else "bone tail"
        print(f"skeleton made symmetric: largest {kind} move {moved[worst] * 1000:.2f} mm ({names[worst]}); "
              f"{(moved > 1e-4).sum()} moved by more than 0.1 mm")
        X[:, block] = S
    return X


def savez_atomic(path, **arrays):
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
    os.close(fd)
    np.savez_compressed(tmp, **arrays)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--golden", required=True)
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    t0 = time.time()
    model = anny.Anny(rig="cmu_mb", pose_parameterization="local-ref", skinning_method="lbs")
    print(f"anny loaded in {time.time() - t0:.0f} s")
    names = list(model.bone_labels)
    parents = [int(p) for p in model.bone_parents]
    base_idx = model.base_mesh_vertex_indices.numpy()
    keep = np.nonzero(base_idx < BODY_VERTICES)[0]
    # anny already drops the 32 body vertices no face uses, so 13,348 remain.
    assert np.all(np.diff(base_idx) > 0)
    faces_all = model.get_triangular_faces().numpy()
    remap = -np.ones(len(base_idx), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    body_faces = faces_all[np.all(remap[faces_all] >= 0, axis=1)]
    faces = remap[body_faces].astype(np.int32)

    # Shape space: PCA over sampled adult phenotypes of (vertices, joints, tails).
    phen = sample_phenotypes(rng, args.samples)
    chunks = []
    for s in range(0, args.samples, 500):
        part = {k: v[s:s + 500] for k, v in phen.items()}
        V, H, T = rest_states(model, part)
        chunks.append(np.concatenate([V[:, keep], H, T], axis=1))
    X = np.concatenate(chunks, 0)  # (N, P, 3), anny frame
    X = X @ C.T  # to empose frame
    X = symmetric_skeleton(X, len(keep), names)
    n, P, _ = X.shape
    mean = X.mean(0)
    D = (X - mean).reshape(n, -1)
    U, S, Vt = np.linalg.svd(D, full_matrices=False)
    std = S / np.sqrt(n - 1)
    var = std ** 2
    explained = var[:SHAPE_DIMS].sum() / var.sum()
    dirs = (Vt[:SHAPE_DIMS] * std[:SHAPE_DIMS, None]).reshape(SHAPE_DIMS, P, 3)
    coeffs = U[:, :SHAPE_DIMS] * np.sqrt(n - 1)
    recon = mean + np.einsum("nk,kpd->npd", coeffs, dirs)
    recon_err = np.linalg.norm(recon - X, axis=-1)
    nv, nj = len(keep), len(names)
    heights = X[:, :nv, 1].max(1) - X[:, :nv, 1].min(1)
    print(f"PCA: 10 components explain {explained * 100:.3f}% of shape variance; "
          f"vertex reconstruction error mean {recon_err[:, :nv].mean() * 1000:.2f} mm, "
          f"max {recon_err[:, :nv].max() * 1000:.2f} mm; heights 1-99% {np.percentile(heights, 1):.2f}-{np.percentile(heights, 99):.2f} m, "
          f"min {heights.min():.2f}, max {heights.max():.2f}")

    v_template = mean[:nv]
    shapedirs = np.transpose(dirs[:, :nv], (1, 2, 0))  # (V, 3, B), SMPL layout
    j_template = mean[nv:nv + nj]
    j_shapedirs = np.transpose(dirs[:, nv:nv + nj], (1, 2, 0))
    tails_template = mean[nv + nj:]
    tails_dirs = dirs[:, nv + nj:]

    W = model.dense_vertex_bone_weights.numpy()[keep]
    W = W / W.sum(1, keepdims=True)
    W = symmetric_weights(W, v_template, base_idx[keep], names)

    # T-pose from the MakeHuman pose file: Blender Euler XYZ deltas in each bone's
    # rest frame, converted to empose's local rotations (parent-aligned, world axes).
    rest0 = model.get_rest_model(
        model._get_phenotype_blendshape_coefficients(*model.get_tensor_inputs(None, None, None, None)[1:]))
    U_rest = rest0["rest_bone_poses"][0, :, :3, :3].numpy()
    tpose_file = os.path.join(os.path.dirname(anny.__file__), "data/mpfb2/poses/cmu_mb_fk/t-pose.json")
    tpose_json = json.load(open(tpose_file))["bone_rotations"]
    tpose = np.zeros((nj, 3))
    for j, name in enumerate(names):
        if name in tpose_json:
            D_local = euler_xyz(tpose_json[name])
            tpose[j] = log_rot(C @ U_rest[j] @ D_local @ U_rest[j].T @ C.T)

    f32 = np.float32
    kintree = np.array([[p if p >= 0 else -1 for p in parents], list(range(nj))], dtype=np.int64)
    # SMPL files store the root's parent as 2**32-1; we store -1 and accept both.
    out = dict(
        v_template=v_template.astype(f32),
        shapedirs=shapedirs.astype(f32),
        weights=W.astype(f32),
        kintree_table=kintree,
        f=faces,
        joint_names=np.array(names),
        base_vertex_index=base_idx[keep].astype(np.int32),
        J_template=j_template.astype(f32),
        J_shapedirs=j_shapedirs.astype(f32),
        articulated=np.array([name not in FIXED for name in names]),
        tpose=tpose.astype(f32),
        up_axis=np.array("y"),
        units=np.array("m"),
        model_id=np.array("empose-open-cmu_mb"),
        rest_pose=np.array("A"),
        shape_explained_variance=np.array(explained, dtype=np.float64),
        provenance=np.array(
            "Exported by tools/export_open_body.py from the CC0 MakeHuman (mpfb2) assets "
            "shipped in the PyPI package anny 0.6.2, rig cmu_mb."),
    )
    savez_atomic(args.out, **out)
    print(f"wrote {args.out} ({os.path.getsize(args.out) / 1e6:.2f} MB): "
          f"{nv} vertices, {len(faces)} faces, {nj} joints")

    # ---- golden values by anny's own FK and skinning, on the exported float32 data ----
    d = np.load(args.out)
    vt = d["v_template"].astype(np.float64) @ C  # back to anny frame (C orthogonal)
    sd = np.einsum("vdb->bvd", d["shapedirs"].astype(np.float64)) @ C
    jt = d["J_template"].astype(np.float64) @ C
    jd = np.einsum("jdb->bjd", d["J_shapedirs"].astype(np.float64)) @ C
    tt = tails_template @ C
    td = tails_dirs @ C
    dt = torch.float64
    model.template_vertices = torch.as_tensor(vt, dtype=dt)
    model.blendshapes = torch.as_tensor(sd, dtype=dt)
    model.template_bone_heads = torch.as_tensor(jt, dtype=dt)
    model.bone_heads_blendshapes = torch.as_tensor(jd, dtype=dt)
    model.template_bone_tails = torch.as_tensor(tt, dtype=dt)
    model.bone_tails_blendshapes = torch.as_tensor(td, dtype=dt)
    model.dense_vertex_bone_weights = torch.as_tensor(d["weights"].astype(np.float64), dtype=dt)

    cases = 6
    art = d["articulated"]
    betas = rng.normal(0, 1.0, (cases, SHAPE_DIMS))
    betas[0] = 0.0
    poses = rng.normal(0, 0.4, (cases, nj, 3)) * art[None, :, None]
    poses[0] = 0.0
    poses[1] = d["tpose"]
    # near-pi and near-zero joint angles
    poses[2, names.index("LeftForeArm")] = np.array([0.0, 0.0, 1.0]) * (np.pi - 1e-3)
    poses[3, names.index("Neck")] = np.array([1e-7, 0.0, 0.0])
    trans = rng.normal(0, 0.5, (cases, 3))
    verts, joints = [], []
    for i in range(cases):
        delta = np.tile(np.eye(4), (nj, 1, 1))
        for j in range(nj):
            delta[j, :3, :3] = C.T @ rodrigues(poses[i, j]) @ C
        # local-ref, root identity: the root's delta is its world pose (head = J_0 + trans)
        delta[0, :3, 3] = (jt[0] + np.einsum("b,bd->d", betas[i], jd[:, 0])) + C.T @ trans[i]
        outp = rigged_model.RiggedModelWithLinearBlendShapes.forward(
            model, torch.as_tensor(delta[None], dtype=dt), torch.as_tensor(betas[i][None], dtype=dt))
        verts.append(outp["vertices"][0].numpy() @ C.T)
        joints.append(outp["bone_poses"][0, :, :3, 3].numpy() @ C.T)
    savez_atomic(args.golden, betas=betas, poses=poses, trans=trans,
                 vertices=np.array(verts, dtype=np.float32), joints=np.array(joints))
    print(f"wrote {args.golden}: {cases} cases evaluated by anny's forward kinematics")

    # T-pose check: upper arms horizontal.
    tp = joints[1]
    for side in ("Left", "Right"):
        a = tp[names.index(side + "Arm")]
        b = tp[names.index(side + "ForeArm")]
        u = (b - a) / np.linalg.norm(b - a)
        print(f"t-pose {side} upper arm direction {np.round(u, 3)}")


if __name__ == "__main__":
    main()
