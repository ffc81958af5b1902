"""Golden generator for the release preprocessing (SPEC 6, last bullet).

Runs, with torch/torchvision on CPU, the operations of the released
focalpose preprocessing (`CropResizeToAspectAugmentation`, which the released
PoseDataset applies, and the unused `CenterCrop` class, which differs only in
its crop box) on small seeded inputs and writes:

  in_<name>.png            input image (RGB u8)
  in_<name>_mask.png       input label mask (L u8, values 0/1)
  out_<case>.png           output image (RGB u8)
  out_<case>_mask.png      output mask (L u8)
  cases.json               per case: input, rule, target (H, W), input K,
                           output K (float32 values), output box (inclusive
                           integer min/max of the mask == 1)

Regenerate: /work/venv/py/bin/python golden/preprocess/generate.py
"""
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from PIL import Image

OUT = Path(__file__).resolve().parent


def k_crop_resize(K, box, crop_resize):
    """cosypose get_K_crop_resize in float32, same operation order."""
    K = K.float()
    box = box.float()
    new_K = K.clone()
    size = torch.tensor(crop_resize, dtype=torch.float)
    fw, fh = max(size), min(size)
    cw = box[:, 2] - box[:, 0]
    ch = box[:, 3] - box[:, 1]
    cj = (box[:, 0] + box[:, 2]) / 2
    ci = (box[:, 1] + box[:, 3]) / 2
    cx = K[:, 0, 2] + (cw - 1) / 2 - cj
    cy = K[:, 1, 2] + (ch - 1) / 2 - ci
    ox = cx - (cw - 1) / 2
    oy = cy - (ch - 1) / 2
    sx = fw / cw
    sy = fh / ch
    new_K[:, 0, 0] = sx * K[:, 0, 0]
    new_K[:, 1, 1] = sy * K[:, 1, 1]
    new_K[:, 0, 2] = (fw - 1) / 2 + sx * ox
    new_K[:, 1, 2] = (fh - 1) / 2 + sy * oy
    return new_K


def preprocess(im_u8, mask_u8, K, target, rule):
    """target = (H, W) with H <= W as the release assumes (min, max)."""
    th, tw = min(target), max(target)
    aspect = tw / th
    h, w = im_u8.shape[:2]
    if (h, w) == (th, tw):
        return im_u8, mask_u8, K, None  # unchanged, K stays float64
    images = (torch.as_tensor(im_u8).float() / 255).unsqueeze(0).permute(0, 3, 1, 2)
    masks = torch.as_tensor(mask_u8).unsqueeze(0).unsqueeze(0).float()
    Kt = torch.tensor(K).unsqueeze(0)
    if not np.isclose(w / h, aspect):
        x0, y0 = images.shape[-1] / 2, images.shape[-2] / 2
        if rule == "aspect":
            bw = images.shape[-1]
            bh = bw * 1 / aspect
            bh, bw = min(bh, bw), max(bh, bw)
        else:  # centercrop: a box of the target pixel size
            bh, bw = th, tw
        box = torch.tensor([x0 - bw / 2, y0 - bh / 2, x0 + bw / 2, y0 + bh / 2])
        ow, oh = box[[2, 3]] - box[[0, 1]]
        rois = torch.cat((torch.zeros(1, 1), box.unsqueeze(0).float()), dim=1)
        images = torchvision.ops.roi_pool(images, rois, output_size=(oh, ow))
        masks = torchvision.ops.roi_pool(masks, rois, output_size=(oh, ow))
        Kt = k_crop_resize(Kt, rois[:, 1:], (oh, ow))
    x0, y0 = images.shape[-1] / 2, images.shape[-2] / 2
    hi, wi = images.shape[-2], images.shape[-1]
    bh, bw = min(hi, wi), max(hi, wi)
    box = torch.tensor([x0 - bw / 2, y0 - bh / 2, x0 + bw / 2, y0 + bh / 2])
    images = F.interpolate(images, size=(th, tw), mode="bilinear", align_corners=False)
    masks = F.interpolate(masks, size=(th, tw), mode="nearest")
    Kt = k_crop_resize(Kt, box.unsqueeze(0), (th, tw))
    m = masks[0, 0]
    ids = np.where((m == 1).numpy())
    bbox = None
    if len(ids[0]):
        bbox = [int(ids[1].min()), int(ids[0].min()), int(ids[1].max()), int(ids[0].max())]
    im = (images[0].permute(1, 2, 0) * 255).to(torch.uint8).numpy()
    return im, m.to(torch.uint8).numpy(), Kt[0].numpy(), bbox


def make_input(seed, h, w):
    rng = np.random.RandomState(seed)
    im = rng.randint(0, 256, size=(h, w, 3)).astype(np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    cy, cx = rng.uniform(0.3, 0.7) * h, rng.uniform(0.3, 0.7) * w
    ry, rx = rng.uniform(0.15, 0.3) * h, rng.uniform(0.15, 0.3) * w
    mask = ((((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2) <= 1).astype(np.uint8)
    K = np.array([[rng.uniform(300, 900), 0, w / 2 + rng.uniform(-5, 5)],
                  [0, rng.uniform(300, 900), h / 2 + rng.uniform(-5, 5)],
                  [0, 0, 1]], dtype=np.float64)
    return im, mask, K


def main():
    inputs = {
        "a97x131": make_input(0, 97, 131),
        "b160x120": make_input(1, 160, 120),  # portrait
        "c60x90": make_input(2, 60, 90),  # already 3:2, resize only
        "d20x30": make_input(3, 20, 30),  # already at the target size
        "e61x60": make_input(4, 61, 60),  # near-square portrait
    }
    for name, (im, mask, _) in inputs.items():
        Image.fromarray(im).save(OUT / f"in_{name}.png")
        Image.fromarray(mask).save(OUT / f"in_{name}_mask.png")
    # (input, crop rule, target, torch threads). One thread is what the
    # released evaluation runs (DataLoader workers); it selects torch's
    # channels-last bilinear kernel for 3-channel images, more threads the
    # generic kernel (outputs with H + W <= 128 always use channels-last).
    cases = [
        ("a97x131", "aspect", (640, 640)),
        ("a97x131", "aspect", (200, 300), 4),
        ("b160x120", "aspect", (640, 640), 4),
        ("a97x131", "aspect", (200, 300)),
        ("a97x131", "centercrop", (200, 300)),
        ("a97x131", "aspect", (40, 70)),  # non-integer crop height
        ("b160x120", "aspect", (640, 640)),
        ("b160x120", "aspect", (200, 300)),
        ("b160x120", "centercrop", (100, 100)),
        ("c60x90", "aspect", (200, 300)),
        ("d20x30", "aspect", (20, 30)),
        ("e61x60", "aspect", (64, 64)),
        ("e61x60", "centercrop", (40, 50)),
    ]
    out = []
    for c in cases:
        name, rule, target = c[:3]
        threads = c[3] if len(c) > 3 else 1
        torch.set_num_threads(threads)
        im, mask, K = inputs[name]
        oim, omask, oK, box = preprocess(im, mask, K, target, rule)
        case = f"{name}_{rule}_{target[0]}x{target[1]}_t{threads}"
        Image.fromarray(oim).save(OUT / f"out_{case}.png")
        Image.fromarray(omask).save(OUT / f"out_{case}_mask.png")
        out.append(dict(case=case, input=name, rule=rule, target_hw=list(target), torch_threads=threads,
                        k_in=K.tolist(), k_out=[float(v) for v in oK.reshape(-1)],
                        bbox=box))
    # Pillow LANCZOS (= the released ANTIALIAS) resizes: the cars readers'
    # width-300 step, plus down-sampling and single-axis cases.
    pil = []
    for name, size in [("a97x131", None), ("b160x120", None), ("b160x120", (70, 50)),
                       ("a97x131", (40, 64)), ("c60x90", (60, 45)), ("e61x60", (30, 60))]:
        im = Image.fromarray(inputs[name][0])
        if size is None:
            w = 300
            size = (int(w * im.size[1] / im.size[0]), w)
        out_im = im.resize((size[1], size[0]), Image.LANCZOS)
        fname = f"out_pil_{name}_{size[0]}x{size[1]}.png"
        out_im.save(OUT / fname)
        pil.append(dict(input=name, out_hw=list(size), file=fname))
    # Cars masks: the release's make_masks_from_det of the box clipped at 0.
    mfb = []
    for box, h, w in [([-3.7, 2.2, 9.9, 7.5], 9, 13), ([0.5, -1.0, 20.0, 30.0], 9, 13),
                      ([4.999, 3.0, 5.0, 8.0], 9, 13), ([2.0, 1.0, 11.7, 8.2], 9, 13)]:
        det = torch.as_tensor([np.clip(np.array(box, dtype=np.float32), a_min=0, a_max=None)])
        m = torch.zeros((1, h, w)).byte()
        x1, y1, x2, y2 = det[0].cpu().int().tolist()
        m[0, y1:y2, x1:x2] = True
        mfb.append(dict(box=box, h=h, w=w, mask=m[0].flatten().tolist()))
    (OUT / "cases.json").write_text(json.dumps(dict(
        torch=torch.__version__, torchvision=torchvision.__version__,
        numpy=np.__version__, cases=out, mask_from_box=mfb, pil_lanczos=pil), indent=1))


if __name__ == "__main__":
    main()
