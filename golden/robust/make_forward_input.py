"""A `focalpose forward --input` example: one 1 x 6 x 60 x 80 float32 tensor
named `input` (crop RGB then render RGB, values u8 / 255), from the chair
observation and its PyBullet mask. numpy + Pillow; the safetensors file is
written by hand (8-byte header length, JSON header, little-endian data).
Run from the repository root:  python golden/robust/make_forward_input.py
"""
import json
import os
import struct

import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
H, W = 60, 80


def main():
    img = Image.open(os.path.join(HERE, "chair.png")).convert("RGB").resize((W, H), Image.BILINEAR)
    mask = Image.open(os.path.join(HERE, "chair_mask.png")).resize((W, H), Image.NEAREST)
    rgb = np.asarray(img, np.uint8)
    m = np.asarray(mask) > 0
    render = np.where(m[..., None], rgb, 0).astype(np.uint8)
    x = np.concatenate([rgb, render], -1).transpose(2, 0, 1)[None].astype(np.float32) / np.float32(255)
    data = x.astype("<f4").tobytes()
    header = json.dumps({"input": {"dtype": "F32", "shape": list(x.shape), "data_offsets": [0, len(data)]}},
                        separators=(",", ":")).encode()
    header += b" " * (-len(header) % 8)
    with open(os.path.join(HERE, "forward_input.safetensors"), "wb") as fh:
        fh.write(struct.pack("<Q", len(header)) + header + data)


if __name__ == "__main__":
    main()
