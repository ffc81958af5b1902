"""Seed corpora for the fuzz targets (issue 7).

Writes fuzz/corpus/<target>/seed_* files: small, valid inputs produced by the
independent tools the oracle must read (torch.save, the safetensors library,
Pillow, json) plus a few hand-written edge cases. The multi-file targets
join their files with focalpose::fuzzing::SEP (b"\\n%%%%\\n").

Run from the repository root:  /work/venv/py/bin/python fuzz/seeds/make_seeds.py
(versions pinned in golden/requirements.txt).
"""
import io
import json
import os
import struct
import zipfile

import numpy as np
import torch
from PIL import Image
from safetensors.numpy import save as st_save

SEP = b"\n%%%%\n"
ROOT = os.path.join(os.path.dirname(__file__), "..", "corpus")


def put(target, name, data):
    d = os.path.join(ROOT, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "seed_" + name), "wb") as f:
        f.write(data)


def png(w, h, mode="RGB", seed=0):
    rng = np.random.default_rng(seed)
    ch = {"RGB": 3, "RGBA": 4, "L": 1}[mode]
    a = rng.integers(0, 256, size=(h, w, ch), dtype=np.uint8)
    img = Image.fromarray(a[..., 0] if ch == 1 else a, mode)
    b = io.BytesIO()
    img.save(b, format="PNG")
    return b.getvalue()


def jpeg(w, h, seed=1):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    b = io.BytesIO()
    Image.fromarray(a, "RGB").save(b, format="JPEG", quality=80)
    return b.getvalue()


# --- image -----------------------------------------------------------------
put("image", "rgb_5x3.png", png(5, 3))
put("image", "rgba_4x4.png", png(4, 4, "RGBA"))
put("image", "grey_7x2.png", png(7, 2, "L"))
put("image", "rgb_8x8.jpg", jpeg(8, 8))
# A PNG header claiming 100000 x 100000 pixels (IHDR only, CRC valid).
import zlib
ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
chunk = b"IHDR" + ihdr
def png_chunk(kind, body):
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


huge = (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr)
        + png_chunk(b"IDAT", zlib.compress(b"\0" * 16)) + png_chunk(b"IEND", b""))
put("image", "huge_header.png", huge)

# --- obj -------------------------------------------------------------------
obj = b"""mtllib m.mtl
o quad
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl tex
f 1/1/1 2/2/1 3/3/1 4/4/1
o tri
v 0 0 1
v 1 0 1
v 0 1 1
usemtl plain
f 5 6 7
f -1 -2 -3
"""
mtl = b"""newmtl tex
Kd 0.8 0.6 0.4
map_Kd t.png
newmtl plain
Kd 0.2 0.3 0.4
"""
put("obj", "textured", obj + SEP + mtl + SEP + png(4, 4))
put("obj", "no_mtl", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
put("obj", "polygon", b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv -1 1 0\nf 1 2 3 4 5\nl 1 2\np 3\n")
put("obj", "missing_texture", obj + SEP + mtl)
put("obj", "bad_index", b"v 0 0 0\nv 1 0 0\nf 1 2 9\n")
snow = open(os.path.join(os.path.dirname(__file__), "..", "..", "golden", "meshes", "snowman", "snowman.obj"), "rb").read()
put("obj", "snowman_head", b"\n".join(snow.split(b"\n")[:200]))

# --- safetensors -----------------------------------------------------------
put("safetensors", "weights", st_save({
    "conv1.weight": np.arange(24, dtype=np.float32).reshape(2, 3, 2, 2),
    "bn1.num_batches_tracked": np.array(7, dtype=np.int64),
    "fc.bias": np.array([1.5, -2.0], dtype=np.float32),
}))
put("safetensors", "input_f64", st_save({"input": np.linspace(0, 1, 12).reshape(1, 3, 2, 2)}))
put("safetensors", "empty_tensor", st_save({"e": np.zeros((0, 3), dtype=np.float32)}))
# A header declaring 2^40 elements with 8 data bytes.
hdr = json.dumps({"x": {"dtype": "F32", "shape": [1 << 20, 1 << 20], "data_offsets": [0, 8]}}).encode()
put("safetensors", "huge_shape", struct.pack("<Q", len(hdr)) + hdr + b"\0" * 8)

# --- pth (torch.save) ------------------------------------------------------
def torch_bytes(obj):
    b = io.BytesIO()
    torch.save(obj, b)
    return b.getvalue()


sd = {
    "conv1.weight": torch.arange(24, dtype=torch.float32).reshape(2, 3, 2, 2),
    "bn1.running_mean": torch.tensor([0.5, -0.5]),
    "bn1.num_batches_tracked": torch.tensor(3),
    "fc.weight": torch.arange(6, dtype=torch.float32).reshape(3, 2).t(),  # strided view
}
put("pth_zip", "state_dict", torch_bytes({"epoch": 3, "state_dict": sd}))
put("pth_zip", "flat", torch_bytes(sd))
put("pth_zip", "f64", torch_bytes({"x": torch.ones(2, 2, dtype=torch.float64)}))

# The pickle + storage pairs behind the same checkpoints, for pth_pickle
# (the harness rebuilds the zip with storage keys "0" and "1").
def pickle_and_storage(obj):
    z = zipfile.ZipFile(io.BytesIO(torch_bytes(obj)))
    names = z.namelist()
    pkl = [n for n in names if n.endswith("data.pkl")][0]
    data0 = [n for n in names if n.endswith("/data/0")]
    st = z.read(data0[0]) if data0 else b""
    return z.read(pkl) + SEP + st


put("pth_pickle", "one_tensor", pickle_and_storage({"w": torch.arange(16, dtype=torch.float32)}))
put("pth_pickle", "nested", pickle_and_storage({"epoch": 1, "state_dict": {"module.w": torch.arange(8, dtype=torch.float32).reshape(2, 4)}, "meta": [1, 2.5, "x", None, True, (1, 2)]}))
put("pth_pickle", "view", pickle_and_storage({"w": torch.arange(16, dtype=torch.float32).reshape(4, 4)[1:, ::2]}))
put("pth_pickle", "os_system", b"\x80\x02cos\nsystem\n(X\x02\x00\x00\x00lstR.")

# --- dump ------------------------------------------------------------------
def dump(tensors, order, extra=None):
    meta = {"crate_version": "0.1.0", "profile": "paper", "order": order}
    meta.update(extra or {})
    return st_save(tensors, metadata={"focalpose": json.dumps(meta)})


a = {
    "init/TCO": np.eye(4, dtype=np.float64),
    "iter01/crop": np.linspace(0, 1, 24, dtype=np.float32).reshape(2, 3, 4),
    "iter01/mask": np.array([0, 1, 255], dtype=np.uint8),
    "iter01/ids": np.array([1, 2, 4294967295], dtype=np.uint32),
}
b = dict(a)
b["iter01/crop"] = a["iter01/crop"] + np.float32(1e-3)
b["iter02/outputs"] = np.zeros(10, dtype=np.float32)
put("dump", "pair", dump(a, list(a)) + SEP + dump(b, ["iter02/outputs"] + list(a)))
put("dump", "single", dump(a, ["iter01/ids", "nope", "init/TCO", "init/TCO"]))
put("dump", "shape_mismatch", dump({"x": np.zeros(3)}, ["x"]) + SEP + dump({"x": np.zeros((3, 1))}, ["x"]))
put("dump", "nan", dump({"x": np.array([np.nan, 1.0])}, ["x"]) + SEP + dump({"x": np.array([np.inf, 1.0])}, ["x"]))

# --- dataset ---------------------------------------------------------------
g = os.path.join(os.path.dirname(__file__), "..", "..", "golden", "datasets")
pix = json.load(open(os.path.join(g, "pix3d_reader", "pix3d.json")))
test = open(os.path.join(g, "pix3d_reader", "pix3d_test_list.txt"), "rb").read()
put("dataset", "pix3d_two", json.dumps(pix[:2]).encode() + SEP + test)
put("dataset", "pix3d_all", json.dumps(pix).encode())
cars = open(os.path.join(g, "cars_mini.jsonl"), "rb").read().split(b"\n")
put("dataset", "cars_lines", b"\n".join(cars[:3]))
put("dataset", "cars_array", b"[" + b",".join(c for c in cars[:2] if c.strip()) + b"]")
put("dataset", "deep", b"[" * 200 + b"]" * 200)

# --- cli_numbers -----------------------------------------------------------
put("cli_numbers", "render", b"600,600,160,120\n1,0,0,0,1,0,0,0,1,0,0,2\n240x320\n0.5,-0.5\n2\n")
put("cli_numbers", "huge_size", b"600,600,160,120\n1,0,0,0,1,0,0,0,1,0,0,2\n100000x100000\n0,0\n")
put("cli_numbers", "overflow_size", b"1,1,1,1\n1,0,0,0,1,0,0,0,1,0,0,2\n18446744073709551615x18446744073709551615\n0,0\n")
put("cli_numbers", "misc", b"1e308,-1e308,nan,inf\nrender=1e-3,2e-3,0.5\n max_triangles=10,max_image_pixels=1_000\n-0,+0, 1 ,2\n")
print("seeds written under", os.path.abspath(ROOT))
