"""Observations of the issue-12 meshes rendered by an independent renderer,
PyBullet's CPU TinyRenderer (pip install pybullet numpy pillow; pinned in
golden/requirements.txt). Writes, per case, `<case>.png` (RGB), `<case>_mask.png`
(the segmentation mask, 255 = object) and `cases.json` (mesh, TCO, K, size).

Projection: the released code's OpenGL matrix from K (near 0.01, far 10) and
the view matrix diag(1, -1, -1) TCO. With it TinyRenderer samples pixel
(r, c) at (c, r + 1) (docs/spec.md 4.4 "Cross-check"), so our renderer with
`--offset 0,1` reproduces the mask. Run from the repository root:
  python golden/robust/render_pybullet.py
"""
import json
import os

import numpy as np
import pybullet as pb
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
W, H = 400, 300
NEAR, FAR = 0.01, 10.0

CASES = [
    # name, mesh (repository path), axis, angle (rad), t, focal
    ("chair", "golden/meshes/toy_chair/chair.obj", [0.3, 1.0, 0.2], 0.7, [0.02, -0.01, 1.6], 520.0),
    ("snowman", "golden/meshes/snowman/snowman.obj", [0.1, 1.0, 0.0], -0.5, [-0.03, 0.02, 1.4], 560.0),
    ("crate", "golden/meshes/quad_crate/crate.obj", [1.0, 0.6, 0.3], 0.9, [0.01, 0.03, 1.5], 500.0),
    ("dice", "golden/meshes/dice/dice.obj", [0.5, 0.5, 1.0], 1.1, [0.0, 0.0, 0.9], 480.0),
    ("lamp", "golden/meshes/thin_lamp/lamp.obj", [1.0, 0.2, 0.0], 0.35, [0.02, 0.0, 1.3], 540.0),
    ("torus", "golden/meshes/missing_mtl/torus.obj", [1.0, 0.0, 0.3], 1.0, [-0.02, 0.01, 1.2], 500.0),
]


def rotation(axis, angle):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def proj_from_k(fx, fy, cx, cy):
    # column-major OpenGL projection of the released renderer
    p = np.zeros((4, 4))
    p[0, 0] = 2 * fx / W
    p[1, 1] = 2 * fy / H
    p[0, 2] = 1 - 2 * cx / W
    p[1, 2] = 2 * cy / H - 1
    p[2, 2] = -(FAR + NEAR) / (FAR - NEAR)
    p[2, 3] = -2 * FAR * NEAR / (FAR - NEAR)
    p[3, 2] = -1
    return p.T.flatten().tolist()


def main():
    pb.connect(pb.DIRECT)
    out = []
    for name, mesh, axis, angle, t, f in CASES:
        pb.resetSimulation()
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=os.path.join(ROOT, mesh))
        body = pb.createMultiBody(baseVisualShapeIndex=vis)
        R = rotation(axis, angle)
        # float32-exact values (what the CLI parses and the f32 loop uses)
        R = R.astype(np.float32).astype(float)
        t = np.asarray(t, np.float32).astype(float)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        view = np.diag([1.0, -1.0, -1.0, 1.0]) @ T
        cx, cy = W / 2, H / 2
        _, _, rgba, _, seg = pb.getCameraImage(
            W, H, viewMatrix=view.T.flatten().tolist(),
            projectionMatrix=proj_from_k(f, f, cx, cy),
            renderer=pb.ER_TINY_RENDERER, shadow=0)
        rgb = np.reshape(np.asarray(rgba, np.uint8), (H, W, 4))[..., :3]
        mask = (np.reshape(np.asarray(seg), (H, W)) == body).astype(np.uint8) * 255
        Image.fromarray(rgb, "RGB").save(os.path.join(HERE, f"{name}.png"), optimize=True)
        Image.fromarray(mask, "L").save(os.path.join(HERE, f"{name}_mask.png"), optimize=True)
        ys, xs = np.nonzero(mask)
        out.append({
            "case": name, "mesh": mesh, "size_hw": [H, W],
            "TCO": R.flatten().tolist() + t.tolist(),
            "K": [f, f, cx, cy],
            "mask_box": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
            "mask_pixels": int(len(xs)),
        })
    with open(os.path.join(HERE, "cases.json"), "w") as fh:
        json.dump({"generator": "golden/robust/render_pybullet.py",
                   "pybullet": pb.getAPIVersion(), "cases": out}, fh, indent=1)
        fh.write("\n")


if __name__ == "__main__":
    main()
