"""Loss of a training state on a validation set (shards of another seed).

    python validate.py --stage coarse --data VAL_DIR --run runs/coarse
"""
import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from model import FocalPoseNet  # noqa: E402
from train import Shards, loss_fn  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--stage", required=True)
ap.add_argument("--data", nargs="+", required=True)
ap.add_argument("--run", required=True)
ap.add_argument("--width-divisor", type=int, default=4)
a = ap.parse_args()
torch.set_num_threads(1)
data = Shards(a.data, a.stage)
st = torch.load(os.path.join(a.run, "state.pt"), weights_only=False)
m = FocalPoseNet(a.width_divisor)
m.load_state_dict(st["model"])
m.eval()
tot, parts_sum, n = 0.0, {}, 0
with torch.no_grad():
    for i in range(0, data.n, 64):
        idx = np.arange(i, min(i + 64, data.n))
        x, g = data.batch(idx)
        p, f = m(x)
        loss, parts = loss_fn(p, f, g, data.points, data.config)
        tot += loss.item() * len(idx)
        for k, v in parts.items():
            parts_sum[k] = parts_sum.get(k, 0) + v * len(idx)
        n += len(idx)
print(f"step {st['step']} val loss {tot / n:.5f} " + " ".join(f"{k} {v / n:.4f}" for k, v in parts_sum.items()))
