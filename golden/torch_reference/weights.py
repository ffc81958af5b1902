"""FocalPose network in torch (SPEC 3) and the counter-based generated weights.

The network is torchvision's ResNet-50 v1.5 layout (torchvision's own
``Bottleneck`` blocks) with the 6-channel stem, children up to layer4, a
global average and the two heads ``pose_fc`` (9) and ``focal_length_fc`` (1),
under the checkpoint names ``backbone.backbone.N...``. ``width_divisor``
divides the stem and every stage width (the Rust ``ResNetConfig::scaled``).

The weights are generated element by element by the counter-based definition
documented in the Rust crate (``src/resnet/generate.rs``: splitmix64 over
``seed ^ fnv1a64(name)`` plus the element index, 24-bit dyadic uniform,
per-tensor ranges). When the resnet area's Python module
(``golden/resnet/gen_golden.py``) is present it is used instead of the local
copy of that definition, so the two cannot drift apart.
"""

import os
import sys

import numpy as np
import torch
from torch import nn
from torchvision.models.resnet import Bottleneck, resnet50

MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix64(x):
    """splitmix64 on a uint64 array (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def _fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def uniform_stream(seed: int, name: str, n: int, lo: float, hi: float) -> np.ndarray:
    """``n`` float32 values of the stream ``name`` uniform in ``[lo, hi)``."""
    key = _splitmix64(np.array([(seed ^ _fnv1a64(name.encode())) & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64))[0]
    with np.errstate(over="ignore"):
        idx = key + np.arange(n, dtype=np.uint64)
    u = (_splitmix64(idx) >> np.uint64(40)).astype(np.float64) / 16777216.0
    return (lo + (hi - lo) * u).astype(np.float32)


def _range_for(name, shape, last_bn):
    leaf = name.rsplit(".", 1)[-1]
    module = name[: len(name) - len(leaf)]
    if name.startswith("pose_fc") or name.startswith("focal_length_fc"):
        fan_in = shape[1] if len(shape) == 2 else 0
        fan_in = fan_in if fan_in else 2048
        b = 1.0 / np.sqrt(fan_in)
        return -b, b
    if len(shape) == 4:
        b = np.sqrt(6.0 / (shape[1] * shape[2] * shape[3]))
        return -b, b
    if leaf == "weight":
        return (0.2, 0.5) if module in last_bn else (0.5, 1.0)
    if leaf in ("bias", "running_mean"):
        return -0.1, 0.1
    if leaf == "running_var":
        return 0.5, 1.5
    return 0.0, 0.0


class FocalPoseNet(nn.Module):
    """Backbone + heads with the released checkpoint's parameter names."""

    def __init__(self, width_divisor: int = 1):
        super().__init__()
        d = max(1, int(width_divisor))
        stem = max(1, 64 // d)
        widths = [max(1, w // d) for w in (64, 128, 256, 512)]
        blocks = [3, 4, 6, 3]
        mods = [
            nn.Conv2d(6, stem, kernel_size=7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(stem),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(kernel_size=3, stride=2, padding=1),
        ]
        inplanes = stem
        for li, (planes, nb) in enumerate(zip(widths, blocks)):
            stride = 1 if li == 0 else 2
            layer = []
            for b in range(nb):
                s = stride if b == 0 else 1
                down = None
                if b == 0 and (s != 1 or inplanes != planes * 4):
                    down = nn.Sequential(
                        nn.Conv2d(inplanes, planes * 4, kernel_size=1, stride=s, bias=False),
                        nn.BatchNorm2d(planes * 4),
                    )
                layer.append(Bottleneck(inplanes, planes, stride=s, downsample=down))
                inplanes = planes * 4
            mods.append(nn.Sequential(*layer))
        self.backbone = nn.Module()
        self.backbone.backbone = nn.Sequential(*mods)
        self.n_features = inplanes
        self.pose_fc = nn.Linear(inplanes, 9, bias=True)
        self.focal_length_fc = nn.Linear(inplanes, 1, bias=True)
        self.blocks = blocks
        self.eval()

    def last_bn_modules(self):
        v = []
        for li, nb in enumerate(self.blocks):
            for b in range(nb):
                p = f"backbone.backbone.{li + 4}.{b}."
                v += [p + "bn3.", p + "downsample.1."]
        return v


def check_layout_matches_torchvision():
    """The full-width net has exactly torchvision resnet50's backbone tensors."""
    tv = resnet50(weights=None)
    tv_sd = {k: v.shape for k, v in nn.Sequential(*list(tv.children())[:-2]).state_dict().items()}
    ours = {k[len("backbone.backbone."):]: v.shape for k, v in FocalPoseNet(1).state_dict().items()
            if k.startswith("backbone.backbone.")}
    tv_sd["0.weight"] = torch.Size([64, 6, 7, 7])
    assert tv_sd == ours, "layout differs from torchvision resnet50"


def _external_generator():
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.path.join(here, "..", "resnet")
    if os.path.exists(os.path.join(path, "gen_golden.py")):
        sys.path.insert(0, path)
        try:
            import gen_golden  # noqa: F401  (the resnet area's module)
            if hasattr(gen_golden, "uniform_stream"):
                return gen_golden
        except Exception:
            return None
    return None


def generate_state_dict(net: FocalPoseNet, seed: int):
    """The generated state dict (float32 numpy arrays) for ``net``'s layout."""
    gen = _external_generator()
    stream = gen.uniform_stream if gen is not None else uniform_stream
    last_bn = net.last_bn_modules()
    out = {}
    for name, t in net.state_dict().items():
        shape = tuple(t.shape)
        n = int(np.prod(shape)) if shape else 1
        if name.endswith("num_batches_tracked"):
            out[name] = np.zeros(shape, dtype=np.int64)
            continue
        lo, hi = _range_for(name, shape, last_bn)
        out[name] = np.asarray(stream(seed, name, n, lo, hi), dtype=np.float32).reshape(shape)
    return out


def load_state_dict(net: FocalPoseNet, sd):
    """Load numpy/torch arrays (``module.`` prefix stripped) into ``net``."""
    clean = {}
    for k, v in sd.items():
        k = k[len("module."):] if k.startswith("module.") else k
        clean[k] = torch.as_tensor(np.asarray(v)) if not torch.is_tensor(v) else v
    net.load_state_dict(clean, strict=True)
    return net


def load_weights_file(net: FocalPoseNet, path: str):
    """Load ``.safetensors`` or a released ``checkpoint.pth.tar``."""
    if path.endswith(".safetensors"):
        from safetensors.numpy import load_file
        return load_state_dict(net, load_file(path))
    ck = torch.load(path, map_location="cpu", weights_only=True)
    return load_state_dict(net, ck.get("state_dict", ck))


def save_weights_safetensors(sd, path):
    """Write a generated state dict (float32 tensors, int64 counters)."""
    from safetensors.numpy import save_file
    save_file({k: np.ascontiguousarray(v) for k, v in sd.items()}, path)


#: Scale applied to the head weights by :func:`temper_heads` (a power of two,
#: so the scaling is exact in float32).
HEAD_SCALE = 0.125


def temper_heads(sd):
    """Make untrained generated weights give a well-conditioned loop: the
    head weights are multiplied by ``HEAD_SCALE`` and the biases set to the
    identity update (``pose_fc.bias = [1,0,0, 0,1,0, 0,0,1]``: a1 = e1,
    a2 = e2, vx = vy = 0, vz = 1; ``focal_length_fc.bias = 0``), so every
    iteration moves the pose and focal a little (by the network's
    image-dependent output) instead of collapsing the depth. The Rust tests
    apply the same transform to ``generate_weights``."""
    sd = dict(sd)
    sd["pose_fc.weight"] = (sd["pose_fc.weight"] * np.float32(HEAD_SCALE)).astype(np.float32)
    sd["focal_length_fc.weight"] = (sd["focal_length_fc.weight"] * np.float32(HEAD_SCALE)).astype(np.float32)
    sd["pose_fc.bias"] = np.array([1, 0, 0, 0, 1, 0, 0, 0, 1], dtype=np.float32)
    sd["focal_length_fc.bias"] = np.zeros(1, dtype=np.float32)
    return sd


def demo_heads(sd):
    """The demo's transform (``src/demo.rs`` ``demo_weights``), in float32:
    head weights times 1e-3, ``pose_fc.bias = identity + 1e-3 * bias``,
    ``focal_length_fc.bias *= 1e-3``."""
    sd = dict(sd)
    k = np.float32(1e-3)
    ident = np.array([1, 0, 0, 0, 1, 0, 0, 0, 1], dtype=np.float32)
    sd["pose_fc.weight"] = (sd["pose_fc.weight"] * k).astype(np.float32)
    sd["pose_fc.bias"] = (ident + (sd["pose_fc.bias"] * k).astype(np.float32)).astype(np.float32)
    sd["focal_length_fc.weight"] = (sd["focal_length_fc.weight"] * k).astype(np.float32)
    sd["focal_length_fc.bias"] = (sd["focal_length_fc.bias"] * k).astype(np.float32)
    return sd


def visible_heads(sd):
    """The released-predictor cases' transform (golden/released/predictor.py):
    :func:`temper_heads` with the focal head's generated weights kept as
    they are (scale 1, so its update is eight times the tempered one: about
    1 % of the focal length per iteration instead of 0.1 %); the pose head
    x ``HEAD_SCALE`` and both biases the identity update as there."""
    sd = dict(sd)
    focal = sd["focal_length_fc.weight"]
    sd = temper_heads(sd)
    sd["focal_length_fc.weight"] = focal
    return sd


def transform_heads(sd, kind="tempered"):
    """``"tempered"`` (:func:`temper_heads`), ``"visible"``
    (:func:`visible_heads`) or ``"demo"`` (:func:`demo_heads`)."""
    if kind == "demo":
        return demo_heads(sd)
    if kind == "visible":
        return visible_heads(sd)
    if kind == "tempered":
        return temper_heads(sd)
    raise ValueError(f"unknown weights transform {kind!r}")
