"""Fixtures and expected values for the dataset readers (SPEC 6).

Writes small fixture annotation files and, independently of the Rust code,
the expected per-sample K / TCO / box / mesh id, following the released
focalpose readers (`datasets/real_dataset.py`, `scripts/preprocess_cars.py`):
filtering in plain Python, rotations built like SciPy's `from_euler` (unit
quaternion -> matrix, which is what the release calls), numpy float64.

Regenerate (from the repository root):
    /work/venv/py/bin/python golden/datasets/generate.py
"""
import json
from pathlib import Path

import numpy as np
from PIL import Image

OUT = Path(__file__).resolve().parent
DROPPED = {"bed": 217, "chair": 2563, "sofa": 76, "table": 257}
MULTI = ["IKEA_JULES_1", "IKEA_MARKUS", "IKEA_PATRIK", "IKEA_SKRUVSTA", "IKEA_SNILLE_1"]


def quat_axis(axis, angle):
    """SciPy Rotation.from_euler(axis, angle).as_matrix() for one axis."""
    q = np.zeros(4)  # x, y, z, w
    q["xyz".index(axis)] = np.sin(angle / 2)
    q[3] = np.cos(angle / 2)
    q = q / np.linalg.norm(q)
    x, y, z, w = q
    return np.array([
        [x * x - y * y - z * z + w * w, 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), -x * x + y * y - z * z + w * w, 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), -x * x - y * y + z * z + w * w],
    ])


RZPI = quat_axis("z", np.pi)


def rand_rot(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def pix3d_entry(rng, cat, name, model, flags=(False, False, False), w=640, h=480):
    return {
        "img": f"img/{cat}/{name}.png",
        "category": cat,
        "img_size": [w, h],
        "2d_keypoints": [],
        "mask": f"mask/{cat}/{name}.png",
        "img_source": "fixture",
        "model": model,
        "model_raw": model.replace("model.obj", "model_raw.obj"),
        "model_source": "fixture",
        "3d_keypoints": "",
        "voxel": "",
        "rot_mat": rand_rot(rng).tolist(),
        "trans_mat": [float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.2, 0.2)),
                      float(rng.uniform(1.0, 3.0))],
        "focal_length": float(rng.uniform(20.0, 60.0)),
        "cam_position": [0.1, 0.2, 1.5],
        "inplane_rotation": 0.0,
        "truncated": flags[0],
        "occluded": flags[1],
        "slightly_occluded": flags[2],
        "bbox": [int(rng.integers(0, 100)), int(rng.integers(0, 100)),
                 int(rng.integers(200, 400)), int(rng.integers(200, 400))],
    }


def expect_pix3d(entries, classes, test_ids):
    out = []
    for cat in classes:
        kept = [e for e in entries if e["category"] == cat and not e["occluded"]
                and not e["truncated"] and not e["slightly_occluded"]]
        if DROPPED[cat] < len(kept):
            del kept[DROPPED[cat]]
        if test_ids is not None:
            kept = [e for e in kept if e["img"] in test_ids]
        for e in kept:
            model = e["model"]
            if cat == "chair":
                for m in MULTI:
                    if m in model:
                        model = f"model/chair/{m}/model.obj"
            W, H = e["img_size"]
            f = (e["focal_length"] * W) / 32
            K = [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]]
            R = RZPI @ np.array(e["rot_mat"])
            t = RZPI @ np.array(e["trans_mat"])
            out.append(dict(
                id=e["img"], image=e["img"], mask=e["mask"],
                mesh_id=model.replace(f"model/{cat}/", "").replace("/model.obj", "") + f"_{cat.upper()}",
                category=cat, K=K, R=R.tolist(), t=t.tolist(), bbox=[float(b) for b in e["bbox"]],
                image_size=[H, W]))
    return out


def pix3d():
    rng = np.random.default_rng(0)
    d = OUT / "pix3d_reader"
    d.mkdir(exist_ok=True)
    entries = [
        pix3d_entry(rng, "bed", "0001", "model/bed/IKEA_MALM_2/model.obj"),
        pix3d_entry(rng, "chair", "0001", "model/chair/IKEA_MARKUS/model_2.obj", w=480, h=640),
        pix3d_entry(rng, "sofa", "0001", "model/sofa/IKEA_EKTORP_1/model.obj", (False, True, False)),
        pix3d_entry(rng, "table", "0001", "model/table/IKEA_LACK/model.obj", (True, False, False)),
        pix3d_entry(rng, "table", "0002", "model/table/IKEA_LACK/model.obj", (False, False, True)),
        pix3d_entry(rng, "table", "0003", "model/table/IKEA_INGO/model.obj", w=1000, h=750),
        pix3d_entry(rng, "chair", "0002", "model/chair/IKEA_POANG_1/model.obj", w=333, h=517),
        pix3d_entry(rng, "bed", "0002", "model/bed/IKEA_HEMNES/model.obj"),
        pix3d_entry(rng, "sofa", "0002", "model/sofa/IKEA_EKTORP_1/model.obj", w=801, h=601),
    ]
    (d / "pix3d.json").write_text(json.dumps(entries))
    lines = ["/chair/0002.png", "/bed/0001.png", "/sofa/0002.png", "/table/0001.png"]
    (d / "pix3d_test_list.txt").write_text("\n".join(lines) + "\n")
    test_ids = {"img" + l for l in lines}
    exp = dict(
        all=expect_pix3d(entries, ["bed", "chair", "sofa", "table"], None),
        test_chair_bed=expect_pix3d(entries, ["chair", "bed"], test_ids),
    )
    # A mask file and the release's labels: np.array(asarray(img) / 255, uint8).
    (d / "mask" / "bed").mkdir(parents=True, exist_ok=True)
    grey = np.random.default_rng(5).choice(np.array([0, 1, 127, 128, 254, 255], np.uint8), size=(7, 9))
    Image.fromarray(grey).save(d / "mask" / "bed" / "0001.png")
    exp["mask_bed_0001_labels"] = np.array(np.asarray(Image.open(d / "mask" / "bed" / "0001.png")) / 255,
                                           dtype=np.uint8).tolist()
    (d / "expected.json").write_text(json.dumps(exp, indent=1))

    # The release's "drop one entry per class" rule on a long sofa list.
    d2 = OUT / "pix3d_drop"
    d2.mkdir(exist_ok=True)
    rng = np.random.default_rng(1)
    long = []
    for i in range(80):
        flags = (False, True, False) if i in (3, 50) else (False, False, False)
        e = pix3d_entry(rng, "sofa", f"{i:04d}", "model/sofa/IKEA_KLIPPAN/model.obj", flags)
        for k in ["2d_keypoints", "img_source", "model_raw", "model_source", "3d_keypoints",
                  "voxel", "cam_position", "inplane_rotation"]:
            del e[k]
        long.append(e)
    (d2 / "pix3d.json").write_text(json.dumps(long, separators=(",", ":")))
    kept = expect_pix3d(long, ["sofa"], None)
    (d2 / "expected.json").write_text(json.dumps(dict(ids=[s["id"] for s in kept])))


def cars():
    rng = np.random.default_rng(2)
    rows = []
    for i, (w, h) in enumerate([(640, 480), (1024, 683), (259, 194), (800, 1200)]):
        rows.append(dict(
            img=f"cars_test/{i + 1:05d}.jpg", model_id=f"car_model_{i % 2}",
            azimuth=float(rng.uniform(-np.pi, np.pi)), elevation=float(rng.uniform(-0.3, 0.6)),
            theta=float(rng.uniform(-0.2, 0.2)), distance=float(rng.uniform(3, 12)),
            f=float(rng.uniform(200, 900)), u=float(rng.uniform(-10, 10)), v=float(rng.uniform(-10, 10)),
            width=w, height=h,
            bbox=[float(rng.uniform(0, 50)), float(rng.uniform(0, 40)),
                  float(rng.uniform(200, 300)), float(rng.uniform(100, 190))]))
    (OUT / "cars_mini.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    exp = []
    for r in rows:
        W = 300
        H = int(W * r["height"] / r["width"])
        K = [[r["f"], 0.0, W // 2 + r["u"]], [0.0, r["f"], H // 2 + r["v"]], [0.0, 0.0, 1.0]]
        Ry = quat_axis("y", r["azimuth"])
        Rx = quat_axis("x", r["elevation"])
        Rz = quat_axis("z", r["theta"])
        R = RZPI @ Rz @ Rx.T @ Ry
        t = RZPI @ np.array([0, 0, r["distance"]])
        exp.append(dict(id=r["img"], image=r["img"], mesh_id=r["model_id"], category="car",
                        K=K, R=R.tolist(), t=t.tolist(), bbox=r["bbox"], image_size=[H, W]))
    (OUT / "cars_expected.json").write_text(json.dumps(exp, indent=1))


if __name__ == "__main__":
    pix3d()
    cars()
