"""Keep the refiner samples whose input pose is far off in rotation.

    python hard.py --min-deg 8 --out HARD_DIR DATA_DIR [DATA_DIR ...]

Reads every `refiner_NNNN.safetensors` shard under the data folders (in
sorted order, as train.py does), keeps the samples whose input rotation
`TCO_in` is at least `--min-deg` degrees from `TCO_gt` (the angle of
R_in^T R_gt, docs/spec.md 7's e_R), and writes them, every tensor of the
sample and the shard's metadata unchanged, as shards of at most
`--shard-size` samples under OUT. Listing OUT more than once in train.py's
`--data` weights these samples that many times (refiner round 22, README).
"""

import argparse
import glob
import json
import os

import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file


def rotation_error_deg(T_in, T_gt):
    R_in, R_gt = T_in[:, :3, :3], T_gt[:, :3, :3]
    c = (np.einsum("nij,nij->n", R_in, R_gt) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--min-deg", type=float, required=True)
    ap.add_argument("--shard-size", type=int, default=500)
    a = ap.parse_args()
    files = sorted(f for d in a.data for f in glob.glob(os.path.join(d, "refiner_*.safetensors")))
    if not files:
        raise SystemExit(f"no refiner_*.safetensors under {a.data}")
    os.makedirs(a.out, exist_ok=True)
    if glob.glob(os.path.join(a.out, "refiner_*.safetensors")):
        raise SystemExit(f"{a.out} already holds refiner shards")
    kept, meta, total = {}, None, 0
    for f in files:
        with safe_open(f, "np") as h:
            m = h.metadata()
            p = {k: h.get_tensor(k) for k in h.keys()}
        if meta is None:
            meta = m
            kept["points"] = [p["points"]]  # every shard has the same (as train.py reads them)
        elif json.loads(m["focalpose"])["config"] != json.loads(meta["focalpose"])["config"]:
            raise SystemExit(f"{f}: another loop configuration than {files[0]}")
        sel = rotation_error_deg(p["TCO_in"], p["TCO_gt"]) >= a.min_deg
        total += len(sel)
        for k, v in p.items():
            if k != "points":
                kept.setdefault(k, []).append(v[sel])
    out = {k: np.concatenate(v) for k, v in kept.items()}
    n = len(out["input"])
    if n == 0:
        raise SystemExit(f"no sample at or above {a.min_deg} degrees")
    for i, at in enumerate(range(0, n, a.shard_size)):
        shard = {k: (v if k == "points" else np.ascontiguousarray(v[at:at + a.shard_size])) for k, v in out.items()}
        save_file(shard, os.path.join(a.out, f"refiner_{i:04d}.safetensors"), metadata=meta)
    print(f"{n} of {total} samples at or above {a.min_deg} degrees, {len(files)} shards in, "
          f"{(n + a.shard_size - 1) // a.shard_size} out")


if __name__ == "__main__":
    main()
