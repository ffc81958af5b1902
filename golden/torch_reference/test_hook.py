"""The hook in the released usage order, on a stand-in predictor with the
released method names and a renderer shared by the coarse and refiner
models (as the released code builds them). Run:
``python -m pytest golden/torch_reference/test_hook.py`` (torch on CPU)."""

import pytest
import torch

from hook import DumpHook


class Renderer:
    def __init__(self):
        self.calls = 0

    def render(self, obj_infos, TCO, K, resolution):
        self.calls += 1
        return torch.full((TCO.shape[0], 3, 4, 4), float(self.calls) / 255.0)


class Backbone(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.backbone = torch.nn.Sequential(*[torch.nn.Identity() for _ in range(8)])


class Model(torch.nn.Module):
    """Stand-in with the released call order of one iteration."""

    def __init__(self, renderer):
        super().__init__()
        self.renderer = renderer
        self.backbone = Backbone()
        self.pose_fc = torch.nn.Identity()

    def crop_inputs(self, images, K, TCO, labels):
        b = TCO.shape[0]
        return images[:, :, :4, :4], K.clone(), torch.zeros(b, 4), torch.ones(b, 4)

    def net_forward(self, x):
        feats = self.pose_fc(x.flatten(1)[:, :10])
        return {"pose": feats[:, :9], "focal_length": feats[:, 9:10]}

    def update_camera_matrix(self, K, focal_length_update):
        return K * 1.0

    def update_pose(self, TCO, K_crop, pose_outputs):
        return TCO.clone()

    def forward(self, images, K, TCO, labels, n_iterations=1):
        for _ in range(n_iterations):
            crops, K_crop, _, _ = self.crop_inputs(images, K, TCO, labels)
            self.renderer.render(None, TCO, K_crop, (4, 4))
            out = self.net_forward(torch.cat((crops, crops), dim=1))
            K = self.update_camera_matrix(K, out["focal_length"])
            self.crop_inputs(images, K, TCO, labels)
            TCO = self.update_pose(TCO, K_crop, out["pose"])
        return TCO, K


def inputs():
    return torch.rand(1, 3, 8, 8), torch.eye(3)[None], torch.eye(4)[None]


def test_released_order_records_every_render():
    shared = Renderer()
    coarse, refiner = Model(shared), Model(shared)
    images, K, TCO = inputs()
    hook = DumpHook(coarse, taps=False)
    coarse(images, K, TCO, None, n_iterations=1)
    hook.remove()
    rh = DumpHook(refiner, dump=hook.dump, start=hook.iteration, taps=False)
    refiner(images, K, TCO, None, n_iterations=2)
    rh.remove()
    d = hook.dump.tensors
    # Each iteration's render is its own call (1, 2, 3), none overwritten.
    assert [int(d[f"iter{i:02d}/render"].flatten()[0]) for i in (1, 2, 3)] == [1, 2, 3]
    assert "render" not in shared.__dict__


def test_second_live_hook_is_refused():
    shared = Renderer()
    coarse, refiner = Model(shared), Model(shared)
    hook = DumpHook(coarse, taps=False)
    with pytest.raises(RuntimeError, match="already wrapped"):
        DumpHook(refiner, dump=hook.dump, start=hook.iteration, taps=False)
    hook.remove()
    DumpHook(refiner, taps=False).remove()
