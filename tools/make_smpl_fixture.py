#!/usr/bin/env python3
"""Write a tiny random SMPL-layout model and its posed outputs, computed by an
independent NumPy transcription of smplx's `lbs()` (body_models.py / lbs.py):
v_shaped = v_template + shapedirs . betas; J = J_regressor v_shaped;
v_posed = v_shaped + posedirs . (R[1:] - I); rigid chain; LBS.

    python tools/make_smpl_fixture.py --out crates/empose-body/tests/data/smpl_tiny.npz
"""
import argparse
import os
import tempfile

import numpy as np


def rodrigues(r):
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def lbs(m, betas, pose, trans):
    nj = m["kintree_table"].shape[1]
    parents = m["kintree_table"][0]
    v_shaped = m["v_template"] + np.einsum("vdb,b->vd", m["shapedirs"], betas)
    J = m["J_regressor"] @ v_shaped
    R = np.stack([rodrigues(p) for p in pose])
    feat = (R[1:] - np.eye(3)).reshape(-1)
    v_posed = v_shaped + np.einsum("vdp,p->vd", m["posedirs"], feat)
    G = np.zeros((nj, 4, 4))
    for j in range(nj):
        T = np.eye(4)
        T[:3, :3] = R[j]
        T[:3, 3] = J[j] - (J[parents[j]] if j > 0 else 0)
        G[j] = T if j == 0 else G[parents[j]] @ T
    joints = G[:, :3, 3] + trans
    A = G.copy()
    A[:, :3, 3] -= np.einsum("jab,jb->ja", G[:, :3, :3], J)
    T = np.einsum("vj,jab->vab", m["weights"], A)
    v = np.einsum("vab,vb->va", T[:, :3, :3], v_posed) + T[:, :3, 3] + trans
    return v, joints


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    rng = np.random.default_rng(11)
    nv, nj, nb = 40, 5, 4
    parents = np.array([2**32 - 1, 0, 1, 0, 3], dtype=np.uint32)  # SMPL's root marker
    w = rng.uniform(0, 1, (nv, nj)) ** 4
    w /= w.sum(1, keepdims=True)
    jr = rng.uniform(0, 1, (nj, nv)) * (rng.uniform(0, 1, (nj, nv)) < 0.2)
    jr /= jr.sum(1, keepdims=True)
    m = dict(
        v_template=rng.normal(0, 0.3, (nv, 3)),
        shapedirs=rng.normal(0, 0.02, (nv, 3, nb)),
        posedirs=rng.normal(0, 0.01, (nv, 3, 9 * (nj - 1))),
        J_regressor=jr,
        weights=w,
        kintree_table=np.stack([parents, np.arange(nj, dtype=np.uint32)]),
        f=rng.integers(0, nv, (30, 3)).astype(np.uint32),
    )
    cases = 4
    betas = rng.normal(0, 1, (cases, nb))
    poses = rng.normal(0, 0.6, (cases, nj, 3))
    trans = rng.normal(0, 0.3, (cases, 3))
    out = [lbs({k: v.astype(np.float64) if v.dtype.kind == "f" else v for k, v in m.items()}
               | {"kintree_table": np.where(m["kintree_table"] == 2**32 - 1, 0, m["kintree_table"]).astype(np.int64)},
               betas[i], poses[i], trans[i]) for i in range(cases)]
    d = os.path.dirname(os.path.abspath(args.out))
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
    os.close(fd)
    np.savez(tmp, **m, golden_betas=betas, golden_poses=poses, golden_trans=trans,
             golden_vertices=np.stack([o[0] for o in out]), golden_joints=np.stack([o[1] for o in out]))
    os.chmod(tmp, 0o644)
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
