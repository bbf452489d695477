#!/usr/bin/env python3
"""A clip with the arms of another (what `train --arm-swap` pairs), for `empose render`.

    python3 scripts/arm-swap-sheet.py BODY.npz ARMS.npz OUT.npz [--offset-s S]
    empose render --motion OUT.npz --out sheet.png --size 160x240

BODY gives every joint but both collars and all below them, which come from
ARMS, S seconds in, at BODY's frame times (nearest frame; training interpolates).
Both clips must be on one skeleton (an `empose motion import` of the open model).
A clip file holds no hierarchy, so the arm joints are named here: on the open
model they are the 14 that `empose_synth::arm_joints` finds as the collars'
subtrees (checked against assets/motion/demo-walk.npz's 31 joints).
"""
import argparse

import numpy as np

p = argparse.ArgumentParser()
p.add_argument("body"), p.add_argument("arms"), p.add_argument("out")
p.add_argument("--offset-s", type=float, default=2.0)
a = p.parse_args()
body, arms = np.load(a.body), np.load(a.arms)
names = [str(n) for n in body["joint_names"]]
if names != [str(n) for n in arms["joint_names"]]:
    raise SystemExit(f"{a.arms}: joints differ from {a.body}'s")
arm = [i for i, n in enumerate(names)
       if n.startswith(("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LThumb", "LeftFinger",
                        "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RThumb", "RightFinger"))]
frames = body["poses"].shape[0]
t = a.offset_s + np.arange(frames) / float(body["fps"])
idx = np.minimum(np.rint(t * float(arms["fps"])).astype(int), arms["poses"].shape[0] - 1)
poses = body["poses"].copy()
poses[:, arm] = arms["poses"][idx][:, arm]
out = {k: body[k] for k in body.files}
out["poses"], out["source"] = poses, np.array(f"{a.body} with the arms of {a.arms} from {a.offset_s} s")
np.savez(a.out, **out)
print(f"wrote {a.out}: {frames} frames, {len(arm)} arm joints from {a.arms}")
