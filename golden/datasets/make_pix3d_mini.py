"""A tiny Pix3D-layout dataset with images and masks: golden/datasets/pix3d_mini.

Images and masks are rendered by an independent renderer, PyBullet's CPU
TinyRenderer, from committed meshes (golden/meshes/), copied into the Pix3D
layout the reader expects (src/eval/datasets/pix3d.rs):

  pix3d.json                      the annotations (Pix3D keys)
  img/<class>/<NNNN>.png          RGB renders
  mask/<class>/<NNNN>.png         0/255 segmentation masks (PyBullet's)
  model/<class>/<name>/model.obj  the mesh (with its MTL files and textures,
                                  at the same relative paths)

Pinned versions (golden/requirements.txt): pybullet==3.2.7, numpy==2.4.6,
pillow==13.0.0. Run from the repository root:

  /work/scratch/venv_robust/bin/python golden/datasets/make_pix3d_mini.py

Conventions (the released Pix3DDataset): `focal_length` is in mm on a 32 mm
sensor width, f = focal_length * W / 32 px; the principal point is the image
centre (W/2, H/2); TCO = [Rz(pi) rot_mat | Rz(pi) trans_mat]. So for a wanted
TCO (R, t) the file holds rot_mat = Rz(pi) R and trans_mat = Rz(pi) t, and
focal_length = f * 32 / W. `bbox` is the mask's [x1, y1, x2 + 1, y2 + 1].

Projection: as golden/robust/render_pybullet.py, the released code's OpenGL
matrix from K (near 0.01, far 10) and the view matrix diag(1, -1, -1) TCO;
TinyRenderer then samples pixel (r, c) at (c, r + 1), so our renderer with
`--offset 0,1` reproduces the mask (tests/it/pix3d_mini.rs checks it).
One image (chair/0002) is 480x360, not Pix3D's full 640x640, so eval's
preprocessing (SPEC 6) is exercised.
"""
import json
import os
import shutil

import numpy as np
import pybullet as pb
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
OUT = os.path.join(HERE, "pix3d_mini")
NEAR, FAR = 0.01, 10.0

# The meshes: class, name, source folder, OBJ file, the other files it uses
# (relative to the source folder; copied at the same relative paths).
MESHES = {
    "toy_chair": ("chair", "golden/meshes/toy_chair", "chair.obj", ["chair.mtl", "chair_wood.png"]),
    "quad_crate": ("table", "golden/meshes/quad_crate", "crate.obj",
                   ["materials/crate.mtl", "textures/crate.png"]),
    "snowman": ("sofa", "golden/meshes/snowman", "snowman.obj", ["snowman.mtl"]),
    "dice": ("bed", "golden/meshes/dice", "dice.obj", ["dice.mtl"]),
}

IMAGES = [
    # image, mesh, (W, H), axis, angle (rad), t, focal (px)
    ("chair/0001", "toy_chair", (640, 640), [0.3, 1.0, 0.2], 0.7, [0.03, -0.02, 1.9], 1000.0),
    ("chair/0002", "toy_chair", (480, 360), [0.1, 1.0, -0.2], -1.1, [-0.02, 0.01, 2.2], 700.0),
    ("table/0001", "quad_crate", (640, 640), [1.0, 0.6, 0.3], 0.9, [0.02, 0.03, 1.6], 900.0),
    ("sofa/0001", "snowman", (640, 640), [0.1, 1.0, 0.0], -0.5, [-0.03, 0.02, 1.7], 950.0),
    ("bed/0001", "dice", (640, 640), [0.5, 0.5, 1.0], 1.1, [0.01, -0.01, 1.2], 850.0),
]


def rotation(axis, angle):
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def proj_from_k(fx, fy, cx, cy, w, h):
    # column-major OpenGL projection of the released renderer
    p = np.zeros((4, 4))
    p[0, 0] = 2 * fx / w
    p[1, 1] = 2 * fy / h
    p[0, 2] = 1 - 2 * cx / w
    p[1, 2] = 2 * cy / h - 1
    p[2, 2] = -(FAR + NEAR) / (FAR - NEAR)
    p[2, 3] = -2 * FAR * NEAR / (FAR - NEAR)
    p[3, 2] = -1
    return p.T.flatten().tolist()


def copy_mesh(name):
    cls, src, obj, extra = MESHES[name]
    dest = os.path.join(OUT, "model", cls, name)
    os.makedirs(dest, exist_ok=True)
    shutil.copyfile(os.path.join(ROOT, src, obj), os.path.join(dest, "model.obj"))
    for f in extra:
        os.makedirs(os.path.dirname(os.path.join(dest, f)), exist_ok=True)
        shutil.copyfile(os.path.join(ROOT, src, f), os.path.join(dest, f))
    return f"model/{cls}/{name}/model.obj"


def main():
    if os.path.isdir(OUT):
        shutil.rmtree(OUT)
    pb.connect(pb.DIRECT)
    rz = np.diag([-1.0, -1.0, 1.0])
    entries = []
    for img, mesh, (w, h), axis, angle, t, f in IMAGES:
        cls = MESHES[mesh][0]
        model = copy_mesh(mesh)
        pb.resetSimulation()
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=os.path.join(OUT, model))
        body = pb.createMultiBody(baseVisualShapeIndex=vis)
        R = rotation(axis, angle)
        t = np.asarray(t, float)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        view = np.diag([1.0, -1.0, -1.0, 1.0]) @ T
        cx, cy = w / 2, h / 2
        _, _, rgba, _, seg = pb.getCameraImage(
            w, h, viewMatrix=view.T.flatten().tolist(),
            projectionMatrix=proj_from_k(f, f, cx, cy, w, h),
            renderer=pb.ER_TINY_RENDERER, shadow=0)
        rgb = np.reshape(np.asarray(rgba, np.uint8), (h, w, 4))[..., :3]
        mask = (np.reshape(np.asarray(seg), (h, w)) == body).astype(np.uint8) * 255
        for sub, arr, mode in [("img", rgb, "RGB"), ("mask", mask, "L")]:
            p = os.path.join(OUT, sub, img + ".png")
            os.makedirs(os.path.dirname(p), exist_ok=True)
            Image.fromarray(arr, mode).save(p, optimize=True)
        ys, xs = np.nonzero(mask)
        assert xs.min() > 0 and ys.min() > 0 and xs.max() < w - 1 and ys.max() < h - 1, img
        entries.append({
            "img": f"img/{img}.png",
            "category": cls,
            "img_size": [w, h],
            "2d_keypoints": [],
            "mask": f"mask/{img}.png",
            "img_source": "pybullet-3.2.7-tinyrenderer",
            "model": model,
            "model_raw": model,
            "model_source": MESHES[mesh][1],
            "3d_keypoints": "",
            "voxel": "",
            "rot_mat": (rz @ R).tolist(),
            "trans_mat": (rz @ t).tolist(),
            "focal_length": f * 32.0 / w,
            "cam_position": [0.0, 0.0, 0.0],
            "inplane_rotation": 0.0,
            "truncated": False,
            "occluded": False,
            "slightly_occluded": False,
            "bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
            # Not Pix3D keys (the reader ignores them): what the test checks.
            "focalpose_TCO": R.flatten().tolist() + t.tolist(),
            "focalpose_K": [f, f, cx, cy],
            "focalpose_mask_pixels": int(len(xs)),
        })
    with open(os.path.join(OUT, "pix3d.json"), "w") as fh:
        json.dump(entries, fh, indent=1)
        fh.write("\n")


if __name__ == "__main__":
    main()
