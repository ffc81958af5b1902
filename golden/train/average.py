"""Average trained networks' weights (a "model soup" / stochastic weight
averaging, Izmailov et al. 2018) into one safetensors file that focalpose
loads like the others.

    python average.py OUT.safetensors A.safetensors B.safetensors ...
    python average.py OUT.safetensors 2:A.safetensors 1:B.safetensors   # weighted

Every input must have the same tensor names, shapes and dtypes (networks of
one layout, e.g. refiner rounds that started from one another). Each float
tensor, parameters and BatchNorm running statistics alike, is the weighted
mean of the inputs' computed in float64 in the order given and rounded to
the input dtype (float32) once; other tensors are taken from the first
input. Deterministic in its tensors: the same inputs give the same tensor
bytes (the order of the header's metadata keys is the safetensors
writer's and varies from run to run, as in train.py's files).
"""

import os
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file, save_file


def parse(arg):
    """`W:PATH` (weight W) or `PATH` (weight 1)."""
    head, sep, tail = arg.partition(":")
    if sep:
        try:
            return float(head), tail
        except ValueError:
            pass
    return 1.0, arg


# Metadata keys train.py writes that describe the layout: every input must
# agree on them, and the average carries them.
LAYOUT = ("stage", "arch", "width_divisor", "net_size")


def metadata(path):
    """The metadata of a safetensors file ({} when absent)."""
    with safe_open(path, "np") as fh:
        return fh.metadata() or {}


def main():
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    out, items = sys.argv[1], [parse(a) for a in sys.argv[2:]]
    w = np.array([x for x, _ in items], dtype=np.float64)
    if not (w > 0).all():
        raise SystemExit(f"weights must be positive: {w.tolist()}")
    w /= w.sum()
    metas = [metadata(p) for _, p in items]
    layout = {k: metas[0][k] for k in LAYOUT if k in metas[0]}
    for (_, p), m in zip(items, metas):
        theirs = {k: m[k] for k in LAYOUT if k in m}
        if theirs != layout:
            raise SystemExit(f"{p}: layout metadata {theirs} differs from {items[0][1]}'s {layout}")
    nets = [load_file(p) for _, p in items]
    for (_, p), d in zip(items, nets):
        if d.keys() != nets[0].keys():
            raise SystemExit(f"{p}: tensor names differ from {items[0][1]}'s")
        for k, v in d.items():
            if v.shape != nets[0][k].shape or v.dtype != nets[0][k].dtype:
                raise SystemExit(f"{p}: {k} is {v.dtype}{list(v.shape)}, "
                                 f"{items[0][1]} has {nets[0][k].dtype}{list(nets[0][k].shape)}")
    avg = {}
    for k, v0 in nets[0].items():
        if v0.dtype.kind == "f":
            acc = np.zeros(v0.shape, dtype=np.float64)
            for wi, d in zip(w, nets):
                acc += wi * d[k].astype(np.float64)
            avg[k] = acc.astype(v0.dtype)
        else:
            avg[k] = v0
    meta = dict(layout, command=" ".join(["average.py"] + sys.argv[1:]),
                inputs=" ".join(f"{x}:{p}" for x, p in items))
    save_file(avg, out + ".tmp", metadata=meta)
    os.replace(out + ".tmp", out)


if __name__ == "__main__":
    main()
