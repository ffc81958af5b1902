#!/usr/bin/env python3
"""Baselines for the network F benchmark (issue 4), measured in one run next
to the Rust forward: torch eager, torch "best" (inductor, channels-last,
optional: --inductor), onnxruntime, and `focalpose forward --repeat`, all on
the same shape, batch 1, float32, and the same thread count.

Usage (repository root, after `cargo build --release`):
  /work/venv/py/bin/python benches/baselines.py --threads 2 --shape 240x320
  /work/venv/py/bin/python benches/baselines.py --threads 1 --shape 240x320 --inductor
  /work/venv/py/bin/python benches/baselines.py --threads 1 --rounds 10 --repeat 5
Prints one line per runtime: min / median ms, GFLOP/s, and the ratio to
onnxruntime. With --rounds, onnxruntime and the Rust CLI (f32, f64) are
interleaved round by round (fairer on a shared machine) and torch is skipped.

Renderer (issue 14): `--render` times `focalpose render --repeat` on the
bench's 100k-triangle textured UV sphere (benches/render.rs, written here as
OBJ + MTL + PNG) at 320x240, 1 and 2 threads, interleaved with PyBullet's CPU
TinyRenderer (one thread) on the same mesh and view:
  /work/venv/py/bin/python benches/baselines.py --render --rounds 10 --repeat 5
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "golden", "resnet"))
import gen_golden as G  # noqa: E402


CPU = {}


def timeit(fn, repeat, name=None):
    """(min, median) wall ms; also records process CPU ms per run (all
    threads; on a shared, loaded machine the 1-thread CPU time is the
    fairest comparison)."""
    fn()
    ts = []
    c0 = time.process_time()
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    if name:
        CPU[name] = (time.process_time() - c0) * 1e3 / repeat
    ts.sort()
    return ts[0], ts[len(ts) // 2]


def rust_cpu_ms(cmd, env, repeat):
    """CPU ms per forward of the Rust CLI: (user+sys of a run with --repeat N
    minus a run with --repeat 0) / N."""
    import resource

    def run(n):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(cmd + ["--repeat", str(n)], env=env, capture_output=True, check=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    return (run(repeat) - run(0)) * 1e3 / repeat


def rust_timing(cmd, env, prefix):
    """(min, median) ms from the `<prefix> min=.. median=..` line a
    `focalpose ... --repeat` run prints to stderr."""
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    line = [l for l in p.stderr.splitlines() if l.startswith(prefix)]
    if not line:
        raise RuntimeError(f"{cmd[1]} failed: " + p.stderr)
    kv = dict(t.split("=") for t in line[0].split()[1:])
    return float(kv["min"]), float(kv["median"])


def rust_forward(a, cmd, env):
    """(min, median) ms of one `focalpose forward --repeat` run."""
    return rust_timing(cmd + ["--repeat", str(a.repeat)], env, "forward_ms")


def summarize(runs):
    """Per runtime: min of the per-round minima, median of the per-round
    medians."""
    return {k: (min(r[0] for r in v), sorted(r[1] for r in v)[len(v) // 2]) for k, v in runs.items()}


def interleaved(a, d, sess, xn, sd, gflop, h, w):
    """Rounds of: onnxruntime --repeat runs, Rust f32, Rust f64 (each its own
    --repeat runs); prints the min of the per-round minima and the median of
    the per-round medians, and the ratios."""
    from safetensors.numpy import save_file
    wpath = os.path.join(d, "w.safetensors")
    save_file({k: v.numpy() for k, v in sd.items() if not k.endswith("num_batches_tracked")}, wpath)
    ipath = os.path.join(d, "x.safetensors")
    save_file({"input": xn}, ipath)
    env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads))
    # --force: every run replaces the previous run's output (forward refuses
    # to overwrite without it)
    cmd = [a.binary, "forward", "--weights", wpath, "--input", ipath, "-o", os.path.join(d, "y.safetensors"),
           "--force"]
    name = sess.get_inputs()[0].name
    runs = {"onnxruntime": [], "focalpose f32": [], "focalpose f64": []}
    for algo in a.conv3x3:
        runs[f"f32 {algo}"] = []
    if a.baseline_binary:
        runs["baseline f32"] = []
        base = [a.baseline_binary] + cmd[1:]
    for _ in range(a.rounds):
        if a.baseline_binary:
            runs["baseline f32"].append(rust_forward(a, base, env))
        runs["onnxruntime"].append(timeit(lambda: sess.run(None, {name: xn}), a.repeat))
        runs["focalpose f32"].append(rust_forward(a, cmd, env))
        runs["focalpose f64"].append(rust_forward(a, cmd + ["--f64"], env))
        for algo in a.conv3x3:
            runs[f"f32 {algo}"].append(rust_forward(a, cmd + ["--conv3x3", algo], env))
    os.system("uptime")
    print(f"shape 1x6x{h}x{w}, {a.threads} threads, {gflop:.2f} GFLOP, {a.rounds} rounds x {a.repeat} runs, "
          f"interleaved")
    res = summarize(runs)
    ref = res["onnxruntime"]
    for k, (mn, md) in res.items():
        print(f"{k:>16}: min {mn:8.2f} ms  median {md:8.2f} ms  {gflop / mn * 1e3:7.1f} GFLOP/s (at min)  "
              f"ratio to onnxruntime min {mn / ref[0]:5.2f} median {md / ref[1]:5.2f}")
    f32, f64 = res["focalpose f32"], res["focalpose f64"]
    print(f"f64 / f32: min {f64[0] / f32[0]:.2f} median {f64[1] / f32[1]:.2f}")


def sphere_obj(d, seg=316):
    """The textured UV sphere of benches/render.rs (`textured_sphere(seg)`),
    as OBJ + MTL + PNG in `d`; returns the OBJ path and the triangle count."""
    from PIL import Image
    stacks = seg // 2
    lines = ["mtllib sphere.mtl", "usemtl tex"]
    for j in range(stacks + 1):
        th = np.pi * j / stacks
        for i in range(seg + 1):
            ph = 2.0 * np.pi * i / seg
            xyz = (0.3 * np.sin(th) * np.cos(ph), 0.3 * np.cos(th), 0.3 * np.sin(th) * np.sin(ph))
            lines.append("v " + " ".join(repr(float(v)) for v in xyz))
    for j in range(stacks + 1):
        for i in range(seg + 1):
            lines.append(f"vt {i / seg!r} {1.0 - j / stacks!r}")
    n = 0
    for j in range(stacks):
        for i in range(seg):
            a = j * (seg + 1) + i + 1
            b, c, e = a + 1, a + seg + 2, a + seg + 1
            lines.append(f"f {a}/{a} {b}/{b} {c}/{c}")
            lines.append(f"f {a}/{a} {c}/{c} {e}/{e}")
            n += 2
    with open(os.path.join(d, "sphere.obj"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    with open(os.path.join(d, "sphere.mtl"), "w") as fh:
        fh.write("newmtl tex\nKd 1 1 1\nmap_Kd tex.png\n")
    tw, th = 256, 128
    x, y = np.meshgrid(np.arange(tw), np.arange(th))
    c = ((x // 16 + y // 16) % 2).astype(np.int32)
    rgb = np.stack([200 - 100 * c, 80 + 100 * c, x % 256], -1).astype(np.uint8)
    Image.fromarray(rgb, "RGB").save(os.path.join(d, "tex.png"))
    return os.path.join(d, "sphere.obj"), n


def render_baseline(a):
    """focalpose render (1 and 2 threads) against PyBullet's TinyRenderer,
    interleaved round by round, on the bench view (benches/render.rs
    `params`): 320x240, f = 240, the sphere at 1 m."""
    import pybullet as pb
    h, w = 240, 320
    f, cx, cy = float(h), (w - 1) / 2, (h - 1) / 2
    R = np.array([[0.96, 0.0, 0.28], [0.0, 1.0, 0.0], [-0.28, 0.0, 0.96]])
    t = np.array([0.01, 0.02, 1.0])
    rounds = max(a.rounds, 1)
    with tempfile.TemporaryDirectory() as d:
        obj, ntri = sphere_obj(d)
        cmd = [a.binary, "render", "--mesh", obj, "--K", f"{f},{f},{cx},{cy}",
               "--pose", ",".join(repr(float(v)) for v in list(R.flatten()) + list(t)),
               "--size", f"{h}x{w}", "-o", os.path.join(d, "out.png"), "--force",
               "--repeat", str(a.repeat)]
        pb.connect(pb.DIRECT)
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=obj)
        pb.createMultiBody(baseVisualShapeIndex=vis)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        view = (np.diag([1.0, -1.0, -1.0, 1.0]) @ T).T.flatten().tolist()
        near, far = 0.01, 10.0
        P = np.zeros((4, 4))
        P[0, 0], P[1, 1] = 2 * f / w, 2 * f / h
        P[0, 2], P[1, 2] = 1 - 2 * cx / w, 2 * cy / h - 1
        P[2, 2], P[2, 3], P[3, 2] = -(far + near) / (far - near), -2 * far * near / (far - near), -1
        proj = P.T.flatten().tolist()

        def pybullet_render():
            pb.getCameraImage(w, h, viewMatrix=view, projectionMatrix=proj,
                              renderer=pb.ER_TINY_RENDERER, shadow=0)

        runs = {"pybullet tinyrenderer (1 thread)": [], "focalpose 1 thread": [], "focalpose 2 threads": []}
        for _ in range(rounds):
            runs["pybullet tinyrenderer (1 thread)"].append(timeit(pybullet_render, a.repeat))
            for th, key in ((1, "focalpose 1 thread"), (2, "focalpose 2 threads")):
                env = dict(os.environ, RAYON_NUM_THREADS=str(th))
                runs[key].append(rust_timing(cmd, env, "render_ms"))
        os.system("uptime")
        print(f"render {w}x{h}, {ntri} triangles (textured UV sphere of benches/render.rs), "
              f"{rounds} rounds x {a.repeat} runs, interleaved; pybullet API {pb.getAPIVersion()}")
        res = summarize(runs)
        ref = res["pybullet tinyrenderer (1 thread)"]
        for k, (mn, md) in res.items():
            print(f"{k:>34}: min {mn:8.2f} ms  median {md:8.2f} ms  "
                  f"ratio to pybullet min {mn / ref[0]:5.2f} median {md / ref[1]:5.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--shape", default="240x320")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--inductor", action="store_true", help="also time torch.compile (slow to compile)")
    ap.add_argument("--binary", default="target/release/focalpose")
    ap.add_argument("--rounds", type=int, default=0,
                    help="interleave onnxruntime and the Rust CLI (f32 and f64) for this many rounds of "
                         "--repeat runs each (a fairer comparison on a shared, loaded machine); skips torch")
    ap.add_argument("--baseline-binary", default=None,
                    help="with --rounds: also time this (older) focalpose binary's f32 forward in each round")
    ap.add_argument("--conv3x3", action="append", default=[],
                    help="with --rounds: also time `forward --conv3x3 ALGO` (winograd2, winograd4, winograd); repeatable")
    ap.add_argument("--render", action="store_true",
                    help="time the renderer against PyBullet's TinyRenderer instead of the network")
    a = ap.parse_args()
    if a.render:
        render_baseline(a)
        return
    h, w = map(int, a.shape.split("x"))
    torch.set_num_threads(a.threads)
    torch.set_num_interop_threads(1)
    model = G.torchvision_resnet50()
    sd = G.generated_state_dict(model, G.r50(), 1)
    model.load_state_dict(sd)
    model.eval()
    x = G.gen_input(1, "bench", (1, 6, h, w))
    # GFLOP from conv shapes (2 x MACs).
    flops = []

    def hook(m, inp, out):
        flops.append(2 * out.numel() * m.in_channels * m.kernel_size[0] * m.kernel_size[1])

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        model(x)
    for hd in hs:
        hd.remove()
    gflop = sum(flops) / 1e9
    res = {}
    import copy
    mcl = copy.deepcopy(model).to(memory_format=torch.channels_last)
    xcl = x.to(memory_format=torch.channels_last)
    with torch.no_grad():
        res["torch eager"] = timeit(lambda: model(x), a.repeat, "torch eager")
        res["torch eager channels-last"] = timeit(lambda: mcl(xcl), a.repeat, "torch eager channels-last")
    if a.inductor:
        cm = torch.compile(mcl)
        with torch.no_grad():
            res["torch inductor channels-last"] = timeit(lambda: cm(xcl), a.repeat, "torch inductor channels-last")
    with tempfile.TemporaryDirectory() as d:
        onnx_path = os.path.join(d, "r50.onnx")

        class Wrap(torch.nn.Module):
            def __init__(self, m):
                super().__init__()
                self.m = m

            def forward(self, x):
                return self.m(x)[0]

        torch.onnx.export(Wrap(model), (x,), onnx_path, dynamo=False, opset_version=17)
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = a.threads
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
        xn = x.numpy()
        if a.rounds > 0:
            interleaved(a, d, sess, xn, sd, gflop, h, w)
            return
        res["onnxruntime"] = timeit(lambda: sess.run(None, {sess.get_inputs()[0].name: xn}), a.repeat,
                                     "onnxruntime")
        # Rust: same weights and input through the CLI's timing mode.
        from safetensors.numpy import save_file
        wpath = os.path.join(d, "w.safetensors")
        save_file({k: v.numpy() for k, v in sd.items() if not k.endswith("num_batches_tracked")}, wpath)
        ipath = os.path.join(d, "x.safetensors")
        save_file({"input": xn}, ipath)
        env = dict(os.environ, RAYON_NUM_THREADS=str(a.threads))
        if os.path.exists(a.binary):
            cmd = [a.binary, "forward", "--weights", wpath, "--input", ipath, "-o",
                   os.path.join(d, "y.safetensors"), "--force"]
            p = subprocess.run(cmd + ["--repeat", str(a.repeat)], env=env, capture_output=True, text=True)
            line = [l for l in p.stderr.splitlines() if l.startswith("forward_ms")]
            if line:
                kv = dict(t.split("=") for t in line[0].split()[1:])
                res["focalpose (rust)"] = (float(kv["min"]), float(kv["median"]))
                CPU["focalpose (rust)"] = rust_cpu_ms(cmd, env, a.repeat)
            else:
                print("rust forward failed:", p.stderr, file=sys.stderr)
    ref = res["onnxruntime"][1]
    cref = CPU["onnxruntime"]
    os.system("uptime")
    print(f"shape 1x6x{h}x{w} float32, {a.threads} threads, {gflop:.2f} GFLOP, torch {torch.__version__}")
    for k, (mn, md) in res.items():
        print(f"{k:>30}: min {mn:8.2f} ms  median {md:8.2f} ms  {gflop / md * 1e3:7.1f} GFLOP/s  "
              f"ratio to onnxruntime {md / ref:5.2f}   cpu {CPU.get(k, float('nan')):8.2f} ms/run "
              f"(ratio {CPU.get(k, float('nan')) / cref:5.2f})")


if __name__ == "__main__":
    main()
