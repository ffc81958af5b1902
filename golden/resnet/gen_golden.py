#!/usr/bin/env python3
"""Golden generator for issue 4 (network F, SPEC 3).

Builds the FocalPose network with torchvision (ResNet-50 v1.5 from
`torchvision.models.resnet50(weights=None)`, 6-channel 7x7 stem, children up
to layer4, global mean, `pose_fc` and `focal_length_fc`), fills it with the
counter-based weights of `src/resnet/generate.rs` (same definition,
re-implemented here with numpy), and runs it in torch float32 and float64 on
generated inputs. Writes small goldens (outputs, pooled features, strided
samples and sums of each stage's activations) and a reduced-width
`torch.save` checkpoint in the FocalPose layout.

Run from the repository root:  /work/venv/py/bin/python golden/resnet/gen_golden.py
"""
import json
import os
import sys

import numpy as np
import torch
import torchvision
from safetensors.numpy import save_file
from torch import nn
from torchvision.models.resnet import BasicBlock, Bottleneck

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)))
MASK = np.uint64(0xFFFFFFFFFFFFFFFF)
N_SAMPLE = 1024


def splitmix64(x):
    """Vectorised splitmix64 over a uint64 array (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def fnv1a64(s):
    h = 0xCBF29CE484222325
    for b in s.encode("utf-8"):
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def uniform_stream(seed, name, n, lo, hi):
    key = splitmix64(np.array([np.uint64(seed) ^ np.uint64(fnv1a64(name))], dtype=np.uint64))[0]
    with np.errstate(over="ignore"):
        idx = key + np.arange(n, dtype=np.uint64)
    u = (splitmix64(idx) >> np.uint64(40)).astype(np.float64) / 16777216.0
    return (lo + (hi - lo) * u).astype(np.float32)


class Layout:
    def __init__(self, block, layers, widths, stem):
        self.block, self.layers, self.widths, self.stem = block, layers, widths, stem

    @property
    def expansion(self):
        return 4 if self.block == "bottleneck" else 1

    @property
    def feature_dim(self):
        return self.widths[3] * self.expansion


def r50(div=1):
    return Layout("bottleneck", [3, 4, 6, 3], [64 // div, 128 // div, 256 // div, 512 // div], 64 // div)


def r18(div=1):
    return Layout("basic", [2, 2, 2, 2], [64 // div, 128 // div, 256 // div, 512 // div], 64 // div)


class Holder(nn.Module):
    def __init__(self, seq):
        super().__init__()
        self.backbone = seq


class FocalPoseNet(nn.Module):
    """Same module names as focalpose's PosePredictor (backbone.backbone.*,
    pose_fc, focal_length_fc) and the same net_forward."""

    def __init__(self, seq, n_features):
        super().__init__()
        self.backbone = Holder(seq)
        self.pose_fc = nn.Linear(n_features, 9, bias=True)
        self.focal_length_fc = nn.Linear(n_features, 1, bias=True)

    def forward(self, x, taps=None):
        for i, m in enumerate(self.backbone.backbone):
            x = m(x)
            if taps is not None and i >= 4:
                taps.append(x)
        f = x.flatten(2).mean(dim=-1)
        return torch.cat([self.pose_fc(f), self.focal_length_fc(f)], dim=1), f


def torchvision_resnet50():
    tv = torchvision.models.resnet50(weights=None)
    seq = nn.Sequential(*list(tv.children())[:-2])
    seq[0] = nn.Conv2d(6, 64, kernel_size=7, stride=2, padding=3, bias=False)
    return FocalPoseNet(seq, 2048)


def built_net(lay):
    """Any layout/width from torchvision's own block classes."""
    block = Bottleneck if lay.block == "bottleneck" else BasicBlock
    mods = [nn.Conv2d(6, lay.stem, 7, 2, 3, bias=False), nn.BatchNorm2d(lay.stem), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1)]
    cin = lay.stem
    for li in range(4):
        blocks = []
        planes = lay.widths[li]
        cout = planes * lay.expansion
        for b in range(lay.layers[li]):
            stride = 2 if (b == 0 and li > 0) else 1
            ds = None
            if stride != 1 or cin != cout:
                ds = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
            blocks.append(block(cin, planes, stride, ds))
            cin = cout
        mods.append(nn.Sequential(*blocks))
    return FocalPoseNet(nn.Sequential(*mods), lay.feature_dim)


def generated_state_dict(model, lay, seed):
    last = "bn3" if lay.block == "bottleneck" else "bn2"
    sd = {}
    for name, t in model.state_dict().items():
        shape = tuple(t.shape)
        n = int(np.prod(shape)) if shape else 1
        leaf = name.rsplit(".", 1)[1]
        module = name[: -len(leaf)]
        if leaf == "num_batches_tracked":
            sd[name] = torch.zeros((), dtype=torch.int64)
            continue
        if name.startswith("pose_fc") or name.startswith("focal_length_fc"):
            b = 1.0 / np.sqrt(float(lay.feature_dim))
            lo, hi = -b, b
        elif len(shape) == 4:
            b = np.sqrt(6.0 / float(shape[1] * shape[2] * shape[3]))
            lo, hi = -b, b
        elif leaf == "weight":
            in_block = module.startswith("backbone.backbone.") and module.count(".") >= 4
            small = in_block and (module.endswith("." + last + ".") or module.endswith(".downsample.1."))
            lo, hi = (0.2, 0.5) if small else (0.5, 1.0)
        elif leaf in ("bias", "running_mean"):
            lo, hi = -0.1, 0.1
        elif leaf == "running_var":
            lo, hi = 0.5, 1.5
        else:
            raise ValueError(name)
        sd[name] = torch.from_numpy(uniform_stream(seed, name, n, lo, hi).reshape(shape))
    return sd


def gen_input(seed, tag, shape):
    return torch.from_numpy(uniform_stream(seed, "input:" + tag, int(np.prod(shape)), 0.0, 1.0).reshape(shape))


def run(model, x, dtype):
    m = model.to(dtype).eval()
    taps = []
    with torch.no_grad():
        out, feat = m(x.to(dtype), taps)
    return out, feat, taps


def sample_idx(n):
    step = max(1, n // N_SAMPLE)
    return np.arange(0, n, step, dtype=np.int64)[:N_SAMPLE]


def case(tag, model, lay, seed, shape, arrays, meta):
    sd = generated_state_dict(model, lay, seed)
    model.load_state_dict(sd, strict=True)
    x = gen_input(seed, tag, shape)
    meta[tag] = {"seed": seed, "input_shape": list(shape), "block": lay.block, "layers": lay.layers,
                 "widths": lay.widths, "stem": lay.stem}
    for dtype, dn in ((torch.float32, "f32"), (torch.float64, "f64")):
        out, feat, taps = run(model, x, dtype)
        npd = np.float32 if dn == "f32" else np.float64
        arrays[f"{tag}/{dn}/outputs"] = out.numpy().astype(npd)
        arrays[f"{tag}/{dn}/features"] = feat.numpy().astype(npd)
        for li, t in enumerate(taps):
            flat = t.numpy().reshape(-1)
            idx = sample_idx(flat.size)
            arrays[f"{tag}/{dn}/layer{li + 1}/sample"] = flat[idx].astype(npd)
            f64 = flat.astype(np.float64)
            arrays[f"{tag}/{dn}/layer{li + 1}/stats"] = np.array(
                [f64.sum(), np.abs(f64).sum(), (f64 * f64).sum()], dtype=np.float64)
            arrays[f"{tag}/{dn}/layer{li + 1}/shape"] = np.array(t.shape, dtype=np.int64)
            print(f"{tag} {dn} layer{li + 1} shape={tuple(t.shape)} rms={np.sqrt((f64 * f64).mean()):.4f}",
                  file=sys.stderr)
        print(f"{tag} {dn} outputs[0]={out[0].numpy()}", file=sys.stderr)
    return sd


def main():
    torch.set_num_threads(2)
    torch.manual_seed(0)
    arrays, meta = {}, {}
    # Full-width ResNet-50 from torchvision itself; check the hand-built one
    # has exactly the same state-dict layout.
    full = torchvision_resnet50()
    built = built_net(r50())
    a = {k: tuple(v.shape) for k, v in full.state_dict().items()}
    b = {k: tuple(v.shape) for k, v in built.state_dict().items()}
    assert a == b, "hand-built layout differs from torchvision resnet50"
    case("r50_release", full, r50(), 1, (2, 6, 240, 320), arrays, meta)
    case("r50_cars", full, r50(), 2, (1, 6, 200, 300), arrays, meta)
    case("r50_pix3d", full, r50(), 3, (1, 6, 640, 640), arrays, meta)
    # Reduced width ResNet-50 (width / 16): also written by torch.save in the
    # FocalPose checkpoint layout, with the DataParallel `module.` prefix.
    small = built_net(r50(16))
    sd = case("r50_div16", small, r50(16), 4, (2, 6, 96, 128), arrays, meta)
    torch.save({"state_dict": {"module." + k: v for k, v in sd.items()}, "epoch": 7},
               os.path.join(OUT, "r50_div16.pth.tar"))
    # ResNet-18 layout, width / 8.
    case("r18_div8", built_net(r18(8)), r18(8), 5, (1, 6, 64, 96), arrays, meta)
    save_file(arrays, os.path.join(OUT, "golden.safetensors"))
    meta["versions"] = {"torch": torch.__version__, "torchvision": torchvision.__version__,
                        "numpy": np.__version__}
    meta["sample"] = f"flattened row-major, every max(1, n // {N_SAMPLE})-th element, first {N_SAMPLE}"
    meta["stats"] = "float64 [sum, sum |x|, sum x^2] of the whole activation"
    with open(os.path.join(OUT, "golden.json"), "w") as f:
        json.dump(meta, f, indent=1)


if __name__ == "__main__":
    main()
