"""Run the released FocalPose evaluation on the committed eval fixture.

Runs `focalpose/scripts/run_pose_evaluation.py:evaluate` of the released
code (github ponimatkin/focalpose, a local checkout given with
--release-repo; nothing of it is committed) once per class of
golden/eval/fixture, with the detector, the two pose networks, the DINO
feature extractor and the renderer stubbed: the stubs return the
predictions of golden/released/predictions.jsonl. Everything else is the
released code: its Pix3D reader, `PoseDataset` with
`CropResizeToAspectAugmentation` (640 x 640), the urdf conversion
(`scripts/pix3d_to_urdf.py`), `MeshDataBase.from_urdf_ds(...).batched()`
(trimesh 3.5.16), the label classifier (scikit-learn, on cached features the
harness writes), `TCO_init_from_boxes_zup_autodepth`, and the metric loop of
`evaluate` with its `transform_pts`, `project_points_robust`, `logm`,
`box_iou` and numpy aggregates.

Writes (deterministic, from the repository root):

- golden/eval/fixture/img/**.png, golden/eval/fixture/mask/**.png: the
  fixture's images (flat grey, at the annotation's `img_size`) and masks
  (the ellipse inscribed in the annotation box), inputs of both sides;
- golden/released/predictions.jsonl: the fixture's predictions moved into
  the released evaluation's frame by the released augmentation (K through
  `CropResizeToAspectAugmentation`, the box as the box of its mask after
  it), values rounded to float32 (what the released networks return);
- golden/released/expected.json: per image the released errors (`er`, `et`,
  `ert`, `ef`, `ep` of `results_dataframe.pkl`, the IoU `evaluate` feeds
  its `acc` list), the GT K and box in the released frame; per class the
  `log_dict` of `results.yaml`; the exact versions and the release commit.

Usage (pinned versions in golden/released/requirements.txt):

    git clone <mirror of ponimatkin/focalpose> /work/scratch/focalpose_release
    /work/scratch/venv_released/bin/python golden/released/generate.py \\
        --release-repo /work/scratch/focalpose_release

Shims (modules the metric path imports but does not use, and the
machine's lack of CUDA), all named in expected.json:

- `pinocchio` / `eigenpy` (conda-only): a numpy SE3 / quaternion enough for
  the identity symmetries `batched()` builds;
- `focalpose.rendering.bullet_batch_renderer` (pybullet): a renderer that
  is never called (the networks are stubbed);
- `torch.Tensor.cuda` and `TensorCollection.cuda`: identity (CPU);
- `pathlib.Path.iterdir`: sorted, so that the mesh database order is the
  sorted one the Rust side fixes (the release takes the file system's);
- `pandas.DataFrame.drop(index=i)` ignores a label that is not there: the
  Pix3D reader drops one entry per class at a fixed position (bed 217,
  ...), past the end of a fixture of 7 images (the Rust reader drops it
  only when the list is that long).
"""

import argparse
import hashlib
import importlib
import json
import os
import pathlib
import platform
import runpy
import shutil
import sys
import types
from pathlib import Path

import numpy as np
from PIL import Image

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
FIXTURE = ROOT / "golden" / "eval" / "fixture"
CLASSES = ["bed", "chair", "sofa"]


# ---------------------------------------------------------------- inputs


def make_images_and_masks(entries):
    """Flat grey images at img_size and ellipse masks in the annotation box."""
    for e in entries:
        w, h = e["img_size"]
        img = np.full((h, w, 3), 128, dtype=np.uint8)
        x1, y1, x2, y2 = e["bbox"]
        cx, cy, a, b = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 2, (y2 - y1) / 2
        r = np.arange(h)[:, None] + 0.5
        c = np.arange(w)[None, :] + 0.5
        inside = ((c - cx) / a) ** 2 + ((r - cy) / b) ** 2 <= 1.0
        mask = np.where(inside, 255, 0).astype(np.uint8)
        for rel, arr, mode in ((e["img"], img, "RGB"), (e["mask"], mask, "L")):
            p = FIXTURE / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(arr, mode).save(p, optimize=True)


# ---------------------------------------------------------------- shims


def install_shims():
    pin = types.ModuleType("pinocchio")

    class SE3:
        def __init__(self, R, t=None):
            R = np.asarray(R, dtype=np.float64)
            if t is None:
                self.homogeneous = R.copy()
            else:
                H = np.eye(4)
                H[:3, :3] = R
                H[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
                self.homogeneous = H
            self.rotation = self.homogeneous[:3, :3]
            self.translation = self.homogeneous[:3, 3:]

        def __mul__(self, other):
            return SE3(self.homogeneous @ other.homogeneous)

        def inverse(self):
            return SE3(np.linalg.inv(self.homogeneous))

    class Quaternion:
        def __init__(self, w, x, y, z):
            self.q = np.array([w, x, y, z], dtype=np.float64)

        def normalize(self):
            self.q = self.q / np.linalg.norm(self.q)

        def matrix(self):
            w, x, y, z = self.q
            return np.array([
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ])

    pin.SE3 = SE3
    pin.Quaternion = Quaternion
    sys.modules["pinocchio"] = pin
    eig = types.ModuleType("eigenpy")
    eig.switchToNumpyArray = lambda: None
    sys.modules["eigenpy"] = eig

    rend = types.ModuleType("focalpose.rendering.bullet_batch_renderer")

    class BulletBatchRenderer:
        def __init__(self, **kwargs):
            self.kwargs = kwargs

        def render(self, *a, **k):
            raise RuntimeError("stub renderer: the networks are stubbed")

    rend.BulletBatchRenderer = BulletBatchRenderer
    sys.modules["focalpose.rendering.bullet_batch_renderer"] = rend

    import torch

    torch.Tensor.cuda = lambda self, *a, **k: self

    orig_iterdir = pathlib.Path.iterdir
    pathlib.Path.iterdir = lambda self: iter(sorted(orig_iterdir(self)))

    import pandas as pd

    orig_drop = pd.DataFrame.drop

    def drop(self, *args, **kwargs):
        if "index" in kwargs and isinstance(kwargs["index"], int) and kwargs["index"] not in self.index:
            return self.copy()
        return orig_drop(self, *args, **kwargs)

    pd.DataFrame.drop = drop


SHIMS = [
    "pinocchio/eigenpy: numpy SE3 and quaternion (identity symmetries of batched())",
    "focalpose.rendering.bullet_batch_renderer: BulletBatchRenderer never called",
    "torch.Tensor.cuda, TensorCollection.cuda: identity on CPU",
    "pathlib.Path.iterdir: sorted (mesh database order)",
    "pandas.DataFrame.drop(index=i): a missing label is ignored (Pix3D drop position past the fixture)",
]

STUBS = [
    "load_detector_model: a detector returning the given boxes",
    "load_pose_model: coarse and refiner returning the given TCO and K",
    "vits.vit_base: a DINO model never called (features cached)",
    "FEATURES_DIR/*_features.npy: one-hot label features for the released classifier",
    "local_data/dino_vitbase8_pretrain.pth: an empty state dict; VOCdevkit/VOC2012: one 4x4 image",
]


# ---------------------------------------------------------------- release


def f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def release_frame_predictions(preds, entries, aug_cls, make_masks_from_det):
    """Each annotation-frame prediction moved into the released frame."""
    import torch

    by_img = {e["img"]: e for e in entries}
    out = {}
    for p in preds:
        e = by_img[p["id"]]
        w, h = e["img_size"]
        rgb = np.zeros((h, w, 3), dtype=np.uint8)
        box = np.clip(np.asarray(p["box"], dtype=np.float64), 0, None)
        mask = make_masks_from_det([box], h, w).squeeze(0).numpy()
        obs = dict(
            camera=dict(K=np.asarray(p["K"], dtype=np.float64), TWC=np.eye(4), resolution=(w, h)),
            objects=[dict(bbox=np.asarray(p["box"]), id_in_segm=1)],
        )
        _, _, obs = aug_cls(resize=(640, 640))(rgb, mask, obs)
        K = f32(obs["camera"]["K"])
        b = obs["objects"][0]["bbox"]
        b = f32(b.numpy() if isinstance(b, torch.Tensor) else b)
        T = f32(p["TCO"])
        out[p["id"]] = {"id": p["id"], "TCO": T.tolist(), "K": K.tolist(), "box": b.tolist()}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--release-repo", required=True, type=Path)
    args = ap.parse_args()
    repo = args.release_repo.resolve()

    entries = json.loads((FIXTURE / "pix3d.json").read_text())
    preds = [json.loads(l) for l in (FIXTURE / "predictions.jsonl").read_text().splitlines() if l.strip()]
    pred_ids = {p["id"] for p in preds}
    make_images_and_masks(entries)
    test_list = [e["img"][len("img"):] for e in entries if e["img"] in pred_ids]
    (HERE / "pix3d_test_list.txt").write_text("".join(t + "\n" for t in test_list))

    local = repo / "local_data"
    if local.exists():
        shutil.rmtree(local)
    local.mkdir()
    shutil.copytree(FIXTURE, local / "pix3d")
    shutil.copy(HERE / "pix3d_test_list.txt", local / "pix3d" / "pix3d_test_list.txt")
    os.environ.setdefault("CONDA_PREFIX", sys.prefix)
    sys.path.insert(0, str(repo))
    install_shims()

    import pandas as pd
    import torch
    import torchvision
    import scipy
    import sklearn
    import trimesh

    torch.save({}, local / "dino_vitbase8_pretrain.pth")
    # PoseDataset builds its VOC background augmentation (switched off) from
    # an image folder: one tiny image.
    voc = local / "VOCdevkit" / "VOC2012" / "JPEGImages"
    voc.mkdir(parents=True)
    Image.fromarray(np.zeros((4, 4, 3), dtype=np.uint8)).save(voc / "bg.png")
    import focalpose.config as fcfg

    assert fcfg.LOCAL_DATA_DIR.resolve() == local, fcfg.LOCAL_DATA_DIR
    runpy.run_module("focalpose.scripts.pix3d_to_urdf", run_name="__main__")

    from focalpose.utils.tensor_collection import TensorCollection

    TensorCollection.cuda = lambda self: self
    from focalpose.datasets.augmentations import CropResizeToAspectAugmentation
    from focalpose.datasets.utils import make_masks_from_det
    from focalpose.datasets.real_dataset import Pix3DDataset

    rpe = importlib.import_module("focalpose.scripts.run_pose_evaluation")

    rel_preds = release_frame_predictions(preds, entries, CropResizeToAspectAugmentation, make_masks_from_det)
    ordered = [rel_preds[e["img"]] for e in entries if e["img"] in rel_preds]
    (HERE / "predictions.jsonl").write_text("".join(json.dumps(p) + "\n" for p in ordered))

    # Stubs returning the given predictions, in dataset order.
    class Given:
        def __init__(self):
            self.ids = []
            self.pos = {"det": 0, "coarse": 0, "refine": 0}

        def take(self, kind, n):
            i = self.pos[kind]
            self.pos[kind] = i + n
            return [rel_preds[x] for x in self.ids[i:i + n]]

    given = Given()

    class StubDetector:
        def __call__(self, images):
            return [{"boxes": torch.tensor([p["box"]], dtype=torch.float32)} for p in given.take("det", len(images))]

    class StubPose:
        def __init__(self, kind):
            self.kind = kind

        def __call__(self, images, K, labels, TCO, n_iterations, update_focal_length):
            ps = given.take(self.kind, images.shape[0])
            T = torch.tensor([p["TCO"] for p in ps], dtype=torch.float32)
            Kp = torch.tensor([p["K"] for p in ps], dtype=torch.float32)
            return {f"iteration={n_iterations}": {"TCO_output": T, "K_output": Kp}}

    def load_pose_model(run_id, cfg, batch_renderer, mesh_db):
        return StubPose("coarse" if run_id.startswith("coarse") else "refine")

    class StubVit(torch.nn.Module):
        def load_state_dict(self, sd, strict=True):
            assert sd == {}

        def to(self, *a, **k):
            return self

        def forward(self, x):
            raise RuntimeError("stub DINO: features are cached")

    vits = types.ModuleType("vits")
    vits.vit_base = lambda patch_size, num_classes: StubVit()
    ious = []
    real_box_iou = rpe.box_iou

    def box_iou(a, b):
        r = real_box_iou(a, b)
        ious.append(float(r[0, 0].item()))
        return r

    rpe.load_pose_model = load_pose_model
    rpe.load_detector_model = lambda run_id, cfg, l2c: StubDetector()
    rpe.vits = vits
    rpe.box_iou = box_iou

    images, classes = [], {}
    for cls in CLASSES:
        ds_name = f"pix3d-{cls}.test"
        scene = Pix3DDataset(ds_dir=fcfg.LOCAL_DATA_DIR / "pix3d", category=cls, train=False)
        given.ids = list(scene.index["img"])
        given.pos = {k: 0 for k in given.pos}
        labels = sorted(set(scene.all_labels))
        lab_id = {l: i for i, l in enumerate(labels)}
        onehot = np.eye(len(labels), dtype=np.float32) * 4.0
        y_train = np.repeat(np.arange(len(labels)), 3)
        gt_names = [scene[i][2]["objects"][0]["name"] for i in range(len(scene))]
        y_test = np.array([lab_id[n] for n in gt_names])
        feat = fcfg.FEATURES_DIR
        np.save(feat / f"pix3d-{cls}_train_features.npy", onehot[y_train])
        np.save(feat / f"pix3d-{cls}_train_y.npy", y_train)
        np.save(feat / f"pix3d-{cls}_test_features.npy", onehot[y_test])
        np.save(feat / f"pix3d-{cls}_test_y.npy", y_test)

        cfg = argparse.Namespace(
            dataset=ds_name, input_resize=(640, 640), mrcnn_run_id="mrcnn-stub",
            backbone_detector="resnet50-fpn", anchor_sizes=((32,), (64,), (128,), (256,), (512,)),
            backbone_str="resnet50", backbone_pretrained=True, coarse_run_id=f"coarse-stub-{cls}",
            refine_run_id=f"refine-stub-{cls}", n_pose_dims=9, n_rendering_workers=1,
            n_dataloader_workers=0, niter=1,
        )
        rpe.args = argparse.Namespace(dataset=ds_name)
        del ious[:]
        torch.manual_seed(42)
        np.random.seed(42)
        rpe.evaluate(cfg)
        assert given.pos == {"det": len(scene), "coarse": len(scene), "refine": len(scene)}, given.pos

        out = fcfg.LOCAL_DATA_DIR / "results" / f"{cfg.coarse_run_id}_mrcnn_detections_niter={cfg.niter}"
        import yaml

        log = yaml.safe_load((out / "results.yaml").read_text())
        df = pd.read_pickle(out / "results_dataframe.pkl")
        assert len(df) == len(scene) == len(ious)
        assert log["ret_acc"] == 1.0, "the stubbed classifier must give the GT labels"
        classes[cls] = {"n": len(df), "log_dict": log}
        for i, row in df.iterrows():
            images.append({
                "id": given.ids[i],
                "category": cls,
                "label": row["label_gt"],
                "e_r": float(row["er"]),
                "e_t": float(row["et"]),
                "e_rt": float(row["ert"]),
                "e_f": float(row["ef"]),
                "e_p": float(row["ep"]),
                "iou": ious[i],
                "K_gt": np.asarray(row["K_gt"], dtype=np.float64).tolist(),
                "bbox_gt": np.asarray(row["bbox_gt"], dtype=np.float64).tolist(),
            })

    mesh_db = rpe.MeshDataBase.from_urdf_ds(rpe.make_urdf_dataset("pix3d-bed")).batched()
    git_head = (repo / ".git").exists() and os.popen(f"git -C {repo} rev-parse HEAD").read().strip()
    expected = {
        "generator": "golden/released/generate.py",
        "release_repo": "github ponimatkin/focalpose",
        "release_commit": git_head,
        "ran": "focalpose/scripts/run_pose_evaluation.py:evaluate, once per class (pix3d-<class>.test, niter=1)",
        "stubs": STUBS,
        "shims": SHIMS,
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torchvision": torchvision.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "pandas": pd.__version__,
            "scikit-learn": sklearn.__version__,
            "trimesh": trimesh.__version__,
        },
        "inputs_sha256": {
            p.relative_to(ROOT).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted([FIXTURE / "pix3d.json", HERE / "predictions.jsonl", HERE / "pix3d_test_list.txt"])
        },
        "padded_points_bed": {str(l): int(mesh_db.points.shape[1]) for l in mesh_db.labels},
        "classes": classes,
        "images": images,
    }
    (HERE / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print(f"{len(images)} images, classes {list(classes)}")


if __name__ == "__main__":
    main()
