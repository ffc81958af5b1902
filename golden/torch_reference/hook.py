"""Make a released FocalPose ``PosePredictor`` write a stage dump.

Usage (with ponimatkin/focalpose installed, or on ``TorchPosePredictor``)::

    from hook import DumpHook
    hook = DumpHook(model, profile="release", config=cfg_json)  # wraps the methods
    hook.record_init(TCO_init, K_init)             # optional: init/TCO, init/K
    model(images=..., K=K_init, labels=..., TCO=TCO_init, n_iterations=1,
          update_focal_length=True)                  # the coarse call
    hook.remove()                                     # BEFORE hooking the refiner
    refiner_hook = DumpHook(refiner, dump=hook.dump, start=hook.iteration)
    refiner(...)                                      # refiner calls continue the numbering
    refiner_hook.finish(TCO_final, K_final)
    refiner_hook.remove()                             # restores the methods
    hook.dump.save("port.safetensors")

The released coarse and refiner models share ONE renderer, so two live hooks
would wrap ``renderer.render`` twice and the second would overwrite the
first's renders: a hook refuses to install over another live hook (remove
the coarse hook first, as above).

The hook replaces, on the instance only, ``crop_inputs``,
``renderer.render``, ``net_forward``, ``update_camera_matrix`` and
``update_pose`` by wrappers that call the original and record its inputs
and results under the names of ``docs/dumps.md``; a forward hook on
``pose_fc`` records the pooled features and forward hooks on the backbone's
children 4..7 record ``net/layer1..4``. It relies on the call order of one
released iteration: crop_inputs(K_in) -> render -> net_forward ->
[update_camera_matrix -> crop_inputs(K_out)] -> update_pose, and on
``crop_inputs`` returning ``(crops, K_crop, boxes_rend, boxes_crop)``.
``points_uv`` is not recorded (the released ``crop_inputs`` does not
return it; a dump may hold any subset of the names).
"""

import torch

try:
    from .reference import Dump
except ImportError:  # run from this folder
    from reference import Dump


def _first(x):
    return x.detach()[0].cpu()


class DumpHook:
    """Wraps the released method names of ``model`` to fill ``self.dump``."""

    def __init__(self, model, dump=None, start=0, profile=None, config=None, dtype=None, taps=True):
        self.model = model
        self.dump = dump if dump is not None else Dump()
        if dump is None:
            self.dump.meta.update({"crate_version": "released-focalpose-hook", "producer": "hook.py"})
            if profile is not None:
                self.dump.meta["profile"] = profile
            if config is not None:
                self.dump.meta["config"] = config
        self.iteration = start
        self.phase = "idle"
        self._saved = {}
        self._handles = []
        r = model.renderer
        for obj, name in [(model, n) for n in ("crop_inputs", "net_forward", "update_camera_matrix", "update_pose")] + [(r, "render")]:
            if getattr(getattr(obj, name), "_focalpose_dump_hook", None) is not None:
                raise RuntimeError(
                    f"{type(obj).__name__}.{name} is already wrapped by a live DumpHook (the released "
                    "coarse and refiner models share one renderer): call remove() on the first hook "
                    "before hooking the next model")
        for name in ("crop_inputs", "net_forward", "update_camera_matrix", "update_pose"):
            orig = getattr(model, name)
            self._saved[name] = (model, name, model.__dict__.get(name))
            setattr(model, name, self._wrap(name, orig))
        self._saved["render"] = (r, "render", r.__dict__.get("render"))
        r.render = self._wrap("render", r.render)
        self._handles.append(model.pose_fc.register_forward_pre_hook(self._features))
        if taps:
            children = list(model.backbone.backbone.children())
            for li in range(4):
                self._handles.append(children[4 + li].register_forward_hook(self._tap(li + 1)))
        self._dtype_set = dtype is not None
        if dtype is not None:
            self.dump.meta["dtype"] = dtype

    # -- helpers
    def _p(self):
        return f"iter{self.iteration:02d}"

    def _push(self, suffix, value):
        self.dump.push(f"{self._p()}/{suffix}", _first(value))

    def _features(self, module, inputs):
        if self.phase == "net":
            self.dump.push(f"{self._p()}/features", inputs[0][:1].detach().cpu())

    def _tap(self, layer):
        def fn(module, inputs, output):
            if self.phase == "net":
                self._push(f"net/layer{layer}", output[:1])
        return fn

    def record_init(self, TCO, K):
        self.dump.push("init/TCO", _first(TCO))
        self.dump.push("init/K", _first(K))

    def finish(self, TCO, K):
        self.dump.push("final/TCO", _first(TCO))
        self.dump.push("final/K", _first(K))

    def remove(self):
        for obj, name, prev in self._saved.values():
            if prev is None:
                delattr(obj, name)
            else:
                setattr(obj, name, prev)
        for h in self._handles:
            h.remove()
        self._handles = []

    # -- the wrappers
    def _wrap(self, name, orig):
        def crop_inputs(images, K, TCO, labels):
            out = orig(images, K, TCO, labels)
            crops, K_crop, boxes_rend, boxes_crop = out
            if self.phase in ("idle", "updated"):
                # a new iteration starts
                self.iteration += 1
                self.phase = "cropped"
                if not self._dtype_set:
                    self.dump.meta["dtype"] = "F64" if K.dtype == torch.float64 else "F32"
                self._push("TCO_in", TCO)
                self._push("K_in", K)
                self._push("box_render", boxes_rend)
                self._push("box_crop", boxes_crop)
                self._push("K_crop_in", K_crop)
                self._push("crop", crops)
                self._crop = crops
            elif self.phase == "focal":
                self._push("box_crop_out", boxes_crop)
                self._push("K_crop_out", K_crop)
                self.phase = "focal_cropped"
            return out

        def render(*args, **kwargs):
            out = orig(*args, **kwargs)
            rgb = out[:1, :3]
            if rgb.dtype.is_floating_point:
                rgb = torch.floor(rgb * 255 + 0.5).clamp(0, 255).to(torch.uint8)
            self._push("render", rgb)
            return out

        def net_forward(x):
            self._push("net_input", x)
            self.phase = "net"
            try:
                out = orig(x)
            finally:
                self.phase = "predicted"
            self._push("outputs", torch.cat((out["pose"][:1], out["focal_length"][:1]), dim=1))
            self._last = out
            return out

        def update_camera_matrix(K, focal_length_update):
            out = orig(K, focal_length_update)
            self._push("K_out", out)
            self.phase = "focal"
            return out

        def update_pose(TCO, K_crop, pose_outputs):
            out = orig(TCO, K_crop, pose_outputs)
            if self.phase == "predicted":
                # no focal update: K_out = K_in, the crop K is the input's
                self.dump.push(f"{self._p()}/K_out", self.dump.tensors[f"{self._p()}/K_in"])
                self._push("K_crop_out", K_crop)
            self._push("TCO_out", out)
            self.phase = "updated"
            return out

        fn = locals()[name]
        fn._focalpose_dump_hook = self
        return fn
