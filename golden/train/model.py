"""FocalPose network in the released checkpoint layout (6-channel stem,
children up to layer4, global average pool, heads ``pose_fc`` (9) and
``focal_length_fc`` (1)), ResNet-18/34 basic blocks at a reduced width.

The state-dict names are those ``focalpose`` reads (``backbone.backbone.0``
stem conv, ``.1`` BatchNorm, ``.4``-``.7`` the stages), so a trained model
saved with :func:`save_safetensors` loads with ``--arch resnet18
--width-divisor D``."""

import torch
from torch import nn


class BasicBlock(nn.Module):
    def __init__(self, cin, planes, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or cin != planes:
            self.downsample = nn.Sequential(nn.Conv2d(cin, planes, 1, stride, bias=False),
                                            nn.BatchNorm2d(planes))

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + idt)


class FocalPoseNet(nn.Module):
    def __init__(self, width_divisor=4, layers=(2, 2, 2, 2)):
        super().__init__()
        d = max(1, int(width_divisor))
        stem = max(1, 64 // d)
        widths = [max(1, w // d) for w in (64, 128, 256, 512)]
        mods = [nn.Conv2d(6, stem, 7, 2, 3, bias=False), nn.BatchNorm2d(stem), nn.ReLU(inplace=True),
                nn.MaxPool2d(3, 2, 1)]
        cin = stem
        for li, (planes, nb) in enumerate(zip(widths, layers)):
            blocks = []
            for b in range(nb):
                blocks.append(BasicBlock(cin, planes, 2 if (b == 0 and li > 0) else 1))
                cin = planes
            mods.append(nn.Sequential(*blocks))
        self.backbone = nn.Module()
        self.backbone.backbone = nn.Sequential(*mods)
        self.pose_fc = nn.Linear(cin, 9)
        self.focal_length_fc = nn.Linear(cin, 1)
        # Start at the identity update: a1 = e1, a2 = e2, v = 0, vf = 0.
        nn.init.zeros_(self.pose_fc.weight)
        nn.init.zeros_(self.focal_length_fc.weight)
        with torch.no_grad():
            self.pose_fc.bias.copy_(torch.tensor([1., 0., 0., 0., 1., 0., 0., 0., 1.]))
            self.focal_length_fc.bias.zero_()

    def forward(self, x):
        f = self.backbone.backbone(x).flatten(2).mean(-1)
        return self.pose_fc(f), self.focal_length_fc(f)


def state_dict_f32(model):
    return {k: v.detach().to(torch.float32).contiguous() for k, v in model.state_dict().items()
            if not k.endswith("num_batches_tracked")}
