"""Train a small FocalPose coarse or refiner network on CPU (issue 16).

Data: the shards `focalpose synth --network-inputs` writes (coarse_NNNN /
refiner_NNNN safetensors: the network input as u8, K_in, K_crop_in, K_gt,
TCO_in, TCO_gt, points; the loop configuration in the metadata). The
shards are built by the Rust loop's own crop and render, so the network
sees in training exactly what it sees at inference.

Per batch: the network's outputs go through the update as the loop applies
it (docs/spec.md 4.5: K_out = exp(vf) K_in; the crop box and K_crop of
(K_out, TCO_in); TCO_out by eqs. 4-7 with that K_crop), written with the
differentiable torch functions of golden/torch_reference/reference.py, and
the loss is the paper's (docs/spec.md 5, profile `paper`: disentangled pose
loss with `mean_point_l1`, x-y term with the crop K of the GT focal, plus
alpha (beta L_H + L_DR), per sample, mean over the batch), in float64.

Deterministic for a given seed and thread count (torch's CPU kernels);
`--init W.safetensors` starts from trained weights (a further round);
resumable: `--resume` continues from OUT/state.pt (model, optimizer, step,
RNG state), saved every `--save-every` steps. Losses are logged to
OUT/log.txt. The result, OUT/weights.safetensors (float32, eval-mode
BatchNorm statistics), loads in focalpose with `--arch resnet18
--width-divisor D`.

Example (the committed weights, see golden/train/README.md):
    python train.py --stage coarse --data DATA/seed1 DATA/seed2 --out runs/coarse --steps 6000
"""

import argparse
import glob
import json
import math
import os
import sys
import time

import numpy as np
import torch
from safetensors.numpy import load_file
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "torch_reference"))
from model import FocalPoseNet, state_dict_f32  # noqa: E402
from reference import (apply_imagespace_update, boxes_from_uv, deepim_boxes,  # noqa: E402
                       get_K_crop_resize, project_points_robust, rotation_from_ortho6d)

ALPHA, BETA = 0.01, 1.0
# The per-sample geometry tensors of a shard (besides `input` and `points`).
GEOMETRY = ("K_in", "K_crop_in", "K_gt", "TCO_in", "TCO_gt")


def read_header(path):
    """The JSON header of a safetensors file (shapes, dtypes, metadata)."""
    with open(path, "rb") as fh:
        n = int.from_bytes(fh.read(8), "little")
        return json.loads(fh.read(n))


class Shards:
    """Every shard of one stage under the data folders, in memory (u8)."""

    def __init__(self, folders, stage):
        files = sorted(f for d in folders for f in glob.glob(os.path.join(d, f"{stage}_*.safetensors")))
        if not files:
            raise SystemExit(f"no {stage}_*.safetensors under {folders}")
        # The inputs go straight into one preallocated array, a shard at a
        # time (concatenating every shard's copy at the end needed twice
        # the memory: 120,000 coarse samples did not fit in 24 GiB).
        heads = [read_header(f) for f in files]
        meta = heads[0]["__metadata__"]
        counts = [h["input"]["shape"][0] for h in heads]
        assert all(h["input"]["dtype"] == "U8" for h in heads), "inputs are stored as u8"
        self.input = np.empty([sum(counts)] + heads[0]["input"]["shape"][1:], dtype=np.uint8)
        small = {k: [] for k in GEOMETRY}
        points = None
        at = 0
        for f, c in zip(files, counts):
            p = load_file(f)
            self.input[at:at + c] = p["input"]
            at += c
            for k in small:
                small[k].append(p[k])
            if points is None:
                points = p["points"]  # the first shard's (every shard has the same)
        # One `focalpose` key (JSON object); shards written before that had
        # `config` as a key of its own.
        info = json.loads(meta["focalpose"]) if "focalpose" in meta else {"config": json.loads(meta["config"])}
        self.config = info["config"]
        self.files = files
        for k, v in small.items():
            setattr(self, k, torch.from_numpy(np.concatenate(v)))
        self.points = torch.from_numpy(points).unsqueeze(0)
        self.n = len(self.input)

    def batch(self, idx):
        x = torch.from_numpy(self.input[idx].astype(np.float32) / 255.0)
        return x, {k: getattr(self, k)[idx] for k in GEOMETRY}


def crop_K(K, TCO, points, cfg):
    """K_crop of (K, TCO) as the loop computes it (docs/spec.md 4.2-4.3)."""
    b = K.shape[0]
    pts = points.expand(b, -1, -1)
    uv = project_points_robust(pts, K, TCO)
    center = project_points_robust(torch.zeros(b, 1, 3, dtype=K.dtype), K, TCO)
    h, w = cfg["net_h"], cfg["net_w"]
    if cfg["crop_aspect"] == "net_input":
        r = w / h
    else:
        ih, iw = 640, 640
        r = max(ih, iw) / min(ih, iw)
    boxes = deepim_boxes(center, boxes_from_uv(uv), r, cfg["lambda"])
    return get_K_crop_resize(K, boxes, h, w)


def transform(TCO, points):
    R, t = TCO[:, :3, :3], TCO[:, :3, 3]
    return points @ R.transpose(1, 2) + t.unsqueeze(1)


def dist_l1(Ta, Tb, points):
    """mean_point_l1: (1/N) sum_p |a - b|_1 (docs/spec.md 5)."""
    return (transform(Ta, points) - transform(Tb, points)).abs().sum(-1).mean(-1)


def proj_l1(Ka, Ta, Kb, Tb, points):
    ua = project_points_robust(points, Ka, Ta)
    ub = project_points_robust(points, Kb, Tb)
    return (ua - ub).abs().sum(-1).mean(-1) / 2


def loss_fn(pose9, vf, g, points, cfg, overshoot=0.0, rotation_guard=0.0, focal_guard=0.0):
    """The paper's loss; with `overshoot` > 0 plus that weight times how far
    the update carries the depth and the focal length past the truth
    (`relu(-sign(e_in) e_out)` of the depth error in metres and of the log
    focal error times the true depth, so both are in the units of the depth
    term): an update that crosses the truth along the focal/depth direction
    costs 1 + overshoot times one that stops short by as much. With
    `rotation_guard` > 0 plus that weight times how much farther from the
    truth the rotation update leaves the rotation than it found it
    (`relu(d_out - d_in)`, both the rotation term's point distance with the
    true translation): a rotation update that makes the rotation worse
    costs 1 + rotation_guard times as much per unit of distance. With
    `focal_guard` > 0 plus that weight times how much the focal update
    increases the log focal error (`relu(|e_out| - |e_in|)`, times the true
    depth like the overshoot term): a focal update that makes the focal
    length worse costs that much more. At their defaults (0) the overshoot
    and rotation guard terms add exact zeros and the focal guard is left
    out of the sum, so the defaults are the paper's loss bit for bit."""
    pose9, vf = pose9.double(), vf.double()
    b = pose9.shape[0]
    pts = points.expand(b, -1, -1)
    K_in, TCO_in, K_gt, TCO_gt = g["K_in"], g["TCO_in"], g["K_gt"], g["TCO_gt"]
    e = torch.exp(vf.squeeze(-1))
    K_out = K_in.clone()
    K_out[:, 0, 0] = e * K_in[:, 0, 0]
    K_out[:, 1, 1] = e * K_in[:, 1, 1]
    K_crop_out = crop_K(K_out, TCO_in, points, cfg)
    dR = rotation_from_ortho6d(pose9[:, :6])
    v = pose9[:, 6:9]
    TCO_out = apply_imagespace_update(TCO_in, K_crop_out, v, dR)
    # Disentangled pose loss (one group from the prediction, the rest GT).
    K_crop_gt = crop_K(K_gt, TCO_in, points, cfg)
    T_rot = TCO_gt.clone()
    T_rot[:, :3, :3] = dR @ TCO_in[:, :3, :3]
    z_in = TCO_in[:, 2, 3]
    z_gt = TCO_gt[:, 2, 3]
    T_xy = TCO_gt.clone()
    T_xy[:, 0, 3] = (v[:, 0] / K_crop_gt[:, 0, 0] + TCO_in[:, 0, 3] / z_in) * z_gt
    T_xy[:, 1, 3] = (v[:, 1] / K_crop_gt[:, 1, 1] + TCO_in[:, 1, 3] / z_in) * z_gt
    T_z = TCO_gt.clone()
    T_z[:, 2, 3] = v[:, 2] * z_in
    l_rot, l_xy, l_z = dist_l1(T_rot, TCO_gt, pts), dist_l1(T_xy, TCO_gt, pts), dist_l1(T_z, TCO_gt, pts)
    l_pose = (l_rot + l_xy) + l_z
    ef_out = torch.log(K_out[:, 0, 0]) - torch.log(K_gt[:, 0, 0])
    err = ef_out.abs()
    l_h = torch.where(err < 1, 0.5 * err * err, err - 0.5)
    l_dr = 0.5 * (proj_l1(K_gt, TCO_out, K_gt, TCO_gt, pts) + proj_l1(K_out, TCO_gt, K_gt, TCO_gt, pts))
    l_focal = BETA * l_h + l_dr
    # Past the truth: the output error on the other side of the input's.
    ef_in = torch.log(K_in[:, 0, 0]) - torch.log(K_gt[:, 0, 0])
    ez_out = TCO_out[:, 2, 3] - z_gt
    l_over = (torch.relu(-torch.sign(z_in - z_gt) * ez_out)
              + torch.relu(-torch.sign(ef_in) * ef_out) * z_gt)
    # Farther from the true rotation than the input.
    T_rot_in = TCO_gt.clone()
    T_rot_in[:, :3, :3] = TCO_in[:, :3, :3]
    l_guard = torch.relu(l_rot - dist_l1(T_rot_in, TCO_gt, pts))
    # Farther from the true focal length than the input.
    l_fguard = torch.relu(err - ef_in.abs()) * z_gt
    terms = l_pose + ALPHA * l_focal + overshoot * l_over + rotation_guard * l_guard
    if focal_guard > 0:
        terms = terms + focal_guard * l_fguard
    total = terms.mean()
    parts = dict(rot=l_rot.mean().item(), xy=l_xy.mean().item(), z=l_z.mean().item(),
                 f=err.mean().item(), dr=l_dr.mean().item(), over=l_over.mean().item(),
                 guard=l_guard.mean().item(), fguard=l_fguard.mean().item())
    return total, parts


def lr_at(step, steps, lr, warmup=200, schedule="cosine"):
    if step < warmup:
        return lr * (step + 1) / warmup
    if schedule == "constant":
        return lr
    return 0.5 * lr * (1 + math.cos(math.pi * (step - warmup) / max(1, steps - warmup)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--stage", choices=["coarse", "refiner"], required=True)
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--width-divisor", type=int, default=4)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save-every", type=int, default=250)
    ap.add_argument("--schedule", choices=["cosine", "constant"], default="cosine",
                    help="learning rate after the warm-up: cosine decay to 0 (default) or constant "
                    "(for weight averaging, see --snapshot-every and average.py)")
    ap.add_argument("--snapshot-every", type=int, default=0,
                    help="also write the weights every N steps as OUT/snapshot_STEP.safetensors "
                    "(eval-mode BatchNorm statistics), for average.py; 0: none")
    ap.add_argument("--overshoot", type=float, default=0.0,
                    help="weight of the overshoot term (see loss_fn): updates that carry the depth or "
                    "the focal length past the truth cost that much more; 0 (default): the paper's loss")
    ap.add_argument("--rotation-guard", type=float, default=0.0,
                    help="weight of the rotation guard term (see loss_fn): rotation updates that leave the "
                    "rotation farther from the truth than the input cost that much more; 0 (default): the "
                    "paper's loss")
    ap.add_argument("--focal-guard", type=float, default=0.0,
                    help="weight of the focal guard term (see loss_fn): focal updates that leave the focal "
                    "length farther from the truth than the input cost that much more; 0 (default): the "
                    "paper's loss")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init", help="start from these weights (a safetensors file train.py or export.py "
                    "wrote: parameters and BatchNorm statistics) with a fresh optimizer and schedule; "
                    "ignored when --resume finds OUT/state.pt")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    data = Shards(a.data, a.stage)
    cfg = data.config
    assert cfg["dataset"] == "pix3d", "crop_K assumes the 640 x 640 Pix3D frame"
    # The torch crop K must be the Rust loop's (recorded as K_crop_in).
    kc = crop_K(data.K_in[:256], data.TCO_in[:256], data.points, cfg)
    dev = ((kc - data.K_crop_in[:256]).abs() / data.K_crop_in[:256].abs().clamp(min=1)).max().item()
    assert dev < 1e-9, f"torch K_crop differs from the shards' K_crop_in by {dev}"
    torch.manual_seed(a.seed)
    model = FocalPoseNet(a.width_divisor)
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=1e-4)
    step = 0
    state_path = os.path.join(a.out, "state.pt")
    if a.init and not (a.resume and os.path.exists(state_path)):
        from safetensors.torch import load_file as load_torch
        init = load_torch(a.init)
        missing, unexpected = model.load_state_dict(init, strict=False)
        assert not unexpected and all(k.endswith("num_batches_tracked") for k in missing), (missing, unexpected)
    if a.resume and os.path.exists(state_path):
        st = torch.load(state_path, weights_only=False)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        step = st["step"]
        torch.set_rng_state(st["torch_rng"])
    rng = np.random.default_rng(a.seed)
    # The sample order of every epoch is a function of (seed, epoch).
    log = open(os.path.join(a.out, "log.txt"), "a")
    log.write(f"# {' '.join(sys.argv)}\n# {len(data.files)} shards, {data.n} samples, torch {torch.__version__}\n")
    model.train()
    t0 = time.time()
    per_epoch = data.n // a.batch
    while step < a.steps:
        epoch, pos = divmod(step, per_epoch)
        perm = np.random.default_rng([a.seed, epoch]).permutation(data.n)
        idx = np.sort(perm[pos * a.batch:(pos + 1) * a.batch])
        x, g = data.batch(idx)
        for gr in opt.param_groups:
            gr["lr"] = lr_at(step, a.steps, a.lr, schedule=a.schedule)
        pose9, vf = model(x)
        loss, parts = loss_fn(pose9, vf, g, data.points, cfg, a.overshoot, a.rotation_guard,
                              a.focal_guard)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        step += 1
        if step % 25 == 0 or step == 1:
            line = (f"step {step} epoch {epoch} loss {loss.item():.5f} rot {parts['rot']:.4f} "
                    f"xy {parts['xy']:.4f} z {parts['z']:.4f} |dlnf| {parts['f']:.4f} dr {parts['dr']:.2f} "
                    f"over {parts['over']:.4f} guard {parts['guard']:.4f} fguard {parts['fguard']:.4f} "
                    f"lr {lr_at(step - 1, a.steps, a.lr, schedule=a.schedule):.2e} t {time.time() - t0:.0f}s")
            print(line, flush=True)
            log.write(line + "\n")
            log.flush()
        if a.snapshot_every and step % a.snapshot_every == 0:
            snap = os.path.join(a.out, f"snapshot_{step:05d}.safetensors")
            save_file(state_dict_f32(model), snap + ".tmp", metadata={"step": str(step)})
            os.replace(snap + ".tmp", snap)
        if step % a.save_every == 0 or step == a.steps:
            torch.save(dict(model=model.state_dict(), opt=opt.state_dict(), step=step,
                            torch_rng=torch.get_rng_state()), state_path + ".tmp")
            os.replace(state_path + ".tmp", state_path)
    del rng
    model.eval()
    meta = {"stage": a.stage, "arch": "resnet18", "width_divisor": str(a.width_divisor),
            "net_size": f"{cfg['net_h']}x{cfg['net_w']}", "steps": str(a.steps), "seed": str(a.seed),
            "command": " ".join(sys.argv), "torch": torch.__version__}
    save_file(state_dict_f32(model), os.path.join(a.out, "weights.safetensors"), metadata=meta)
    log.write(f"# done: {a.steps} steps, {time.time() - t0:.0f}s\n")


if __name__ == "__main__":
    main()
