"""Signed focal and depth errors of the trained loop, by true depth.

    python shrinkage.py --bin focalpose --dataset DIR [-- RUN_ARGS...]

DIR is a Pix3D-format dataset (the `demo_dataset` folder that `focalpose eval
--demo 200 --out OUT` writes: the held-out set of seed 1000). For every image
it runs `focalpose run --trained --json` (with RUN_ARGS appended, e.g.
`--iterations 0` for the coarse network alone) from the annotated box and
the true K, and prints, per quartile of the true depth z*, the mean and the
median of ln(f / f*) and ln(z / z*), the median |ln(f / f*)|, and the least
squares slope of ln(z / z*) on ln z* (0: no bias with depth; -1: the same
depth whatever the truth).
"""

import argparse
import json
import os
import subprocess

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
MESH = os.path.join(HERE, "..", "meshes", "toy_chair", "chair.obj")


def run_trained(binary, root, a):
    """The true focal length (px) of annotation `a` of a Pix3D-format
    dataset at `root`, and the `focalpose run --trained` command for it
    (the annotated box, the true K); callers append their options."""
    w = a["img_size"][0]
    f = a["focal_length"] / 32.0 * w  # Pix3D: mm on a 32 mm sensor width
    cx, cy = a["img_size"][0] / 2, a["img_size"][1] / 2
    cmd = [binary, "run", "--image", os.path.join(root, a["img"]), "--mesh", MESH,
           "--box", ",".join(str(v) for v in a["bbox"]), "--K", f"{f},{f},{cx},{cy}", "--trained"]
    return f, cmd


def signed_errors(binary, root, extra):
    with open(os.path.join(root, "pix3d.json")) as fh:
        anns = json.load(fh)
    rows = []
    for a in anns:
        f, cmd = run_trained(binary, root, a)
        out = subprocess.run(cmd + ["--json"] + extra, capture_output=True, text=True, check=True)
        j = json.loads(out.stdout)
        z = a["trans_mat"][2]
        rows.append((np.log(j["K"][0][0] / f), np.log(j["TCO"][2][3] / z), z))
    return np.array(rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("extra", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    e = signed_errors(args.bin, args.dataset, extra)
    lf, lz, z = e.T
    print(f"{len(z)} images; median |ln f/f*| {np.median(abs(lf)):.3f}, |ln z/z*| {np.median(abs(lz)):.3f}; "
          f"corr(ln f/f*, ln z/z*) {np.corrcoef(lf, lz)[0, 1]:.3f}; "
          f"slope of ln z/z* on ln z* {np.polyfit(np.log(z), lz, 1)[0]:.3f}")
    print("| z* (m) | mean ln f/f* | median ln f/f* | median abs ln f/f* | mean ln z/z* |")
    print("|---|---:|---:|---:|---:|")
    q = np.quantile(z, [0, 0.25, 0.5, 0.75, 1])
    for i, (lo, hi) in enumerate(zip(q[:-1], q[1:])):
        m = (z >= lo) & ((z < hi) if i < 3 else (z <= hi))
        print(f"| {lo:.2f}-{hi:.2f} | {lf[m].mean():+.3f} | {np.median(lf[m]):+.3f} | "
              f"{np.median(abs(lf[m])):.3f} | {lz[m].mean():+.3f} |")


if __name__ == "__main__":
    main()
