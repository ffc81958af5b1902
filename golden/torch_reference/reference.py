"""PyTorch reference of the FocalPose loop (SPEC 4, switches of SPEC 1).

Written from the SPEC and from reading the released code's behaviour
(ponimatkin/focalpose, ylabbe/cosypose); no code is copied. Every stage uses
torch / torchvision operations in the released code's operation order:
robust projection ``(K @ TCO[:3]) @ [p, 1]`` with depth clamped to >= 0.1,
DeepIM crop boxes, ``get_K_crop_resize``, ``torchvision.ops.roi_align``
(sampling_ratio 4, aligned=False), the ResNet-50 of ``weights.py``, the
focal update ``exp(vf) * f`` and the image-space pose update with the
ortho6d rotation.

The renderer is NOT re-implemented: :class:`DumpRenderer` returns, at each
call, the render the Rust oracle recorded in its dump for that iteration, so
every other stage is compared cleanly.

:class:`TorchPosePredictor` exposes the released ``PosePredictor`` method
names (``crop_inputs``, ``net_forward``, ``update_camera_matrix``,
``update_pose``, ``renderer.render``, ``forward``) so that ``hook.py`` can be
tested on it. :func:`run_reference` drives it for one case and writes a dump
under exactly the Rust names (``docs/dumps.md``).
"""

import json
import os
import sys
from collections import OrderedDict

import numpy as np
import torch
import torchvision
from torch import nn

try:
    from .weights import FocalPoseNet, generate_state_dict, load_state_dict, load_weights_file, transform_heads
except ImportError:  # run from this folder
    from weights import FocalPoseNet, generate_state_dict, load_state_dict, load_weights_file, transform_heads

TORCH_CRATE_VERSION = "torch-reference-1"


# ---------------------------------------------------------------- dumps
class Dump:
    """An ordered set of named arrays plus the ``focalpose`` metadata."""

    def __init__(self, meta=None):
        self.tensors = OrderedDict()
        self.meta = dict(meta or {})

    def push(self, name, value):
        if torch.is_tensor(value):
            value = value.detach().cpu().numpy()
        self.tensors[name] = np.ascontiguousarray(value)

    def save(self, path, keep=None):
        """Write a safetensors file; ``keep(name) -> bool`` selects tensors."""
        from safetensors.numpy import save_file
        names = [n for n in self.tensors if keep is None or keep(n)]
        meta = dict(self.meta)
        meta["order"] = names
        save_file({n: self.tensors[n] for n in names}, path,
                  metadata={"focalpose": json.dumps(meta)})


def read_dump(path):
    """Read a dump: (OrderedDict name -> numpy array, metadata dict)."""
    from safetensors import safe_open
    with safe_open(path, framework="numpy") as f:
        meta = json.loads((f.metadata() or {}).get("focalpose", "{}"))
        names = meta.get("order") or list(f.keys())
        out = OrderedDict((n, f.get_tensor(n)) for n in names)
    return out, meta


# ---------------------------------------------------------------- mesh points
def load_obj_vertices(path):
    """Vertex positions of an OBJ in the order the Rust mesh loader gets
    them from ``tobj`` (triangulate, single_index): models in file order (a
    new model starts at ``o``/``g``, or at ``usemtl`` with another material,
    once the current one has faces); within a model a vertex is appended at
    the first appearance of its (v, vt, vn) index tuple while walking the
    faces in file order, polygons fanned (a, b, c), (a, c, d), ...

    Positions are rounded to float32 like ``tobj`` stores them (the Rust
    oracle's mesh points are those f32 values, widened exactly to f64)."""
    pos, out = [], []
    seen, faces, mat = {}, 0, None

    def new_model():
        nonlocal seen, faces
        seen, faces = {}, 0

    with open(path) as f:
        for line in f:
            p = line.split()
            if not p:
                continue
            if p[0] == "v":
                pos.append([float(x) for x in p[1:4]])
            elif p[0] in ("o", "g"):
                if faces:
                    new_model()
            elif p[0] == "usemtl" and len(p) > 1:
                if p[1] != mat and faces:
                    new_model()
                mat = p[1]
            elif p[0] == "f":
                keys = []
                for c in p[1:]:
                    parts = c.split("/")
                    idx = []
                    for s_ in parts:
                        if s_ == "":
                            idx.append(None)
                            continue
                        k = int(s_)
                        idx.append(k - 1 if k > 0 else len(pos) + k)
                    while len(idx) < 3:
                        idx.append(None)
                    keys.append(tuple(idx))
                faces += 1
                for i in range(1, len(keys) - 1):
                    for k in (keys[0], keys[i], keys[i + 1]):
                        if k not in seen:
                            seen[k] = len(out)
                            out.append(pos[k[0]])
    return np.asarray(out, dtype=np.float32).astype(np.float64)


def crop_points(vertices, profile):
    """Points used for crop boxes: all vertices (paper) or the release subset
    ``RandomState(0).choice(N, min(N, 2000), replace=False)`` (SPEC 2)."""
    if profile == "release":
        n = len(vertices)
        idx = np.random.RandomState(0).choice(n, min(n, 2000), replace=False)
        return vertices[idx]
    return vertices


# ---------------------------------------------------------------- geometry
def project_points_robust(points, K, TCO, z_min=0.1):
    """``points`` B x N x 3 -> B x N x 2 (homogeneous depth clamped)."""
    b, n, _ = points.shape
    ph = torch.cat((points, torch.ones(b, n, 1, dtype=points.dtype, device=points.device)), dim=-1)
    P = K @ TCO[:, :3]
    suv = (P.unsqueeze(1) @ ph.unsqueeze(-1)).squeeze(-1)
    z = suv[..., -1].clone()
    suv[..., -1] = torch.max(torch.ones_like(z) * z_min, z)
    suv = suv / suv[..., [-1]]
    return suv[..., :2]


def boxes_from_uv(uv):
    return torch.cat((uv[..., [0]].min(dim=1)[0], uv[..., [1]].min(dim=1)[0],
                      uv[..., [0]].max(dim=1)[0], uv[..., [1]].max(dim=1)[0]), dim=1)


def deepim_boxes(center_uv, rend_boxes, r, lamb):
    """DeepIM crop box around the projected origin (SPEC 4.2); the observed
    box equals the render box."""
    xc = center_uv[:, 0, 0].unsqueeze(-1)
    yc = center_uv[:, 0, 1].unsqueeze(-1)
    l, u, rr, d = (rend_boxes[:, [i]] for i in range(4))
    xdist = torch.cat(((l - xc).abs(), (l - xc).abs(), (rr - xc).abs(), (rr - xc).abs()), 1).max(dim=1)[0]
    ydist = torch.cat(((u - yc).abs(), (u - yc).abs(), (d - yc).abs(), (d - yc).abs()), 1).max(dim=1)[0]
    width = torch.max(xdist, ydist * r) * 2 * lamb
    height = torch.max(xdist / r, ydist) * 2 * lamb
    xc, yc = xc.squeeze(-1), yc.squeeze(-1)
    return torch.stack((xc - width / 2, yc - height / 2, xc + width / 2, yc + height / 2), dim=1)


def get_K_crop_resize(K, boxes, net_h, net_w):
    """Crop-and-resize intrinsics in the cosypose operation order (SPEC 4.3)."""
    new_K = K.clone()
    fw = torch.tensor(float(net_w), dtype=K.dtype, device=K.device)
    fh = torch.tensor(float(net_h), dtype=K.dtype, device=K.device)
    cw = boxes[:, 2] - boxes[:, 0]
    ch = boxes[:, 3] - boxes[:, 1]
    cj = (boxes[:, 0] + boxes[:, 2]) / 2
    ci = (boxes[:, 1] + boxes[:, 3]) / 2
    cx = K[:, 0, 2] + (cw - 1) / 2 - cj
    cy = K[:, 1, 2] + (ch - 1) / 2 - ci
    dx = cx - (cw - 1) / 2
    dy = cy - (ch - 1) / 2
    sx = fw / cw
    sy = fh / ch
    new_K[:, 0, 0] = sx * K[:, 0, 0]
    new_K[:, 1, 1] = sy * K[:, 1, 1]
    new_K[:, 0, 2] = (fw - 1) / 2 + sx * dx
    new_K[:, 1, 2] = (fh - 1) / 2 + sy * dy
    return new_K


def rotation_from_ortho6d(a):
    """Gram-Schmidt of (a1, a2) -> columns (e1, e2, e3), no epsilon."""
    x = a[..., 0:3] / torch.norm(a[..., 0:3], p=2, dim=-1, keepdim=True)
    z = torch.cross(x, a[..., 3:6], dim=-1)
    z = z / torch.norm(z, p=2, dim=-1, keepdim=True)
    y = torch.cross(z, x, dim=-1)
    return torch.stack((x, y, z), -1)


def apply_imagespace_update(TCO, K_crop, vxvyvz, dR):
    """Eqs. 4-7: z' = vz z, x' = (vx/fx + x/z) z', R' = dR R."""
    out = TCO.clone()
    z = TCO[:, 2, [3]]
    zt = vxvyvz[:, [2]] * z
    fxfy = K_crop[:, [0, 1], [0, 1]]
    out[:, 2, 3] = zt.flatten()
    out[:, :2, 3] = ((vxvyvz[:, :2] / fxfy) + (TCO[:, :2, 3] / z.repeat(1, 2))) * zt.repeat(1, 2)
    out[:, :3, :3] = dR @ TCO[:, :3, :3]
    return out


def init_theta(cfg, box, k_given, image_hw, points, dtype, device):
    """theta^0 (SPEC 4.1): K0 with f0 and the configured principal point, TCO
    identity/fixed depth (paper) or z-up with auto-depth (release)."""
    h, w = image_hw
    if cfg["init_principal_point"] == "given_k":
        cx, cy = k_given[2], k_given[3]
    else:
        cx, cy = w / 2.0, h / 2.0
    f0 = cfg["f0"]
    K = torch.tensor([[[f0, 0, cx], [0, f0, cy], [0, 0, 1]]], dtype=dtype, device=device)
    boxes = torch.tensor([box], dtype=dtype, device=device)
    fxfy = K[:, [0, 1], [0, 1]]
    cxcy = K[:, [0, 1], [2, 2]]
    centers = (boxes[:, [0, 1]] + boxes[:, [2, 3]]) / 2
    TCO = torch.eye(4, dtype=dtype, device=device).unsqueeze(0)
    if cfg["init_rotation"] == "z_up":
        TCO[0, :3, :3] = torch.tensor([[0, 1, 0], [0, 0, -1], [-1, 0, 0]], dtype=dtype)
    depth = cfg["init_depth"]
    z_guess = 1.0 if depth == "auto" else float(depth["fixed"])
    TCO[:, :2, 3] = ((centers - cxcy) * z_guess) / fxfy
    TCO[:, 2, 3] = z_guess
    if depth == "auto":
        pts = torch.as_tensor(points, dtype=dtype, device=device).unsqueeze(0)
        C = (TCO[:, None, :3, :3] @ pts.unsqueeze(-1) + TCO[:, None, :3, [-1]]).squeeze(-1)
        dX = C[:, :, 0].max(dim=1).values - C[:, :, 0].min(dim=1).values
        dY = C[:, :, 1].max(dim=1).values - C[:, :, 1].min(dim=1).values
        bdx = (boxes[:, 2] - boxes[:, 0]) + 1
        bdy = (boxes[:, 3] - boxes[:, 1]) + 1
        z = ((fxfy[:, 1] * dY / bdy).unsqueeze(1) + (fxfy[:, 0] * dX / bdx).unsqueeze(1)) / 2
        TCO[:, :2, 3] = ((centers - cxcy) * z) / fxfy
        TCO[:, 2, 3] = z.flatten()
    return TCO, K


# ---------------------------------------------------------------- renderer
class DumpRenderer:
    """Stands in for the released renderer: the n-th ``render`` call returns
    the Rust dump's ``iter{n:02}/render`` as float ``u8 / 255`` (B x 3 x H x W),
    like the released batch renderer's output."""

    def __init__(self, rust_tensors, dtype, device):
        self.t = rust_tensors
        self.dtype = dtype
        self.device = device
        self.calls = 0

    def render(self, obj_infos, TCO, K, resolution):
        self.calls += 1
        name = f"iter{self.calls:02d}/render"
        if name not in self.t:
            raise KeyError(f"the Rust dump has no '{name}' (run it with --dump-level images or full)")
        r = torch.as_tensor(self.t[name].astype(np.float64), device=self.device).to(self.dtype)
        if tuple(r.shape[1:]) != tuple(resolution):
            raise ValueError(f"{name} has shape {r.shape}, expected 3x{resolution}")
        return (r / 255).unsqueeze(0)


# ---------------------------------------------------------------- predictor
class TorchPosePredictor(nn.Module):
    """The loop's stages with the released ``PosePredictor`` method names.

    ``points``: the crop points (1 x N x 3); ``aspect``: r of SPEC 4.2;
    ``aligned``: roi_align's flag (False is the spec; True is the deliberate
    perturbation used to test ``compare``)."""

    def __init__(self, net, renderer, points, render_size, aspect, lamb=1.4, aligned=False):
        super().__init__()
        self.backbone = net.backbone
        self.pose_fc = net.pose_fc
        self.focal_length_fc = net.focal_length_fc
        self.heads = {"pose": self.pose_fc, "focal_length": self.focal_length_fc}
        self.renderer = renderer
        self.points = points
        self.render_size = render_size
        self.aspect = aspect
        self.lamb = lamb
        self.aligned = aligned
        self.record = None  # dict filled with intermediates when not None

    def crop_inputs(self, images, K, TCO, labels):
        b = images.shape[0]
        pts = self.points.expand(b, -1, -1)
        uv = project_points_robust(pts, K, TCO)
        boxes_rend = boxes_from_uv(uv)
        center = project_points_robust(torch.zeros(b, 1, 3, dtype=K.dtype, device=K.device), K, TCO)
        boxes_crop = deepim_boxes(center, boxes_rend, self.aspect, self.lamb)
        rois = torch.cat((torch.arange(b, dtype=K.dtype, device=K.device).unsqueeze(1), boxes_crop), dim=1)
        crops = torchvision.ops.roi_align(images, rois, output_size=self.render_size,
                                          spatial_scale=1.0, sampling_ratio=4, aligned=self.aligned)
        K_crop = get_K_crop_resize(K.clone(), boxes_crop, *self.render_size)
        if self.record is not None:
            self.record.setdefault("points_uv", uv)
        return crops, K_crop, boxes_rend, boxes_crop

    def net_forward(self, x):
        h = x
        for i, m in enumerate(self.backbone.backbone):
            h = m(h)
            if self.record is not None and i >= 4:
                self.record[f"net/layer{i - 3}"] = h[0]
        feats = h.flatten(2).mean(dim=-1)
        if self.record is not None:
            self.record["features"] = feats
        return {k: head(feats) for k, head in self.heads.items()}

    @staticmethod
    def update_camera_matrix(K, focal_length_update):
        K2 = K.clone()
        e = torch.exp(focal_length_update.squeeze(-1))
        K2[:, 0, 0] = e * K[:, 0, 0]
        K2[:, 1, 1] = e * K[:, 1, 1]
        return K2

    def update_pose(self, TCO, K_crop, pose_outputs):
        dR = rotation_from_ortho6d(pose_outputs[:, 0:6])
        return apply_imagespace_update(TCO, K_crop, pose_outputs[:, 6:9], dR)

    def forward(self, images, K, labels, TCO, n_iterations=1, update_focal_length=False, on_iteration=None):
        """The released forward: K_input stays the given K for all
        ``n_iterations`` (the release's non-propagated focal)."""
        outputs = {}
        TCO_input, K_input = TCO, K
        for n in range(n_iterations):
            rec = {} if on_iteration is not None else None
            self.record = rec
            crops, K_crop_in, boxes_rend, boxes_crop = self.crop_inputs(images, K_input, TCO_input, labels)
            renders = self.renderer.render(obj_infos=[dict(name=l) for l in labels], TCO=TCO_input,
                                           K=K_crop_in, resolution=self.render_size)
            x = torch.cat((crops, renders), dim=1)
            mo = self.net_forward(x)
            self.record = None
            if update_focal_length:
                K_output = self.update_camera_matrix(K_input, mo["focal_length"])
                _, K_crop_out, _, boxes_crop_out = self.crop_inputs(images, K_output, TCO_input, labels)
            else:
                K_output, K_crop_out, boxes_crop_out = K_input, K_crop_in, boxes_crop
            TCO_output = self.update_pose(TCO_input, K_crop_out, mo["pose"])
            it = dict(TCO_input=TCO_input, TCO_output=TCO_output, K_crop_input=K_crop_in,
                      K_crop_output=K_crop_out, K_input=K_input, K_output=K_output, model_outputs=mo,
                      boxes_rend=boxes_rend, boxes_crop=boxes_crop)
            outputs[f"iteration={n + 1}"] = it
            if on_iteration is not None:
                rec.update(crop=crops, render=renders, net_input=x, boxes_crop_out=boxes_crop_out)
                on_iteration(it, rec)
            TCO_input = TCO_output
        return outputs


# ---------------------------------------------------------------- the loop
def run_reference(case, rust_dump_path, dtype=torch.float32, device="cpu", perturb=None, taps=True):
    """Run the loop for ``case`` (dict: image, mesh, box, K, coarse, refiner,
    width_divisor) with renders from the Rust dump; returns a :class:`Dump`.
    ``coarse``/``refiner``: a weights file, or an int seed of the generator
    (heads transformed by :func:`weights.transform_heads` with
    ``case["weights"]``: ``"tempered"`` (default) or ``"demo"``).

    ``perturb``: None, ``"aligned"`` (roi_align aligned=True) or
    ``"no_focal_propagation"`` (refiners crop with the coarse K)."""
    from PIL import Image

    if str(device).startswith("cuda"):
        # the comparison setting of issue 8: no TF32, deterministic kernels
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
        torch.backends.cudnn.benchmark = False
        torch.use_deterministic_algorithms(True)
    rust, rmeta = read_dump(rust_dump_path)
    cfg = rmeta["config"]
    profile = cfg["profile"]
    net_h, net_w = cfg["net_h"], cfg["net_w"]
    img = np.asarray(Image.open(case["image"]).convert("RGB"))
    h, w = img.shape[:2]
    image = (torch.as_tensor(img.transpose(2, 0, 1).copy(), device=device).to(dtype) / 255).unsqueeze(0)
    verts = load_obj_vertices(case["mesh"])
    pts_crop = torch.as_tensor(crop_points(verts, profile), device=device).to(dtype).unsqueeze(0)
    r = net_w / net_h if cfg["crop_aspect"] == "net_input" else max(h, w) / min(h, w)

    nets = {}
    for stage in ("coarse", "refiner"):
        src = case[stage]
        if case.get("arch", "resnet50") == "resnet18":
            # the trained small networks (golden/train/model.py layout)
            sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "train"))
            from model import FocalPoseNet as BasicNet
            net = BasicNet(case.get("width_divisor", 1))
            from safetensors.torch import load_file as load_st
            sd = load_st(src)
            missing, extra = net.load_state_dict(sd, strict=False)
            assert not extra and all(k.endswith("num_batches_tracked") for k in missing), (missing, extra)
            nets[stage] = net.to(device=device, dtype=dtype).eval()
            continue
        net = FocalPoseNet(case.get("width_divisor", 1))
        if isinstance(src, int):
            load_state_dict(net, transform_heads(generate_state_dict(net, src), case.get("weights", "tempered")))
        else:
            load_weights_file(net, src)
        nets[stage] = net.to(device=device, dtype=dtype).eval()
    renderer = DumpRenderer(rust, dtype, device)
    preds = {s: TorchPosePredictor(n, renderer, pts_crop, (net_h, net_w), r,
                                   lamb=cfg["lambda"], aligned=(perturb == "aligned"))
             for s, n in nets.items()}

    d = Dump({"crate_version": TORCH_CRATE_VERSION, "profile": profile, "config": cfg,
              "dtype": "F32" if dtype == torch.float32 else "F64",
              "producer": "golden/torch_reference/reference.py", "device": str(device),
              "torch": torch.__version__, "torchvision": torchvision.__version__,
              "perturbation": perturb or "none"})
    TCO, K = init_theta(cfg, case["box"], case["K"], (h, w), verts, dtype, device)
    d.push("init/TCO", TCO[0])
    d.push("init/K", K[0])
    counter = [0]

    def record(it, rec):
        counter[0] += 1
        p = f"iter{counter[0]:02d}"
        d.push(f"{p}/TCO_in", it["TCO_input"][0])
        d.push(f"{p}/K_in", it["K_input"][0])
        d.push(f"{p}/points_uv", rec["points_uv"][0])
        d.push(f"{p}/box_render", it["boxes_rend"][0])
        d.push(f"{p}/box_crop", it["boxes_crop"][0])
        d.push(f"{p}/K_crop_in", it["K_crop_input"][0])
        d.push(f"{p}/crop", rec["crop"][0])
        d.push(f"{p}/render", rust[f"{p}/render"])
        d.push(f"{p}/net_input", rec["net_input"][0])
        if taps:
            for l in range(1, 5):
                d.push(f"{p}/net/layer{l}", rec[f"net/layer{l}"])
        d.push(f"{p}/features", rec["features"])
        mo = it["model_outputs"]
        d.push(f"{p}/outputs", torch.cat((mo["pose"][0], mo["focal_length"][0])))
        d.push(f"{p}/K_out", it["K_output"][0])
        d.push(f"{p}/box_crop_out", rec["boxes_crop_out"][0])
        d.push(f"{p}/K_crop_out", it["K_crop_output"][0])
        d.push(f"{p}/TCO_out", it["TCO_output"][0])

    labels = ["obj"]
    propagated = cfg["focal_propagation"] == "propagated" and perturb != "no_focal_propagation"
    with torch.no_grad():
        for _ in range(cfg["n_coarse"]):
            o = preds["coarse"](image, K, labels, TCO, 1, True, on_iteration=record)["iteration=1"]
            TCO, K = o["TCO_output"], o["K_output"]
        if cfg["n_refiner"] > 0:
            if propagated:
                for _ in range(cfg["n_refiner"]):
                    o = preds["refiner"](image, K, labels, TCO, 1, True, on_iteration=record)["iteration=1"]
                    TCO, K = o["TCO_output"], o["K_output"]
            else:
                out = preds["refiner"](image, K, labels, TCO, cfg["n_refiner"], True, on_iteration=record)
                o = out[f"iteration={cfg['n_refiner']}"]
                TCO, K = o["TCO_output"], o["K_output"]
    d.push("final/TCO", TCO[0])
    d.push("final/K", K[0])
    return d
