"""Golden data for the reference renderer (SPEC 4.4), two independent numpy
implementations in float64:

1. `woop_*`: the SPEC 4.4 definition (Woop-Benthin-Wald watertight test in
   object space, exact edge signs, ties to the lowest id, shading v1, u8
   quantisation), written from the spec text with numpy array operations and
   the documented operation order. The Rust renderer must equal it BIT FOR BIT
   (ids, depth, RGB; the RGB also goes to `<case>.png`).
2. `mt_*`: a different method, Moller-Trumbore in CAMERA space (vertices
   transformed by TCO, ray origin 0), closest t then lowest id. Only near-ties
   (edges, vertices, coplanar overlaps) may differ from the Rust result.

Meshes: the committed OBJ files in golden/meshes (parsed here as float32 like
tobj) and small synthetic adversarial meshes stored inside the output file.
Run:  /work/venv/py/bin/python golden/render/make_golden.py
"""
import os
import numpy as np
from PIL import Image
from safetensors.numpy import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
MESHES = os.path.join(HERE, "..", "meshes")
NEAR, FAR = 0.01, 10.0


# ----------------------------------------------------------------- mesh input
def load_obj(path):
    """Minimal OBJ/MTL reader for the generated files (triangles only)."""
    V, VT, F, FT, FM = [], [], [], [], []
    mats, cur = {}, None
    names = []
    d = os.path.dirname(path)
    for line in open(path):
        p = line.split()
        if not p:
            continue
        if p[0] == "mtllib":
            m = None
            for l2 in open(os.path.join(d, p[1])):
                q = l2.split()
                if not q:
                    continue
                if q[0] == "newmtl":
                    m = q[1]; mats[m] = {"kd": None, "tex": None}
                elif q[0] == "Kd":
                    mats[m]["kd"] = [float(np.float32(x)) for x in q[1:4]]
                elif q[0] == "map_Kd":
                    mats[m]["tex"] = np.array(Image.open(os.path.join(d, q[1])).convert("RGB"))
        elif p[0] == "v":
            V.append([float(np.float32(x)) for x in p[1:4]])
        elif p[0] == "vt":
            VT.append([float(np.float32(x)) for x in p[1:3]])
        elif p[0] == "usemtl":
            if p[1] not in names:
                names.append(p[1])
            cur = p[1]
        elif p[0] == "f":
            idx = [x.split("/") for x in p[1:]]
            assert len(idx) == 3
            F.append([int(a[0]) - 1 for a in idx])
            FT.append([int(a[1]) - 1 for a in idx] if len(idx[0]) > 1 and idx[0][1] else [-1, -1, -1])
            FM.append(cur)
    V = np.array(V)
    F = np.array(F)
    tri = V[F]  # (T,3,3)
    uvs = np.array(VT)[np.array(FT)] if VT else None  # (T,3,2)
    return {"tri": tri, "uv": uvs, "mat": [mats[m] if m else None for m in FM]}


def synthetic(tri):
    tri = np.asarray(tri, float)
    return {"tri": tri, "uv": None, "mat": [None] * len(tri)}


# --------------------------------------------------------------- definitions
def two_prod_err(a, b, p):
    s = 134217729.0
    ca = s * a; ah = ca - (ca - a); al = a - ah
    cb = s * b; bh = cb - (cb - b); bl = b - bh
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl


def edge(a, b, c, d):
    p = a * b
    q = c * d
    e = p - q
    z = e == 0
    if z.any():
        e = np.where(z, two_prod_err(a, b, p) - two_prod_err(c, d, q), e)
    return e


def rays(h, w, K, R, t, off, sub=(0.0, 0.0)):
    fx, fy, cx, cy = K
    c = np.arange(w, dtype=float)[None, :].repeat(h, 0)
    r = np.arange(h, dtype=float)[:, None].repeat(w, 1)
    x = (c + off[0]) + sub[0]
    y = (r + off[1]) + sub[1]
    dc = np.stack([(x - cx) / fx, (y - cy) / fy, np.ones_like(x)], -1).reshape(-1, 3)
    d = np.stack([(R[0, j] * dc[:, 0] + R[1, j] * dc[:, 1]) + R[2, j] * dc[:, 2] for j in range(3)], -1)
    o = -np.array([(R[0, j] * t[0] + R[1, j] * t[1]) + R[2, j] * t[2] for j in range(3)])
    return o, d, dc


def normals(tri):
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    n = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
                  e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                  e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], -1)
    nn = (n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1]) + n[:, 2] * n[:, 2]
    ok = (nn > 0) & np.isfinite(nn)
    l = np.sqrt(np.where(ok, nn, 1.0))
    return n / l[:, None], ok


def woop_closest(o, d, tri, live, chunk=192):
    """Per ray: (id or -1, t, U, V, W, det) by the SPEC 4.4 definition."""
    P = len(d)
    out_id = np.full(P, -1); out = np.zeros((P, 5))
    A = tri - o[None, None, :]  # (T,3,3): vertex-major, A[:,k] = vertex k - o
    for s in range(0, P, chunk):
        dd = d[s:s + chunk]
        ad = np.abs(dd)
        kz = np.argmax(ad, axis=1)
        kx = (kz + 1) % 3
        ky = (kx + 1) % 3
        dkz = dd[np.arange(len(dd)), kz]
        neg = dkz < 0
        kx, ky = np.where(neg, ky, kx), np.where(neg, kx, ky)
        dkx = dd[np.arange(len(dd)), kx]; dky = dd[np.arange(len(dd)), ky]
        sx = (dkx / dkz)[:, None]; sy = (dky / dkz)[:, None]; sz = (1.0 / dkz)[:, None]
        sh = []
        for k in range(3):
            q = A[:, k, :].T  # (3,T)
            qx, qy, qz = q[kx], q[ky], q[kz]  # (p,T)
            sh.append((qx - sx * qz, qy - sy * qz, qz))
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = sh
        U = edge(cx, by, cy, bx)
        V = edge(ax, cy, ay, cx)
        W = edge(bx, ay, by, ax)
        mixed = ((U < 0) | (V < 0) | (W < 0)) & ((U > 0) | (V > 0) | (W > 0))
        det = (U + V) + W
        with np.errstate(divide="ignore", invalid="ignore"):
            T = (U * (sz * az) + V * (sz * bz)) + W * (sz * cz)
            t = T / det
        ok = ~mixed & (det != 0) & (t >= NEAR) & (t <= FAR) & live[None, :]
        tm = np.where(ok, t, np.inf)
        best = tm.min(axis=1)
        cand = ok & (tm == best[:, None])
        hit = cand.any(axis=1)
        idx = np.argmax(cand, axis=1)
        rows = np.arange(len(dd))
        ids = np.where(hit, idx, -1)
        out_id[s:s + chunk] = ids
        vals = np.stack([t[rows, idx], U[rows, idx], V[rows, idx], W[rows, idx], det[rows, idx]], -1)
        out[s:s + chunk] = np.where(hit[:, None], vals, 0.0)
    return out_id, out


def mt_closest(dc, tri_cam, chunk=192):
    """Moller-Trumbore from the camera centre, closest t then lowest id."""
    P = len(dc)
    out_id = np.full(P, -1); out_t = np.zeros(P); out_uv = np.zeros((P, 2))
    a = tri_cam[:, 0]; e1 = tri_cam[:, 1] - a; e2 = tri_cam[:, 2] - a
    for s in range(0, P, chunk):
        D = dc[s:s + chunk][:, None, :]
        pv = np.cross(D, e2[None])
        det = np.einsum("tk,ptk->pt", e1, pv)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = -a[None]
            u = np.einsum("ptk,ptk->pt", np.broadcast_to(tv, pv.shape), pv) * inv
            qv = np.cross(np.broadcast_to(tv, pv.shape), e1[None])
            v = np.einsum("ptk,ptk->pt", D, qv) * inv
            t = np.einsum("tk,ptk->pt", e2, qv) * inv
        ok = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= NEAR) & (t <= FAR)
        tm = np.where(ok, t, np.inf)
        best = tm.min(axis=1)
        cand = ok & (tm == best[:, None])
        hit = cand.any(axis=1)
        out_id[s:s + chunk] = np.where(hit, np.argmax(cand, axis=1), -1)
        out_t[s:s + chunk] = np.where(hit, best, 0.0)
        rows = np.arange(len(D)); idx = np.argmax(cand, axis=1)
        out_uv[s:s + chunk] = np.where(hit[:, None], np.stack([u[rows, idx], v[rows, idx]], -1), 0.0)
    return out_id, out_t, out_uv


def sample(tex, u, v):
    th, tw = tex.shape[:2]
    x = u * tw - 0.5
    y = (1.0 - v) * th - 0.5
    x0 = np.floor(x); y0 = np.floor(y)
    fx = x - x0; fy = y - y0
    c0 = np.mod(x0, tw).astype(int); c1 = np.mod(x0 + 1.0, tw).astype(int)
    r0 = np.mod(y0, th).astype(int); r1 = np.mod(y0 + 1.0, th).astype(int)
    T = tex.astype(float) / 255.0
    top = (1.0 - fx)[:, None] * T[r0, c0] + fx[:, None] * T[r0, c1]
    bot = (1.0 - fx)[:, None] * T[r1, c0] + fx[:, None] * T[r1, c1]
    return (1.0 - fy)[:, None] * top + fy[:, None] * bot


def shade(mesh, nrm, d, ids, vals):
    P = len(d)
    col = np.zeros((P, 3))
    hit = ids >= 0
    l = np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])
    dh = d / l[:, None]
    for p in np.nonzero(hit)[0]:
        i = ids[p]
        n = nrm[i]
        s = 0.5 + 0.5 * abs((n[0] * dh[p, 0] + n[1] * dh[p, 1]) + n[2] * dh[p, 2])
        m = mesh["mat"][i]
        if m is None:
            alb = np.ones(3)
        elif m["tex"] is not None and mesh["uv"] is not None:
            t, U, V, W, det = vals[p]
            b0, b1, b2 = U / det, V / det, W / det
            uv = mesh["uv"][i]
            u = (b0 * uv[0, 0] + b1 * uv[1, 0]) + b2 * uv[2, 0]
            v = (b0 * uv[0, 1] + b1 * uv[1, 1]) + b2 * uv[2, 1]
            alb = sample(m["tex"], np.array([u]), np.array([v]))[0]
        elif m["kd"] is not None:
            alb = np.array(m["kd"])
        else:
            alb = np.ones(3)
        col[p] = alb * s
    return col


def quantize(c):
    return np.floor(255.0 * np.clip(c, 0.0, 1.0) + 0.5).astype(np.uint8)


def rot(axis, ang):
    axis = np.asarray(axis, float); axis = axis / np.linalg.norm(axis)
    x, y, z = axis; c, s = np.cos(ang), np.sin(ang); C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def render_case(mesh, h, w, K, R, t, off, ss):
    tri = mesh["tri"]
    nrm, live = normals(tri)
    o, d, dc = rays(h, w, K, R, t, off)
    ids, vals = woop_closest(o, d, tri, live)
    if ss == 1:
        col = shade(mesh, nrm, d, ids, vals)
    else:
        acc = np.zeros((h * w, 3))
        subs = [(i + 0.5) / ss - 0.5 for i in range(ss)]
        for sj in subs:
            for si in subs:
                o2, d2, _ = rays(h, w, K, R, t, off, (si, sj))
                i2, v2 = woop_closest(o2, d2, tri, live)
                acc = acc + shade(mesh, nrm, d2, i2, v2)
        col = acc / float(ss * ss)
    rgb = quantize(col).reshape(h, w, 3)
    tri_cam = np.einsum("ij,tkj->tki", R, tri) + t[None, None, :]
    mid, mdepth, muv = mt_closest(dc, tri_cam)
    bary = np.where((ids >= 0)[:, None], np.stack([vals[:, 2] / np.where(ids >= 0, vals[:, 4], 1), vals[:, 3] / np.where(ids >= 0, vals[:, 4], 1)], -1), 0.0)
    return rgb, ids, vals[:, 0].copy(), bary, mid, mdepth, muv


def main():
    chair = load_obj(os.path.join(MESHES, "toy_chair", "chair.obj"))
    snow = load_obj(os.path.join(MESHES, "snowman", "snowman.obj"))
    # synthetic: a plane grid whose vertices lie exactly on pixel rays
    g = []
    n = 8
    xs = [-0.4 + 0.1 * i for i in range(n + 1)]  # shared exactly by neighbours
    for j in range(n):
        for i in range(n):
            a, b, c, d = [xs[i], xs[j], 0], [xs[i + 1], xs[j], 0], [xs[i + 1], xs[j + 1], 0], [xs[i], xs[j + 1], 0]
            g += [[a, b, c], [a, c, d]]
    grid = synthetic(g)
    # coplanar overlapping quads (exact ties -> lowest id), plus a tilted one
    cop = synthetic([[[-0.3, -0.3, 0], [0.3, -0.3, 0], [0.3, 0.3, 0]], [[-0.3, -0.3, 0], [0.3, 0.3, 0], [-0.3, 0.3, 0]],
                     [[-0.2, -0.35, 0], [0.35, -0.2, 0], [0.0, 0.3, 0]], [[-0.3, -0.3, 0], [0.3, -0.3, 0], [0.3, 0.3, 0]],
                     [[-0.4, 0.0, -0.2], [0.4, 0.0, 0.2], [0.0, 0.4, 0.0]]])
    # an icosphere around the camera (camera inside a closed mesh)
    from importlib.machinery import SourceFileLoader
    mm = SourceFileLoader("mm", os.path.join(MESHES, "make_meshes.py")).load_module()
    sv, sf = mm.icosphere([0.0, 0.0, 0.0], 0.5, 2)
    sv = np.array([[float(np.float32(x)) for x in p] for p in sv])
    sphere = synthetic(sv[sf])

    I = np.eye(3)
    cases = [
        ("chair_a", chair, 72, 96, (110.0, 110.0, 47.5, 35.5), rot([1, 0, 0], np.pi - 0.4) @ rot([0, 1, 0], 2.5), [0.02, -0.03, 1.9], (0.0, 0.0), 1),
        ("chair_b", chair, 72, 96, (100.0, 130.0, 50.25, 33.0), rot([1.0, 0.2, 0.0], np.pi + 0.5) @ rot([0, 1, 0], -0.7), [-0.05, 0.04, 1.7], (0.5, 0.5), 1),
        ("snowman", snow, 64, 64, (95.0, 95.0, 31.5, 32.0), rot([0.0, 0.0, 1.0], np.pi) @ rot([0, 1, 0], 0.4), [0.0, 0.02, 1.5], (0.0, 1.0), 1),
        ("chair_ss2", chair, 36, 48, (50.0, 50.0, 23.5, 17.5), rot([1, 0, 0], np.pi - 0.3) @ rot([0.2, 1.0, 0.3], -2.0), [0.0, 0.0, 2.0], (0.0, 0.0), 2),
        ("grid", grid, 48, 64, (100.0, 100.0, 32.0, 24.0), I, [0.0, 0.0, 1.0], (0.0, 0.0), 1),
        ("coplanar", cop, 48, 64, (100.0, 100.0, 32.0, 24.0), I, [0.0, 0.0, 1.0], (0.0, 0.0), 1),
        ("inside", sphere, 48, 64, (40.0, 40.0, 31.5, 23.5), rot([1.0, 2.0, 3.0], 0.7), [0.01, -0.02, 0.03], (0.0, 0.0), 1),
    ]
    out = {}
    for name, mesh, h, w, K, R, t, off, ss in cases:
        t = np.asarray(t, float)
        rgb, ids, depth, bary, mid, mdepth, muv = render_case(mesh, h, w, K, R, t, off, ss)
        Image.fromarray(rgb, "RGB").save(os.path.join(HERE, f"{name}.png"))
        out[f"{name}/params"] = np.array([h, w, *K, *R.ravel(), *t, *off, ss], float)
        out[f"{name}/woop_id"] = np.where(ids >= 0, ids, 2**32 - 1).astype(np.uint32).reshape(h, w)
        out[f"{name}/woop_depth"] = depth.reshape(h, w)
        out[f"{name}/woop_bary"] = bary.reshape(h, w, 2)
        out[f"{name}/mt_id"] = np.where(mid >= 0, mid, 2**32 - 1).astype(np.uint32).reshape(h, w)
        out[f"{name}/mt_depth"] = mdepth.reshape(h, w)
        out[f"{name}/mt_bary"] = muv.reshape(h, w, 2)  # weights of vertices 1, 2
        if mesh["uv"] is None and all(m is None for m in mesh["mat"]):
            out[f"{name}/triangles"] = mesh["tri"].reshape(-1, 9)
        diff = (ids != mid).mean()
        print(f"{name}: {h}x{w} hits {int((ids >= 0).sum())}, woop vs MT differing ids {diff:.4%}")
    out = {k: np.ascontiguousarray(v) for k, v in out.items()}
    save_file(out, os.path.join(HERE, "golden.safetensors"))


if __name__ == "__main__":
    main()
