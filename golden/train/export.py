"""Write OUT/weights.safetensors from a training state (OUT/state.pt) at
any step, as train.py does at its end (float32, eval-mode BatchNorm).

    python export.py runs/coarse [--width-divisor 4]
"""
import argparse
import os
import sys

import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from model import FocalPoseNet, state_dict_f32  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("run")
ap.add_argument("--width-divisor", type=int, default=4)
ap.add_argument("--out")
a = ap.parse_args()
st = torch.load(os.path.join(a.run, "state.pt"), weights_only=False)
m = FocalPoseNet(a.width_divisor)
m.load_state_dict(st["model"])
m.eval()
out = a.out or os.path.join(a.run, f"weights_step{st['step']}.safetensors")
save_file(state_dict_f32(m), out, metadata={"step": str(st["step"]), "arch": "resnet18",
                                            "width_divisor": str(a.width_divisor)})
print(out, st["step"])
