#!/usr/bin/env python3
"""Render OBJ files written by `empose body export` to a PNG (tool-time check).

    python tools/render_obj.py OUT.png A.obj [B.obj ...] [--views front,side]

Flat-shaded painter's-algorithm rendering with matplotlib; sensor boxes (objects
named sensor_*) are drawn in red. Y is up, +Z faces the viewer in the front view.
"""
import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PolyCollection


def read_obj(path):
    verts, faces, obj_of_face, names = [], [], [], []
    for line in open(path):
        t = line.split()
        if not t:
            continue
        if t[0] == "o":
            names.append(" ".join(t[1:]))
        elif t[0] == "v":
            verts.append([float(x) for x in t[1:4]])
        elif t[0] == "f":
            faces.append([int(x.split("/")[0]) - 1 for x in t[1:4]])
            obj_of_face.append(names[-1] if names else "")
    return np.array(verts), np.array(faces), obj_of_face


def draw(ax, V, F, objs, view):
    if view == "side":
        R = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=float)  # look from +X
    else:
        R = np.eye(3)
    P = V @ R.T
    tri = P[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    light = np.array([0.3, 0.5, 0.8])
    light /= np.linalg.norm(light)
    shade = np.clip(n @ light, 0, 1) * 0.7 + 0.3
    sensor = np.array([o.startswith("sensor") for o in objs])
    visible = (n[:, 2] > 0) | sensor
    order = np.argsort(tri[:, :, 2].mean(1))
    order = order[visible[order]]
    colors = np.where(sensor[order, None], np.array([[1.0, 0.1, 0.1]]) * shade[order, None],
                      np.array([[0.85, 0.75, 0.65]]) * shade[order, None])
    ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=colors, edgecolors="none"))
    ax.set_xlim(P[:, 0].min() - 0.1, P[:, 0].max() + 0.1)
    ax.set_ylim(P[:, 1].min() - 0.1, P[:, 1].max() + 0.1)
    ax.set_aspect("equal")
    ax.axis("off")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("objs", nargs="+")
    ap.add_argument("--views", default="front,side")
    args = ap.parse_args()
    views = args.views.split(",")
    fig, axes = plt.subplots(len(views), len(args.objs), figsize=(3.2 * len(args.objs), 4.2 * len(views)), squeeze=False)
    for c, path in enumerate(args.objs):
        V, F, objs = read_obj(path)
        for r, view in enumerate(views):
            draw(axes[r][c], V, F, objs, view)
            axes[r][c].set_title(f"{path.split('/')[-1]} ({view})", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
