"""Run the released FocalPose PosePredictor and write its stage dumps (issue 11).

For every case of golden/released/predictor_cases.json and every refiner
iteration count of it, this builds the RELEASED coarse and refiner models
(github ponimatkin/focalpose, a local checkout given with --release-repo;
nothing of it is committed) and drives them as the released evaluation does,
recording their stages through golden/torch_reference/hook.py:

- the mesh database is the released `MeshDataBase(obj_list).batched()`
  (`.cuda().float()` on CPU: trimesh 3.5.16 vertices, padded to the
  database's largest mesh with the release's seeded duplicates, float32) of
  the case's `mesh_db` list (or the mesh alone);
- the models are built by the released `run_pose_evaluation.load_pose_model`
  (`create_model_pose`: `Backbone('resnet50')`, `PosePredictor` with render
  size 240 x 320, `torch.load` of `EXP_DIR/<run_id>/checkpoint.pth.tar`,
  `load_state_dict`, `eval()`), from checkpoints this harness writes there:
  the counter-based generated weights of golden/torch_reference/weights.py
  (seeds `coarse` / `refiner`, heads transformed by `weights`, the same
  values the Rust test generates);
- the loop is `evaluate`'s (run_pose_evaluation.py, the lines after
  `K_init = K_gt.clone()`): K_init = the case's K with fx = fy = 600,
  `TCO_init_from_boxes_zup_autodepth(points_init = mesh_db.select(labels)
  .points, box, K_init)`, then `coarse_model(..., n_iterations=1,
  update_focal_length=True)` and `refine_model(..., K=K_coarse,
  TCO=TCO_coarse, n_iterations=n_refiner, update_focal_length=True)` under
  `torch.no_grad()`, images as float / 255;
- the renderer is golden/torch_reference/reference.py's `DumpRenderer`: the
  n-th `render` call returns the render of a `focalpose run` dump of the
  same case (the renderer is specified separately, SPEC 4.4), so this
  harness runs the Rust binary first.

The released dump holds `points/init` (the padded points the released
initialisation uses) and `points/crop` (the released `sample_points(2000,
deterministic=True)`), then what the hook records (`init/*`, per iteration
`TCO_in` ... `TCO_out`, `features`, `outputs`, `final/*`); committed are the
geometry-level tensors, `features` and `outputs`, plus `iter01/crop` and
`iter01/render` of the smaller iteration count (docs/dumps.md).

Usage (from the repository root, after `cargo build --release`):

    /work/scratch/venv_released/bin/python golden/released/predictor.py \\
        --release-repo /work/scratch/focalpose_release [--only CASE ...]

Writes golden/released/predictor/dumps/released_<case>_n<k>.safetensors and
golden/released/predictor.json (versions, the release commit, inputs'
hashes, and per dump the comparison with the Rust run: first failure,
bitwise tensors, worst error per stage, per-iteration pose and focal
changes). Scratch files (Rust dumps, weights) go to --work (default
/tmp/focalpose_released_predictor); the checkpoints to the checkout's
local_data/experiments/released-predictor-*.

Shims: those of generate.py (pinocchio/eigenpy for the identity
symmetries of `batched()`, the pybullet renderer module, `.cuda()` as the
identity on CPU, sorted `Path.iterdir`), and the renderer replaced by
`DumpRenderer` as said. torchvision 0.29 still accepts `resnet50(
pretrained=False)` (a deprecation warning; `backbone_pretrained=False`: the
generated checkpoint replaces every weight anyway).
"""

import argparse
import hashlib
import importlib
import json
import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
TORCH_REF = ROOT / "golden" / "torch_reference"
CASES = HERE / "predictor_cases.json"
DUMPS = HERE / "predictor" / "dumps"
SUMMARY = HERE / "predictor.json"

sys.path.insert(0, str(HERE))
sys.path.insert(0, str(TORCH_REF))


def rel(p):
    return Path(p).resolve().relative_to(ROOT).as_posix()


def sha256(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def mesh_db_paths(case):
    """The database's OBJ files in order (the list file's lines, relative to
    it; '#' lines skipped), or the mesh alone."""
    if "mesh_db" not in case:
        return [ROOT / case["mesh"]]
    lst = ROOT / case["mesh_db"]
    out = []
    for line in lst.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            out.append((lst.parent / line).resolve())
    return out


def weights_file(work, seed, kind):
    """Safetensors of the generated weights (for the Rust run)."""
    from weights import FocalPoseNet, generate_state_dict, save_weights_safetensors, transform_heads

    p = work / f"weights_{seed}_{kind}.safetensors"
    if not p.exists():
        sd = transform_heads(generate_state_dict(FocalPoseNet(1), seed), kind)
        save_weights_safetensors(sd, str(p))
    return p


def write_checkpoint(exp_dir, run_id, seed, kind):
    """The same weights as a released checkpoint (`{'state_dict': ...}`)."""
    import torch
    from weights import FocalPoseNet, generate_state_dict, transform_heads

    d = exp_dir / run_id
    p = d / "checkpoint.pth.tar"
    if not p.exists():
        d.mkdir(parents=True, exist_ok=True)
        sd = transform_heads(generate_state_dict(FocalPoseNet(1), seed), kind)
        torch.save({"state_dict": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in sd.items()}}, p)
    return run_id


def rust_run(binp, case, n_refiner, coarse_w, refiner_w, out):
    cmd = [str(binp), "run", "--image", str(ROOT / case["image"]), "--mesh", str(ROOT / case["mesh"]),
           "--box", ",".join(repr(float(x)) for x in case["box"]),
           "--K", ",".join(repr(float(x)) for x in case["K"]),
           "--profile", "release", "--dataset", case["dataset"], "--iterations", str(n_refiner),
           "--coarse", str(coarse_w), "--refiner", str(refiner_w), "--arch", "resnet50",
           "--dump", str(out), "--dump-level", "images", "--force"]
    if "mesh_db" in case:
        cmd += ["--mesh-db", str(ROOT / case["mesh_db"])]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def compare_json(binp, a, b):
    r = subprocess.run([str(binp), "compare", str(a), str(b), "--json"], capture_output=True, text=True)
    if r.returncode not in (0, 1):
        raise RuntimeError(r.stderr)
    return json.loads(r.stdout)


def keep_committed(with_images):
    def keep(n):
        last = n.rsplit("/", 1)[-1]
        if "/net/" in n or last == "net_input":
            return False
        if n.startswith("iter") and last in ("crop", "render"):
            return with_images and n.startswith("iter01/")
        return True
    return keep


def motion(tensors):
    """Per iteration: rotation angle between TCO_in and TCO_out (degrees),
    relative translation change and relative focal change (percent)."""
    out = []
    i = 1
    while f"iter{i:02d}/TCO_in" in tensors:
        a = tensors[f"iter{i:02d}/TCO_in"].astype(np.float64)
        b = tensors[f"iter{i:02d}/TCO_out"].astype(np.float64)
        R = a[:3, :3].T @ b[:3, :3]
        ang = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        dt = np.linalg.norm(b[:3, 3] - a[:3, 3]) / np.linalg.norm(a[:3, 3])
        f0 = float(tensors[f"iter{i:02d}/K_in"][0, 0])
        f1 = float(tensors[f"iter{i:02d}/K_out"][0, 0])
        out.append({"iteration": i, "rotation_deg": float(ang), "translation_pct": float(100 * dt),
                    "focal_pct": float(100 * (f1 / f0 - 1))})
        i += 1
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--release-repo", required=True, type=Path)
    ap.add_argument("--bin", type=Path, default=ROOT / "target" / "release" / "focalpose")
    ap.add_argument("--work", type=Path, default=Path("/tmp/focalpose_released_predictor"))
    ap.add_argument("--only", nargs="*", default=None)
    args = ap.parse_args()
    repo = args.release_repo.resolve()
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    DUMPS.mkdir(parents=True, exist_ok=True)
    spec = json.loads(CASES.read_text())

    os.environ.setdefault("CONDA_PREFIX", sys.prefix)
    sys.path.insert(0, str(repo))
    from generate import install_shims

    install_shims()
    warnings.filterwarnings("ignore", category=UserWarning)
    import torch
    import torchvision
    import trimesh

    from focalpose.utils.tensor_collection import TensorCollection

    TensorCollection.cuda = lambda self: self
    import focalpose.config as fcfg

    rpe = importlib.import_module("focalpose.scripts.run_pose_evaluation")
    from focalpose.lib3d.rigid_mesh_database import MeshDataBase
    from hook import DumpHook
    from PIL import Image
    from reference import Dump, DumpRenderer, read_dump

    kind = spec["weights"]
    seeds = {"coarse": spec["coarse"], "refiner": spec["refiner"]}
    exp_dir = fcfg.EXP_DIR
    run_ids = {s: write_checkpoint(exp_dir, f"released-predictor-{kind}-{seed}", seed, kind)
               for s, seed in seeds.items()}
    rust_w = {s: weights_file(work, seed, kind) for s, seed in seeds.items()}
    # what load_pose_model reads from cfg (create_model_pose)
    cfg = argparse.Namespace(backbone_str="resnet50", backbone_pretrained=False, n_pose_dims=9)

    summary = json.loads(SUMMARY.read_text()) if (args.only and SUMMARY.exists()) else {"cases": {}}
    git_head = os.popen(f"git -C {repo} rev-parse HEAD").read().strip()
    summary.update({
        "generator": "golden/released/predictor.py",
        "release_repo": "github ponimatkin/focalpose",
        "release_commit": git_head,
        "ran": "focalpose/scripts/run_pose_evaluation.py: load_pose_model (create_model_pose, PosePredictor, "
               "checkpoint.pth.tar), MeshDataBase(...).batched(), TCO_init_from_boxes_zup_autodepth and the "
               "coarse (n_iterations=1) + refiner (n_iterations=n_refiner) calls of evaluate; renders from the "
               "Rust dump (reference.py DumpRenderer); stages recorded by golden/torch_reference/hook.py",
        "shims": [
            "generate.py install_shims: pinocchio/eigenpy (identity symmetries of batched()), "
            "focalpose.rendering.bullet_batch_renderer (module import only), torch.Tensor.cuda identity, "
            "sorted Path.iterdir, DataFrame.drop of a missing label",
            "TensorCollection.cuda: identity (CPU)",
            "renderer: DumpRenderer (the n-th render call returns the Rust dump's iterNN/render as u8 / 255)",
            "torchvision resnet50(pretrained=False): deprecated keyword, still accepted (weights=None)",
        ],
        "weights": {"generator": "golden/torch_reference/weights.py generate_state_dict(FocalPoseNet(1), seed)",
                    "transform": kind, "coarse": seeds["coarse"], "refiner": seeds["refiner"],
                    "arch": "resnet50 (full width), the released create_model_pose"},
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "torchvision": torchvision.__version__, "numpy": np.__version__,
                     "trimesh": trimesh.__version__},
        "threads": torch.get_num_threads(),
    })

    for case in spec["cases"]:
        name = case["name"]
        if args.only and name not in args.only:
            continue
        db_paths = mesh_db_paths(case)
        labels_db = [rel(p) for p in db_paths]
        label = rel(ROOT / case["mesh"])
        assert label in labels_db, f"{name}: the database does not hold the mesh"
        # The released database: MeshDataBase(obj_list) reads
        # Path(urdf_path).with_suffix('.obj') with trimesh.
        obj_list = [{"label": l, "urdf_path": str(p.with_suffix(".urdf"))} for l, p in zip(labels_db, db_paths)]
        mesh_db = MeshDataBase(obj_list).batched().cuda().float()
        img = np.asarray(Image.open(ROOT / case["image"]).convert("RGB"))
        images = torch.as_tensor(img.transpose(2, 0, 1).copy()).unsqueeze(0).cuda().float() / 255.
        fx, fy, cx, cy = case["K"]
        K_gt = torch.tensor([[[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]], dtype=torch.float32)
        pred_bbox = torch.tensor([case["box"]], dtype=torch.float32)
        pred_labels = np.array([label])
        entry = {"about": case["about"], "mesh_db": labels_db, "dumps": {}}
        for n_ref in spec["n_refiner"]:
            rp = rust_run(args.bin, case, n_ref, rust_w["coarse"], rust_w["refiner"],
                          work / f"rust_{name}_n{n_ref}.safetensors")
            rust, rmeta = read_dump(rp)
            renderer = DumpRenderer(rust, torch.float32, "cpu")
            coarse_model = rpe.load_pose_model(run_ids["coarse"], cfg, renderer, mesh_db)
            refine_model = rpe.load_pose_model(run_ids["refiner"], cfg, renderer, mesh_db)

            d = Dump({"crate_version": "released-focalpose", "producer": "golden/released/predictor.py",
                      "profile": "release", "config": rmeta["config"], "dtype": "F32",
                      "release_commit": git_head, "case": name, "n_refiner": n_ref,
                      "image": case["image"], "mesh": case["mesh"], "torch": torch.__version__})
            # evaluate(): the lines from `points = mesh_db.select(labels_gt).points`
            points_init = mesh_db.select(pred_labels).points
            d.push("points/init", points_init[0])
            d.push("points/crop", mesh_db.select(pred_labels).sample_points(2000, deterministic=True)[0])
            K_init = K_gt.clone()
            K_init[:, 0, 0] = 600
            K_init[:, 1, 1] = 600
            TCO_init = rpe.TCO_init_from_boxes_zup_autodepth(model_points_3d=points_init, boxes_2d=pred_bbox,
                                                             K=K_init)
            hook = DumpHook(coarse_model, dump=d, taps=False)
            hook.record_init(TCO_init, K_init)
            with torch.no_grad():
                outputs = coarse_model(images=images, K=K_init, labels=pred_labels,
                                       TCO=TCO_init, n_iterations=1, update_focal_length=True)
            hook.remove()
            iter_outputs = outputs["iteration=1"]
            TCO_coarse = iter_outputs["TCO_output"]
            K_init = iter_outputs["K_output"]
            h2 = DumpHook(refine_model, dump=d, start=hook.iteration, taps=False)
            with torch.no_grad():
                outputs = refine_model(images=images, K=K_init, labels=pred_labels,
                                       TCO=TCO_coarse, n_iterations=n_ref, update_focal_length=True)
            h2.remove()
            iter_outputs = outputs[f"iteration={n_ref}"]
            TCO_pred, K_pred = iter_outputs["TCO_output"], iter_outputs["K_output"]
            h2.finish(TCO_pred, K_pred)
            assert renderer.calls == 1 + n_ref, renderer.calls

            out = DUMPS / f"released_{name}_n{n_ref}.safetensors"
            d.save(str(out), keep=keep_committed(n_ref == min(spec["n_refiner"])))
            os.chmod(out, 0o644)
            rep = compare_json(args.bin, out, rp)
            committed, _ = read_dump(out)
            bitwise = [t["name"] for t in rep["tensors"] if t["max_abs"] == 0.0 and not t["shape_mismatch"]]
            stages = {}
            for t in rep["tensors"]:
                s = stages.setdefault(t["stage"], {"max_abs": 0.0, "max_rel": 0.0, "n": 0})
                s["n"] += 1
                s["max_abs"] = max(s["max_abs"], t["max_abs"])
                s["max_rel"] = max(s["max_rel"], t["max_rel"])
            entry["dumps"][f"n{n_ref}"] = {
                "dump": rel(out), "sha256": sha256(out), "n_tensors": len(committed),
                "passed": rep["n_failed"] == 0, "first_failure": rep["first_failure"],
                "n_shared": len(rep["tensors"]), "bitwise": bitwise, "stages": stages,
                "motion": motion(committed),
            }
            print(f"{name} n_refiner={n_ref}: {'pass' if rep['n_failed'] == 0 else 'FAIL at ' + str(rep['first_failure'])}"
                  f", {len(bitwise)}/{len(rep['tensors'])} bitwise; motion "
                  + " ".join(f"{m['rotation_deg']:.2f}deg/{m['focal_pct']:+.2f}%" for m in motion(committed)))
        entry["inputs_sha256"] = {rel(p): sha256(p) for p in sorted(
            {ROOT / case["image"], ROOT / case["mesh"], *db_paths} | ({ROOT / case["mesh_db"]} if "mesh_db" in case else set()))}
        summary["cases"][name] = entry
        SUMMARY.write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
