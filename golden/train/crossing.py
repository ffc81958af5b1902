"""Why the mean focal and depth errors dip and rise again over the refiner
iterations: the loop's path between two partly independent errors.

    python crossing.py --bin focalpose --dataset DIR [--jobs 2] [-- RUN_ARGS...]

DIR is a Pix3D-format dataset (the `demo_dataset` folder that `focalpose eval
--demo N --out OUT` writes). For every image it runs `focalpose run --trained
--dump-level geometry` (RUN_ARGS appended, e.g. `--refiner W.safetensors
--arch resnet18 --width-divisor 4`) from the annotated box and the true K and
reads the signed log errors `ln f/f*` and `ln z/z*` after every iteration.

If each image's loop went straight from the coarse error `c` towards the
error `b` of the point where it settles, the error after iteration k would be
`(1 - w_k) b + w_k c` with `w_k` falling from 1 to 0. The mean of `|.|` along
that path falls all the way to the end only if `mean(sign(b) c) >= mean|b|`,
for errors of one scale and no bias roughly `corr(c, b) >= std(b) / std(c)`:
otherwise the path passes a point (`0 < w < 1`) of lower mean error than its
end, which is the dip. The script prints, per error, the two sides of that
condition, the mean `|.|` per iteration, that of the straight path
`(1 - w) b + w c` for `w` = 0, 0.1, .., 1, and how many images cross the
truth (the end error of the other sign from the coarse one).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from safetensors.numpy import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from shrinkage import run_trained  # noqa: E402


def signed_errors(binary, root, extra, jobs):
    """N x 2 x iterations: ln f/f* and ln z/z* after every iteration."""
    with open(os.path.join(root, "pix3d.json")) as fh:
        anns = json.load(fh)
    def one(i, tmp):
        a = anns[i]
        f, cmd = run_trained(binary, root, a)
        dump = os.path.join(tmp, f"{i}.safetensors")
        subprocess.run(cmd + ["--dump", dump, "--dump-level", "geometry"] + extra,
                       capture_output=True, check=True,
                       env=dict(os.environ, RAYON_NUM_THREADS="1"))
        d = load_file(dump)
        os.remove(dump)
        its = sorted(k[: -len("/K_out")] for k in d if k.startswith("iter") and k.endswith("/K_out"))
        lf = [np.log(d[k + "/K_out"][0][0] / f) for k in its]
        lz = [np.log(d[k + "/TCO_out"][2][3] / a["trans_mat"][2]) for k in its]
        return lf, lz

    with tempfile.TemporaryDirectory(prefix="crossing-") as tmp, ThreadPoolExecutor(jobs) as ex:
        return np.array(list(ex.map(lambda i: one(i, tmp), range(len(anns)))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("extra", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    extra = args.extra[1:] if args.extra[:1] == ["--"] else args.extra
    e = signed_errors(args.bin, args.dataset, extra, args.jobs)
    print(f"{e.shape[0]} images, {e.shape[2]} iterations (1 = coarse)")
    for j, name in enumerate(["ln f/f*", "ln z/z*"]):
        x = e[:, j, :]
        c, b = x[:, 0], x[:, -1]
        cross = int(np.sum(np.sign(c) * np.sign(b) < 0))
        print(f"\n{name}: std coarse {c.std():.4f}, end {b.std():.4f}; corr(coarse, end) "
              f"{np.corrcoef(c, b)[0, 1]:.3f} against std(end)/std(coarse) {b.std() / c.std():.3f}; "
              f"mean(sign(end) coarse) {np.mean(np.sign(b) * c):.4f} against mean|end| "
              f"{np.abs(b).mean():.4f}; {cross} of {len(c)} images end across the truth")
        print("  mean |.| per iteration: " + " ".join(f"{v:.4f}" for v in np.abs(x).mean(0)))
        path = [np.abs((1 - w) * b + w * c).mean() for w in np.linspace(0, 1, 11)]
        print("  straight path, w = 0 (end) .. 1 (coarse): " + " ".join(f"{v:.4f}" for v in path))


if __name__ == "__main__":
    main()
