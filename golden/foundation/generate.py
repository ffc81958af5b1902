"""Golden generator for the geometry foundation (SPEC 2, 4.1-4.5, 5, 7).

Every stage is computed with torch / torchvision / numpy operations written
the way the released FocalPose / cosypose code composes them (same operation
order, batched exactly like the release), in torch float32 and float64.
The float64 variants run the same operations without the release's `.float()`
casts. Inputs are random (fixed seeds) plus the edge cases listed in issue 2.

Run from the repository root:  /work/venv/py/bin/python golden/foundation/generate.py
Writes golden/foundation/*.safetensors (and nprandom.json).
"""

import hashlib
import json
import math
import os

import numpy as np
import torch
import torchvision
from safetensors.torch import save_file

OUT = os.path.dirname(os.path.abspath(__file__))
torch.set_num_threads(1)

DT = {"f32": torch.float32, "f64": torch.float64}


# ---------------------------------------------------------------- inputs
def rand_rotation(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=1,
    ).reshape(n, 3, 3)
    return R


def axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def rand_K(rng, n, hw=(640, 640)):
    f = np.exp(rng.uniform(math.log(50), math.log(5000), size=n))
    aniso = np.where(rng.uniform(size=n) < 0.3, rng.uniform(0.7, 1.4, size=n), 1.0)
    K = np.zeros((n, 3, 3))
    K[:, 0, 0] = f
    K[:, 1, 1] = f * aniso
    K[:, 0, 2] = hw[1] / 2 + rng.uniform(-30, 30, size=n)
    K[:, 1, 2] = hw[0] / 2 + rng.uniform(-30, 30, size=n)
    K[:, 2, 2] = 1
    return K


def rand_poses(rng, n, behind_frac=0.0):
    R = rand_rotation(rng, n)
    # rotations near 180 degrees for a few cases
    for i in range(0, n, 17):
        R[i] = axis_angle(rng.normal(size=3), math.pi - 10 ** rng.uniform(-7, -2))
    z = np.exp(rng.uniform(math.log(0.05), math.log(50), size=n))
    t = np.stack([rng.uniform(-0.3, 0.3, size=n) * z, rng.uniform(-0.3, 0.3, size=n) * z, z], axis=1)
    nb = int(n * behind_frac)
    if nb:
        t[:nb, 2] = rng.uniform(-0.3, 0.12, size=nb)  # straddle / behind the 0.1 clamp
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1
    return T


def rand_points(rng, n, npts, scale=None):
    if scale is None:
        scale = np.exp(rng.uniform(math.log(0.02), math.log(1.0), size=(n, 1, 1)))
    return rng.uniform(-1, 1, size=(n, npts, 3)) * scale


def t(x, dt):
    return torch.as_tensor(np.asarray(x)).to(DT[dt])


# ------------------------------------------- release ops (own translation)
def transform_pts(T, pts):
    # R @ p + t, batched like the release's transform_pts
    return (T[:, None, :3, :3] @ pts.unsqueeze(-1) + T[:, None, :3, [-1]]).squeeze(-1)


def project(points, K, TCO, robust, z_min=0.1):
    bsz, n = points.shape[:2]
    ph = torch.cat((points, torch.ones(bsz, n, 1, dtype=points.dtype)), dim=-1)
    P = K @ TCO[:, :3]
    suv = (P.unsqueeze(1) @ ph.unsqueeze(-1)).squeeze(-1)
    if robust:
        z = suv[..., -1].clone()
        suv[..., -1] = torch.max(torch.ones_like(z) * z_min, z)
    suv = suv / suv[..., [-1]]
    return suv[..., :2]


def boxes_from_uv(uv):
    x1 = uv[..., [0]].min(dim=1)[0]
    y1 = uv[..., [1]].min(dim=1)[0]
    x2 = uv[..., [0]].max(dim=1)[0]
    y2 = uv[..., [1]].max(dim=1)[0]
    return torch.cat((x1, y1, x2, y2), dim=1)


def deepim_boxes(center_uv, obs, rend, lamb, r):
    xc = center_uv[..., 0, 0].unsqueeze(-1)
    yc = center_uv[..., 0, 1].unsqueeze(-1)
    xd = torch.cat(((obs[:, [0]] - xc).abs(), (rend[:, [0]] - xc).abs(),
                    (obs[:, [2]] - xc).abs(), (rend[:, [2]] - xc).abs()), dim=1).max(dim=1)[0]
    yd = torch.cat(((obs[:, [1]] - yc).abs(), (rend[:, [1]] - yc).abs(),
                    (obs[:, [3]] - yc).abs(), (rend[:, [3]] - yc).abs()), dim=1).max(dim=1)[0]
    width = torch.max(xd, yd * r) * 2 * lamb
    height = torch.max(xd / r, yd) * 2 * lamb
    xc, yc = xc.squeeze(-1), yc.squeeze(-1)
    return torch.stack((xc - width / 2, yc - height / 2, xc + width / 2, yc + height / 2), dim=1)


def crop_box(K, TCO, pts, lamb, r):
    uv = project(pts, K, TCO, robust=True)
    rend = boxes_from_uv(uv)
    c = project(torch.zeros(K.shape[0], 1, 3, dtype=K.dtype), K, TCO, robust=True)
    return rend, c[:, 0], deepim_boxes(c, rend, rend, lamb, r)


def k_crop_resize(K, boxes, crop_resize):
    # get_K_crop_resize op order; dtype kept (the release casts to float32)
    new_K = K.clone()
    cr = torch.tensor(crop_resize, dtype=K.dtype)
    fw, fh = max(cr), min(cr)
    cw = boxes[:, 2] - boxes[:, 0]
    ch = boxes[:, 3] - boxes[:, 1]
    cj = (boxes[:, 0] + boxes[:, 2]) / 2
    ci = (boxes[:, 1] + boxes[:, 3]) / 2
    cx = K[:, 0, 2] + (cw - 1) / 2 - cj
    cy = K[:, 1, 2] + (ch - 1) / 2 - ci
    center_x = (cw - 1) / 2
    center_y = (ch - 1) / 2
    dx = cx - center_x
    dy = cy - center_y
    sx = fw / cw
    sy = fh / ch
    new_K[:, 0, 0] = sx * K[:, 0, 0]
    new_K[:, 1, 1] = sy * K[:, 1, 1]
    new_K[:, 0, 2] = (fw - 1) / 2 + sx * dx
    new_K[:, 1, 2] = (fh - 1) / 2 + sy * dy
    return new_K


def ortho6d(p):
    x = p[..., 0:3] / torch.norm(p[..., 0:3], p=2, dim=-1, keepdim=True)
    z = torch.cross(x, p[..., 3:6], dim=-1)
    z = z / torch.norm(z, p=2, dim=-1, keepdim=True)
    y = torch.cross(z, x, dim=-1)
    return torch.stack((x, y, z), -1)


def apply_imagespace(TCO, K, v, dR):
    out = TCO.clone()
    zsrc = TCO[:, 2, [3]]
    ztgt = v[:, [2]] * zsrc
    fxfy = K[:, [0, 1], [0, 1]]
    out[:, 2, 3] = ztgt.flatten()
    out[:, :2, 3] = ((v[:, :2] / fxfy) + (TCO[:, :2, 3] / zsrc.repeat(1, 2))) * ztgt.repeat(1, 2)
    out[:, :3, :3] = dR @ TCO[:, :3, :3]
    return out


def update_K(K, vf):
    Ku = K.clone()
    e = torch.exp(vf.squeeze(-1))
    Ku[:, 0, 0] = e * K[:, 0, 0]
    Ku[:, 1, 1] = torch.exp(vf.squeeze(-1)) * K[:, 1, 1]
    return Ku


def init_zup_autodepth(boxes, pts, K):
    bsz = boxes.shape[0]
    fxfy = K[:, [0, 1], [0, 1]]
    cxcy = K[:, [0, 1], [2, 2]]
    TCO = torch.tensor([[0, 1, 0, 0], [0, 0, -1, 0], [-1, 0, 0, 1.0], [0, 0, 0, 1]]).to(K.dtype).repeat(bsz, 1, 1)
    c = (boxes[:, [0, 1]] + boxes[:, [2, 3]]) / 2
    TCO[:, :2, 3] = ((c - cxcy) * 1.0) / fxfy
    C = transform_pts(TCO, pts)
    dX = C[:, :, 0].max(dim=1).values - C[:, :, 0].min(dim=1).values
    dY = C[:, :, 1].max(dim=1).values - C[:, :, 1].min(dim=1).values
    bdx = (boxes[:, 2] - boxes[:, 0]) + 1
    bdy = (boxes[:, 3] - boxes[:, 1]) + 1
    z = ((fxfy[:, 1] * dY / bdy).unsqueeze(1) + (fxfy[:, 0] * dX / bdx).unsqueeze(1)) / 2
    TCO[:, :2, 3] = ((c - cxcy) * z) / fxfy
    TCO[:, 2, 3] = z.flatten()
    return TCO


def init_paper(boxes, K, z0=1.0):
    bsz = boxes.shape[0]
    c = (boxes[:, [0, 1]] + boxes[:, [2, 3]]) / 2
    z = torch.as_tensor([z0, z0]).mean().unsqueeze(0).unsqueeze(0).repeat(bsz, 1).to(K.dtype)
    fxfy = K[:, [0, 1], [0, 1]]
    cxcy = K[:, [0, 1], [2, 2]]
    TCO = torch.eye(4, dtype=K.dtype).repeat(bsz, 1, 1)
    TCO[:, :2, 3] = ((c - cxcy) * z) / fxfy
    TCO[:, 2, 3] = z.flatten()
    return TCO


# ----------------------------------------------------------------- stages
def stage_projection():
    rng = np.random.default_rng(1)
    B, N = 256, 32
    K = rand_K(rng, B)
    T = rand_poses(rng, B, behind_frac=0.1)
    P = rand_points(rng, B, N)
    out = {"K": t(K, "f64"), "TCO": t(T, "f64"), "points": t(P, "f64")}
    for dt in DT:
        Kd, Td, Pd = t(K, dt), t(T, dt), t(P, dt)
        uvr = project(Pd, Kd, Td, robust=True)
        uvp = project(Pd, Kd, Td, robust=False)
        z = transform_pts(Td, Pd)[..., 2]
        out[f"{dt}/uv_robust"] = uvr
        out[f"{dt}/uv_plain"] = uvp
        out[f"{dt}/front"] = (z > 0).all(dim=1).to(torch.uint8)
        out[f"{dt}/box"] = boxes_from_uv(uvr)
        out[f"{dt}/cam"] = transform_pts(Td, Pd)
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/projection.safetensors")


def stage_init():
    rng = np.random.default_rng(2)
    B, N = 256, 32
    hw = np.array([(640, 640) if i % 2 == 0 else (200, 300) for i in range(B)], dtype=np.float64)
    Kg = np.zeros((B, 3, 3))
    f = np.exp(rng.uniform(math.log(50), math.log(5000), size=B))
    Kg[:, 0, 0] = f
    Kg[:, 1, 1] = f
    Kg[:, 0, 2] = hw[:, 1] / 2 + rng.uniform(-5, 5, size=B)
    Kg[:, 1, 2] = hw[:, 0] / 2 + rng.uniform(-5, 5, size=B)
    Kg[:, 2, 2] = 1
    x1 = rng.uniform(-50, hw[:, 1] * 0.8)
    y1 = rng.uniform(-50, hw[:, 0] * 0.8)
    w = np.exp(rng.uniform(math.log(0.5), math.log(400), size=B))
    h = np.exp(rng.uniform(math.log(0.5), math.log(400), size=B))
    boxes = np.stack([x1, y1, x1 + w, y1 + h], axis=1)
    P = rand_points(rng, B, N)
    out = {"K_given": t(Kg, "f64"), "boxes": t(boxes, "f64"), "img_hw": t(hw, "f64"), "points": t(P, "f64")}
    for dt in DT:
        Kr = t(Kg, dt).clone()
        Kr[:, 0, 0] = 600
        Kr[:, 1, 1] = 600
        out[f"{dt}/release_TCO"] = init_zup_autodepth(t(boxes, dt), t(P, dt), Kr)
        Kp = torch.zeros(B, 3, 3, dtype=DT[dt])
        Kp[:, 0, 0] = 600
        Kp[:, 1, 1] = 600
        Kp[:, 0, 2] = t(hw[:, 1], dt) / 2
        Kp[:, 1, 2] = t(hw[:, 0], dt) / 2
        Kp[:, 2, 2] = 1
        out[f"{dt}/paper_TCO"] = init_paper(t(boxes, dt), Kp)
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/init.safetensors")


ASPECTS = [1.0, 320 / 240, 300 / 200, 640 / 640]
NETS = [(240, 320), (200, 300), (640, 640), (240, 320)]


def stage_crop():
    rng = np.random.default_rng(3)
    B, N = 256, 32
    K = rand_K(rng, B)
    T = rand_poses(rng, B, behind_frac=0.06)
    P = rand_points(rng, B, N)
    group = np.arange(B) % len(ASPECTS)
    out = {"K": t(K, "f64"), "TCO": t(T, "f64"), "points": t(P, "f64"), "group": torch.as_tensor(group, dtype=torch.int64),
           "aspects": torch.tensor(ASPECTS, dtype=torch.float64), "nets": torch.tensor(NETS, dtype=torch.int64)}
    # standalone K_crop cases: random and edge-case boxes (touching / leaving the image, tiny, anisotropic K)
    Kc = rand_K(rng, B)
    bx1 = rng.uniform(-200, 600, size=B)
    by1 = rng.uniform(-200, 600, size=B)
    bw = np.exp(rng.uniform(math.log(0.25), math.log(2000), size=B))
    bh = np.exp(rng.uniform(math.log(0.25), math.log(2000), size=B))
    bx1[:8] = 0.0
    by1[:8] = 0.0
    kboxes = np.stack([bx1, by1, bx1 + bw, by1 + bh], axis=1)
    kboxes[8] = [0, 0, 640, 640]
    kboxes[9] = [-100.5, 620.25, 700.0, 900.0]
    out["kc_K"] = t(Kc, "f64")
    out["kc_boxes"] = t(kboxes, "f64")
    for dt in DT:
        rend = torch.zeros(B, 4, dtype=DT[dt])
        cen = torch.zeros(B, 2, dtype=DT[dt])
        box = torch.zeros(B, 4, dtype=DT[dt])
        kcr = torch.zeros(B, 3, 3, dtype=DT[dt])
        for g, r in enumerate(ASPECTS):
            idx = torch.as_tensor(np.nonzero(group == g)[0])
            a, b, c = crop_box(t(K, dt)[idx], t(T, dt)[idx], t(P, dt)[idx], 1.4, r)
            rend[idx], cen[idx], box[idx] = a, b, c
            kcr[idx] = k_crop_resize(t(K, dt)[idx], c, NETS[g])
        out[f"{dt}/render_box"] = rend
        out[f"{dt}/origin_uv"] = cen
        out[f"{dt}/crop_box"] = box
        out[f"{dt}/K_crop"] = kcr
        kk = torch.zeros(B, 3, 3, dtype=DT[dt])
        for g in range(len(NETS)):
            idx = torch.as_tensor(np.nonzero(group == g)[0])
            kk[idx] = k_crop_resize(t(Kc, dt)[idx], t(kboxes, dt)[idx], NETS[g])
        out[f"{dt}/kc_K_crop"] = kk
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/crop.safetensors")


def stage_roi_align():
    rng = np.random.default_rng(4)
    out = {}
    # group a: small image, many boxes (inside, touching, leaving, tiny < 1 px, huge)
    H, W = 20, 30
    img = rng.uniform(0, 1, size=(1, 3, H, W))
    B = 240
    x1 = rng.uniform(-15, W + 5, size=B)
    y1 = rng.uniform(-15, H + 5, size=B)
    bw = np.exp(rng.uniform(math.log(0.1), math.log(60), size=B))
    bh = np.exp(rng.uniform(math.log(0.1), math.log(60), size=B))
    boxes = np.stack([x1, y1, x1 + bw, y1 + bh], axis=1)
    boxes[0] = [0, 0, W, H]
    boxes[1] = [0, 0, W - 1, H - 1]
    boxes[2] = [-1, -1, W, H]
    boxes[3] = [W - 1, H - 1, W + 3, H + 3]
    boxes[4] = [-5, -5, -1.5, -1.5]
    boxes[5] = [10.2, 5.3, 10.4, 5.5]
    configs = [("a", (6, 8), 4), ("b", (5, 7), 2), ("c", (4, 4), 0)]
    out["a/image"] = t(img[0], "f64")
    out["a/boxes"] = t(boxes, "f64")
    for name, (oh, ow), sr in configs:
        out[f"{name}/meta"] = torch.tensor([oh, ow, sr], dtype=torch.int64)
        for dt in DT:
            rois = torch.cat((torch.zeros(B, 1, dtype=DT[dt]), t(boxes, dt)), dim=1)
            out[f"{dt}/{name}/out"] = torchvision.ops.roi_align(t(img, dt), rois, output_size=(oh, ow), spatial_scale=1.0,
                                                                sampling_ratio=sr, aligned=False)
    # group big: pipeline-like output size
    H2, W2 = 100, 150
    img2 = rng.uniform(0, 1, size=(1, 1, H2, W2))
    boxes2 = np.array([[10.3, -20.7, 140.9, 77.1], [-30.0, -30.0, 180.0, 130.0], [50.5, 40.25, 52.0, 41.0]])
    out["big/image"] = t(img2[0], "f64")
    out["big/boxes"] = t(boxes2, "f64")
    out["big/meta"] = torch.tensor([120, 160, 4], dtype=torch.int64)
    for dt in DT:
        rois = torch.cat((torch.zeros(3, 1, dtype=DT[dt]), t(boxes2, dt)), dim=1)
        out[f"{dt}/big/out"] = torchvision.ops.roi_align(t(img2, dt), rois, output_size=(120, 160), spatial_scale=1.0,
                                                         sampling_ratio=4, aligned=False)
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/roi_align.safetensors")


def stage_update():
    rng = np.random.default_rng(5)
    B, N = 256, 32
    K = rand_K(rng, B)
    T = rand_poses(rng, B)
    P = rand_points(rng, B, N)
    a = rng.normal(size=(B, 6))
    # a1 nearly parallel to a2
    for i in range(0, B, 13):
        a[i, 3:6] = a[i, 0:3] * rng.uniform(0.5, 2) + rng.normal(size=3) * 10 ** rng.uniform(-6, -3)
    # a near the identity (small updates)
    a[1::7] = np.array([1, 0, 0, 0, 1, 0]) + rng.normal(size=(len(a[1::7]), 6)) * 1e-3
    # dR near 180 degrees: a1 = -e1, a2 = -e2 (+ noise)
    a[2::11] = np.array([-1, 0, 0, 0, -1, 0]) + rng.normal(size=(len(a[2::11]), 6)) * 1e-4
    v = np.stack([rng.uniform(-50, 50, size=B), rng.uniform(-50, 50, size=B), rng.uniform(0.5, 2.0, size=B)], axis=1)
    vf = rng.uniform(-0.5, 0.5, size=(B, 1))
    group = np.arange(B) % len(ASPECTS)
    out = {"K": t(K, "f64"), "TCO": t(T, "f64"), "points": t(P, "f64"), "a": t(a, "f64"), "v": t(v, "f64"),
           "vf": t(vf, "f64"), "group": torch.as_tensor(group, dtype=torch.int64)}
    for dt in DT:
        Kd, Td, Pd = t(K, dt), t(T, dt), t(P, dt)
        dR = ortho6d(t(a, dt))
        Ko = update_K(Kd, t(vf, dt))
        kco = torch.zeros(B, 3, 3, dtype=DT[dt])
        for g, r in enumerate(ASPECTS):
            idx = torch.as_tensor(np.nonzero(group == g)[0])
            _, _, box = crop_box(Ko[idx], Td[idx], Pd[idx], 1.4, r)
            kco[idx] = k_crop_resize(Ko[idx], box, NETS[g])
        out[f"{dt}/dR"] = dR
        out[f"{dt}/K_out"] = Ko
        out[f"{dt}/K_crop_out"] = kco
        out[f"{dt}/TCO_out"] = apply_imagespace(Td, kco, t(v, dt), dR)
    # torch.exp alone on a wide range of focal updates (batched like the release)
    ex = np.concatenate([rng.uniform(-3, 3, size=4000), [0.0, -0.0, 1e-8, -1e-8, 0.5, -0.5, 2.0, -2.0]])
    out["exp_x"] = t(ex, "f64")
    for dt in DT:
        out[f"{dt}/exp"] = torch.exp(t(ex, dt))
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/update.safetensors")


def stage_losses():
    rng = np.random.default_rng(6)
    B, N = 64, 48
    Kgt = rand_K(rng, B)
    Tgt = rand_poses(rng, B)
    Tgt[:, 2, 3] = np.abs(Tgt[:, 2, 3]) + 0.5  # input depth stays > 0 after the noise
    Tin = Tgt.copy()
    Tin[:, :3, :3] = Tgt[:, :3, :3] @ np.stack([axis_angle(rng.normal(size=3), rng.uniform(0, 0.5)) for _ in range(B)])
    Tin[:, :3, 3] += rng.normal(size=(B, 3)) * [0.01, 0.01, 0.05]
    Kcrop = rand_K(rng, B, hw=(240, 320))
    outs = np.concatenate([rng.normal(size=(B, 6)), rng.uniform(-20, 20, size=(B, 2)), rng.uniform(0.8, 1.2, size=(B, 1))], axis=1)
    Kpred = Kgt.copy()
    fp = Kgt[:, 0, 0] * np.exp(rng.uniform(-2, 2, size=B))  # |log ratio| both < 1 and > 1
    Kpred[:, 0, 0] = fp
    Kpred[:, 1, 1] = fp * Kgt[:, 1, 1] / Kgt[:, 0, 0]
    Tpred = rand_poses(rng, B)
    Tpred[:, :3, 3] = Tgt[:, :3, 3] + rng.normal(size=(B, 3)) * 0.05
    P = rand_points(rng, B, N)
    out = {"K_gt": t(Kgt, "f64"), "TCO_gt": t(Tgt, "f64"), "TCO_input": t(Tin, "f64"), "K_crop": t(Kcrop, "f64"),
           "outputs": t(outs, "f64"), "K_pred": t(Kpred, "f64"), "TCO_pred": t(Tpred, "f64"), "points": t(P, "f64")}
    for dt in DT:
        Kg, Tg, Ti, Kc, O, Kp, Tp, Pd = (t(x, dt) for x in (Kgt, Tgt, Tin, Kcrop, outs, Kpred, Tpred, P))
        dR = ortho6d(O[:, 0:6])
        v = O[:, 6:9]
        orn = Tg.clone()
        orn[:, :3, :3] = dR @ Ti[:, :3, :3]
        xy = Tg.clone()
        zg = Tg[:, 2, [3]]
        zi = Ti[:, 2, [3]]
        fxfy = Kc[:, [0, 1], [0, 1]]
        xy[:, :2, 3] = ((v[:, :2] / fxfy) + (Ti[:, :2, 3] / zi.repeat(1, 2))) * zg.repeat(1, 2)
        zz = Tg.clone()
        zz[:, [2], [3]] = v[:, [2]] * zi
        gt_pts = transform_pts(Tg, Pd)
        terms = []
        terms_paper = []
        for Tx in (orn, xy, zz):
            d = (transform_pts(Tx, Pd) - gt_pts).abs()
            terms.append(d.flatten(-2, -1).mean(-1))
            terms_paper.append(d.sum(-1).mean(-1))
        out[f"{dt}/pose_terms_release"] = torch.stack(terms, 1)
        out[f"{dt}/pose_terms_paper"] = torch.stack(terms_paper, 1)
        out[f"{dt}/L_pose_release"] = terms[0] + terms[1] + terms[2]
        out[f"{dt}/L_pose_paper"] = terms_paper[0] + terms_paper[1] + terms_paper[2]
        # Huber: release broadcast (each GT row against every prediction), paper per sample
        tb = (torch.log(Kp[:, 0, 0]) - torch.log(Kg[:, 0, 0]).unsqueeze(-1)).abs()
        hub_b = torch.where(tb < 1, 0.5 * tb ** 2, tb - 0.5).mean(dim=-1)
        ts = (torch.log(Kp[:, 0, 0]) - torch.log(Kg[:, 0, 0])).abs()
        hub_s = torch.where(ts < 1, 0.5 * ts ** 2, ts - 0.5)
        p1 = project(Pd, Kg, Tp, robust=True)
        p2 = project(Pd, Kp, Tg, robust=True)
        pg = project(Pd, Kg, Tg, robust=True)
        ldr = 0.5 * ((p1 - pg).abs().flatten(-2, -1).mean(-1) + (p2 - pg).abs().flatten(-2, -1).mean(-1))
        alpha = 1e-2
        out[f"{dt}/L_H_release"] = hub_b
        out[f"{dt}/L_H_paper"] = hub_s
        out[f"{dt}/L_DR"] = ldr
        out[f"{dt}/L_focal_release"] = (hub_b + ldr) * alpha
        out[f"{dt}/L_focal_paper"] = (1.0 * hub_s + ldr)
        lp = out[f"{dt}/L_pose_release"]
        out[f"{dt}/total_release"] = ((lp.mean() + out[f"{dt}/L_focal_release"].mean()) / 2).reshape(1)
        out[f"{dt}/total_paper"] = out[f"{dt}/L_pose_paper"] + alpha * out[f"{dt}/L_focal_paper"]
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/losses.safetensors")


def logm_angle(Rg, Rp):
    # ||logm(Rg^T Rp)||_F / sqrt(2) through the eigenvalues e^{+-i theta}, 1 of
    # the (normal) rotation matrix: the principal log has eigenvalues
    # +-i theta, 0, so its Frobenius norm is sqrt(2) theta. (mpmath.logm was
    # tried and returns ~0 for rotations within 1e-6 of pi.)
    lam = np.linalg.eigvals(Rg.T @ Rp)
    return float(np.max(np.abs(np.angle(lam))))


def stage_metrics():
    rng = np.random.default_rng(7)
    B, N = 256, 40
    Kgt = rand_K(rng, B)
    Tgt = rand_poses(rng, B)
    Tgt[:, 2, 3] = np.abs(Tgt[:, 2, 3]) + 0.5
    Tp = Tgt.copy()
    ang = np.exp(rng.uniform(math.log(1e-4), math.log(math.pi), size=B))
    ang[:10] = math.pi - 10 ** rng.uniform(-6, -2, size=10)  # near 180 degrees
    ang[10:14] = [math.pi / 6 - 1e-3, math.pi / 6 + 1e-3, 0.0, 0.0]
    for i in range(B):
        Tp[i, :3, :3] = axis_angle(rng.normal(size=3), ang[i]) @ Tgt[i, :3, :3]
    Tp[:, :3, 3] += rng.normal(size=(B, 3)) * 0.1
    Tp[12:14] = Tgt[12:14]  # identical poses
    Kp = Kgt.copy()
    Kp[:, 0, 0] *= np.exp(rng.normal(size=B) * 0.3)
    Kp[:, 1, 1] = Kp[:, 0, 0] * Kgt[:, 1, 1] / Kgt[:, 0, 0]
    Kp[12:14] = Kgt[12:14]
    P = rand_points(rng, B, N)
    hw = np.array([640.0, 640.0])
    b1 = rng.uniform(0, 400, size=(B, 2))
    bgt = np.concatenate([b1, b1 + rng.uniform(5, 240, size=(B, 2))], axis=1)
    bpred = bgt + rng.normal(size=(B, 4)) * 20
    bpred[:, 2:] = np.maximum(bpred[:, 2:], bpred[:, :2] + 1)
    bpred[14] = [1000, 1000, 1010, 1010]  # disjoint
    out = {"K_gt": t(Kgt, "f64"), "TCO_gt": t(Tgt, "f64"), "K_pred": t(Kp, "f64"), "TCO_pred": t(Tp, "f64"),
           "points": t(P, "f64"), "box_gt": t(bgt, "f64"), "box_pred": t(bpred, "f64"), "img_hw": t(hw, "f64")}
    eR = np.array([logm_angle(Tgt[i, :3, :3], Tp[i, :3, :3]) for i in range(B)])
    out["f64/e_R_eig"] = torch.as_tensor(eR)
    for dt in DT:
        Tg, Tpd, Kg, Kpd, Pd = (t(x, dt) for x in (Tgt, Tp, Kgt, Kp, P))
        tg, tp = Tg[:, :3, 3], Tpd[:, :3, 3]
        bg = t(bgt, dt)
        d_img = math.sqrt(640 ** 2 + 640 ** 2)
        d_bbox = torch.sqrt((bg[:, 2] - bg[:, 0]) ** 2 + (bg[:, 3] - bg[:, 1]) ** 2)
        out[f"{dt}/e_t"] = torch.norm(tg - tp, dim=-1) / torch.norm(tg, dim=-1)
        dist = torch.norm(transform_pts(Tpd, Pd) - transform_pts(Tg, Pd), dim=-1).mean(-1)
        out[f"{dt}/e_Rt"] = d_bbox / d_img * dist / torch.norm(tg, dim=-1)
        out[f"{dt}/e_f"] = (Kg[:, 0, 0] - Kpd[:, 0, 0]).abs() / Kg[:, 0, 0].abs()
        out[f"{dt}/e_P"] = torch.norm(project(Pd, Kpd, Tpd, True) - project(Pd, Kg, Tg, True), dim=-1).mean(-1) / d_bbox
        out[f"{dt}/iou"] = torchvision.ops.box_iou(t(bpred, dt), bg).diagonal().contiguous()
    e = {k: out[f"f64/{k}"].numpy() for k in ("e_t", "e_Rt", "e_f", "e_P", "iou")}
    agg = [np.median(eR), np.median(e["e_t"]), np.median(e["e_Rt"]), np.median(e["e_f"]), np.median(e["e_P"]),
           np.mean(eR <= math.pi / 6), np.mean(e["e_P"] <= 0.1), np.mean(e["iou"] > 0.5)]
    out["f64/aggregates"] = torch.tensor(agg, dtype=torch.float64)
    # odd-count median check (first 255)
    out["f64/median_first255_e_t"] = torch.tensor([np.median(e["e_t"][:255])], dtype=torch.float64)
    save_file({k: v.contiguous() for k, v in out.items()}, f"{OUT}/metrics.safetensors")


def stage_nprandom():
    res = {"choice": [], "permutation": [], "pad": None}
    ns = [2000, 2001, 2600, 3000, 4095, 4096, 4097, 10007, 65535, 65536, 65537, 100000, 131072, 150001, 200000]
    for n in ns:
        idx = np.random.RandomState(0).choice(n, 2000, replace=False)
        res["choice"].append({"seed": 0, "n": n, "k": 2000, "indices": idx.tolist()})
    for seed in (1, 42, 4294967295):
        for n in (2000, 77777):
            idx = np.random.RandomState(seed).choice(n, 2000, replace=False)
            res["choice"].append({"seed": seed, "n": n, "k": 2000, "indices": idx.tolist()})
    for n in (2000, 9999, 200000):
        p = np.random.RandomState(0).permutation(n).astype(np.uint64)
        w = np.arange(1, n + 1, dtype=np.uint64)
        checksum = int((p * w).sum(dtype=np.uint64))
        sha = hashlib.sha256(p.astype("<u8").tobytes()).hexdigest()
        res["permutation"].append({"seed": 0, "n": n, "first50": p[:50].tolist(), "last50": p[-50:].tolist(),
                                   "weighted_sum_u64": checksum, "sha256_u64le": sha})
    # randint(0, n, size) used by choice(arange(n), size, replace=True)
    ri = []
    for n, k in ((1, 5), (7, 100), (1500, 1100), (65536, 300), (2 ** 31 + 5, 50)):
        ri.append({"n": n, "k": k, "values": np.random.RandomState(0).choice(np.arange(n) if n < 10 ** 6 else n, size=k).tolist()})
    res["randint"] = ri
    # release padding of a database: meshes in db order share one RandomState(0)
    sizes = [1500, 2600, 900, 2600, 2100]
    rs = np.random.RandomState(0)
    nmax = max(sizes)
    pads = []
    for s in sizes:
        if nmax - s > 0:
            pads.append(rs.choice(np.arange(s), size=nmax - s).tolist())
        else:
            pads.append([])
    res["pad"] = {"sizes": sizes, "pad_ids": pads}
    # release point subset for a single-mesh database of 1500 vertices padded to 2600
    ids_pad = np.random.RandomState(0).choice(np.arange(1500), size=1100)
    full = np.concatenate([np.arange(1500), ids_pad])
    sel = np.random.RandomState(0).choice(2600, size=2000, replace=False)
    res["subset"] = {"n_vertices": 1500, "n_pad": 2600, "k": 2000, "vertex_ids": full[sel].tolist()}
    with open(f"{OUT}/nprandom.json", "w") as f:
        json.dump(res, f, separators=(",", ":"))


if __name__ == "__main__":
    stage_projection()
    stage_init()
    stage_crop()
    stage_roi_align()
    stage_update()
    stage_losses()
    stage_metrics()
    stage_nprandom()
    print("ok")
