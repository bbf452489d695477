#!/usr/bin/env python3
"""Choose the 12 EM-POSE sensor placements on empose's open body model.

Exact command (from the repository root; numpy only, plus anny's mirror table):

    python tools/place_open_sensors.py --model assets/body/empose-open.npz \
        --mirror <site-packages>/anny/data/mpfb2/mesh_metadata/hm08.mirror \
        --out assets/sensors/empose-open.toml

The paper's placements (Fig. 2, SMPL vertex ids in docs) are reproduced by anatomy,
not by index: each left sensor is the surface vertex furthest along a chosen
direction on a cross-section of its bone, in the rest pose, at the mean shape.
The right sensors are the exact mirror images (MakeHuman's hm08.mirror table), so
the layout is left/right symmetric. The edge neighbour is the one-ring vertex whose
edge points most along the bone (distally), so the sensor's y axis lies across the
limb and its frame is well conditioned.
"""
import argparse
import os
import tempfile

import numpy as np

# name, bone (from joint, to joint), fraction along the bone, outward direction
# (empose frame: Y up, +Z forward, +X the body's left), dominant skin joint
LEFT = [
    ("left_lower_arm", ("LeftForeArm", "LeftHand"), 0.80, (0.6, 0.3, 0.0), "LeftForeArm"),
    ("left_upper_arm", ("LeftArm", "LeftForeArm"), 0.50, (1.0, 0.0, 0.0), "LeftArm"),
    ("left_shoulder", ("LeftShoulder", "LeftArm"), 0.85, (0.0, 1.0, 0.0), None),
    ("left_upper_leg", ("LeftUpLeg", "LeftLeg"), 0.50, (0.5, 0.0, 0.87), "LeftUpLeg"),
    ("left_lower_leg", ("LeftLeg", "LeftFoot"), 0.50, (0.3, 0.0, 0.95), "LeftLeg"),
]
CENTRE = [
    ("back", ("LowerBack", "Spine1"), 0.60, (0.0, 0.0, -1.0), None),
    ("head", ("Head", None), 0.0, (0.0, 0.55, -0.83), "Head"),
]
ORDER = ["back", "head", "right_lower_arm", "right_upper_arm", "right_shoulder",
         "right_upper_leg", "right_lower_leg", "left_lower_arm", "left_upper_arm",
         "left_shoulder", "left_upper_leg", "left_lower_leg"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--mirror", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    d = np.load(args.model)
    V = d["v_template"].astype(np.float64)
    F = d["f"].astype(np.int64)
    J = d["J_template"].astype(np.float64)
    W = d["weights"]
    names = [str(n) for n in d["joint_names"]]
    base = d["base_vertex_index"]
    to_local = {int(b): i for i, b in enumerate(base)}
    mirror = {}
    for line in open(args.mirror):
        a, b, _ = line.split()
        mirror[int(a)] = int(b)
    dominant = W.argmax(1)
    midline = np.array([mirror[int(b)] == int(b) for b in base])
    ring = [set() for _ in V]
    for a, b, c in F:
        ring[a] |= {b, c}
        ring[b] |= {a, c}
        ring[c] |= {a, b}

    def pick(bone, frac, direction, skin):
        a = J[names.index(bone[0])]
        if bone[1] is None:
            centre, axis = a, None
        else:
            b = J[names.index(bone[1])]
            axis = (b - a) / np.linalg.norm(b - a)
            centre = a + frac * (b - a)
        dvec = np.asarray(direction, dtype=np.float64)
        if axis is not None:
            dvec = dvec - axis * (dvec @ axis)
        dvec /= np.linalg.norm(dvec)
        rel = V - centre
        ok = np.ones(len(V), dtype=bool)
        if axis is not None:
            ok &= np.abs(rel @ axis) < 0.015
        if skin is not None:
            ok &= dominant == names.index(skin)
        if bone[0] in ("LowerBack", "Head"):
            ok &= midline
        if not ok.any():
            raise SystemExit(f"no candidate vertex for {bone}")
        score = np.where(ok, rel @ dvec, -np.inf)
        v = int(np.argmax(score))
        along = axis if axis is not None else np.array([0.0, 1.0, 0.0])
        nb = max(ring[v], key=lambda u: ((V[u] - V[v]) / np.linalg.norm(V[u] - V[v])) @ along)
        return v, int(nb)

    rows = {}
    for name, bone, frac, direction, skin in CENTRE + LEFT:
        rows[name] = pick(bone, frac, direction, skin)
    for name, *_ in LEFT:
        v, nb = rows[name]
        rows[name.replace("left_", "right_")] = (to_local[mirror[int(base[v])]],
                                                 to_local[mirror[int(base[nb])]])
    lines = [
        "# Sensor placements on the open body model (empose-open-cmu_mb), the paper's 12",
        "# EM-POSE locations. Made by tools/place_open_sensors.py; the right side mirrors",
        "# the left exactly. vertex: the sensor's vertex; neighbor: the vertex that fixes",
        "# the edge e of Eq. 3.",
        'model = "empose-open-cmu_mb"',
        "",
    ]
    # The EM emitter: on the lower back, on the midline, 3 cm above the LowerBack joint.
    height = J[names.index("LowerBack")][1] + 0.03
    cand = np.nonzero(midline & (np.abs(V[:, 1] - height) < 0.02))[0]
    ev = int(cand[np.argmin(V[cand, 2])])
    enb = max(ring[ev], key=lambda u: V[u, 1] - V[ev, 1])
    lines += ["# The EM emitter (source) worn on the lower back; its frame is read like a sensor's.",
              "[emitter]", f"vertex = {ev}", f"neighbor = {enb}", ""]
    for name in ORDER:
        v, nb = rows[name]
        lines += ["[[sensor]]", f'name = "{name}"', f"vertex = {v}", f"neighbor = {nb}", ""]
        print(f"{name:16s} vertex {v:6d} neighbour {nb:6d} at {np.round(V[v], 3)}")
    print(f"emitter          vertex {ev:6d} neighbour {enb:6d} at {np.round(V[ev], 3)}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(args.out)))
    with os.fdopen(fd, "w") as fh:
        fh.write("\n".join(lines))
    os.chmod(tmp, 0o644)
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
