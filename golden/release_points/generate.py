"""Goldens for the release's mesh points (issue 11, docs/release_points.md).

The released FocalPose code turns each database mesh into points with
trimesh 3.5.16: it loads the OBJ, collapses a multi-material scene into one
mesh by rebuilding every part as a plain processed mesh and concatenating
them, and uses that mesh's vertex array (float64). The database pads every
mesh to the largest vertex count (one RandomState(0) shared in database
order, draws with replacement), casts to float32, and the crop takes a fresh
RandomState(0).choice(n_pad, 2000, replace=False) of the padded points.

This script writes edge-case OBJ/MTL files under cases/, runs the release's
loading path on them and on the committed meshes, and stores the results in
release_points.safetensors plus index.json. It needs only the pinned
versions of requirements.txt beside it (no torch: the padding, the float32
cast and the index selection are plain copies, reproduced with numpy).

Run from the repository root:

    python3 -m venv /tmp/venv_rp
    /tmp/venv_rp/bin/pip install -r golden/release_points/requirements.txt
    /tmp/venv_rp/bin/python golden/release_points/generate.py
"""

import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import trimesh
from safetensors.numpy import save_file

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
CASES = HERE / "cases"

warnings.filterwarnings("ignore")
trimesh.util.log.setLevel("ERROR")
import logging  # noqa: E402

logging.getLogger("trimesh").setLevel(logging.CRITICAL)

COMMITTED = {
    "toy_chair": "golden/meshes/toy_chair/chair.obj",
    "snowman": "golden/meshes/snowman/snowman.obj",
    "blob": "golden/torch_reference/inputs/blob.obj",
    "toycar": "golden/torch_reference/inputs/toycar.obj",
    "two_tone": "golden/released/meshes/two_tone/two_tone.obj",
    "quad_torus": "golden/released/meshes/quad_torus/quad_torus.obj",
}


# ------------------------------------------------------------ release path
def release_mesh(path):
    """The release's MeshDataBase loading: trimesh.load on a Path, then a
    scene becomes one mesh (each part rebuilt from its vertices and faces
    with default processing, then concatenated in scene order)."""
    loaded = trimesh.load(Path(path))
    if isinstance(loaded, trimesh.Scene):
        if len(loaded.geometry) == 0:
            return None
        parts = [trimesh.Trimesh(vertices=g.vertices, faces=g.faces)
                 for g in loaded.geometry.values()]
        return trimesh.util.concatenate(tuple(parts))
    assert isinstance(loaded, trimesh.Trimesh)
    return loaded


def pad_ids(sizes):
    """Database padding: one RandomState(0) for the whole database, meshes in
    order; a short mesh gets choice(arange(n), n_max - n) appended."""
    n_max = max(sizes)
    rs = np.random.RandomState(0)
    out = []
    for n in sizes:
        ids = np.arange(n, dtype=np.int64)
        if n_max > n:
            extra = rs.choice(np.arange(n), size=n_max - n).astype(np.int64)
            ids = np.concatenate([ids, extra])
        out.append(ids)
    return out


def sample_ids(n_pad, k=2000):
    """sample_points(k, deterministic=True): assert k <= n_pad, then a fresh
    RandomState(0).choice(n_pad, k, replace=False), in drawn order."""
    if k > n_pad:
        return None
    return np.random.RandomState(0).choice(n_pad, size=k, replace=False).astype(np.int64)


# ------------------------------------------------------------ cases
def fmt(x):
    return repr(float(x))


def write(name, obj, mtl=None, mtl_name=None):
    CASES.mkdir(parents=True, exist_ok=True)
    with open(CASES / (name + ".obj"), "w", newline="") as f:
        f.write(obj)
    if mtl is not None:
        with open(CASES / (mtl_name or name + ".mtl"), "w", newline="") as f:
            f.write(mtl)


def grid(nx, ny, z=0.0, scale=0.1, off=(0.0, 0.0)):
    return [(off[0] + i * scale, off[1] + j * scale, z) for j in range(ny) for i in range(nx)]


def vlines(vs):
    return "".join("v {} {} {}\n".format(*map(fmt, v)) for v in vs)


def quads_of(nx, ny, base=1):
    q = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = base + j * nx + i
            q.append((a, a + 1, a + 1 + nx, a + nx))
    return q


MTL_AB = "newmtl matA\nKd 0.8 0.2 0.2\nmap_Kd missing_texture.png\n\nnewmtl matB\nKd 0.2 0.8 0.2\nNs 10\n"


def make_cases():
    cases = {}

    # 1. two MTL materials, used in three usemtl runs (A, B, A again); a
    # vertex shared by both materials; UVs.
    vs = grid(4, 3)
    vts = [(i / 3.0, j / 2.0) for j in range(3) for i in range(4)]
    q = quads_of(4, 3)
    body = "mtllib multi_material.mtl\n" + vlines(vs)
    body += "".join("vt {} {}\n".format(fmt(u), fmt(w)) for u, w in vts)
    tris = [(a, b, c) for a, b, c, d in q] + [(a, c, d) for a, b, c, d in q]
    body += "usemtl matA\n" + "".join("f {0}/{0} {1}/{1} {2}/{2}\n".format(*t) for t in tris[:4])
    body += "usemtl matB\n" + "".join("f {0}/{0} {1}/{1} {2}/{2}\n".format(*t) for t in tris[4:8])
    body += "usemtl matA\n" + "".join("f {0}/{0} {1}/{1} {2}/{2}\n".format(*t) for t in tris[8:])
    write("multi_material", body, MTL_AB)
    cases["multi_material"] = "two MTL materials in three usemtl runs (A, B, A); shared vertices"

    # 2. duplicate positions with different UVs (one material, defined):
    # a cube with per-face UVs (v shared, vt split), plus two separate v
    # lines at one position with equal UVs (merged) and with UVs that round
    # apart at 1e-4 (kept).
    cube = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    faces_q = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    body = "mtllib dup_pos_uv.mtl\nusemtl wood\n" + vlines(cube)
    body += "v 0.25 0.75 0.0\nv 0.25 0.75 0.0\nv 0.25 0.75 0.0\nv 0.25 0.75 0.0\nv 0.75 0.75 0.0\n"
    body += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.5\nvt 0.50004 0.5\nvt 0.50006 0.5\n"
    for fq in faces_q:
        a, b, c, d = fq
        body += "f {}/1 {}/2 {}/3\nf {}/1 {}/3 {}/4\n".format(a, b, c, a, c, d)
    body += "f 9/5 13/1 10/5\nf 11/6 13/2 12/7\n"
    write("dup_pos_uv", body, "newmtl wood\nKd 0.6 0.4 0.2\nmap_Kd wood.png\n")
    cases["dup_pos_uv"] = "shared v with several vt (split); equal positions with equal / 1e-4-different UVs"

    # 3. duplicate positions with different normals (no UVs, v//vn).
    body = vlines(cube)
    body += "v 0.1 0.2 0.3\nv 0.1 0.2 0.3\nv 0.9 0.9 0.9\n"
    body += "vn 1 0 0\nvn -1 0 0\nvn 0 1 0\nvn 0 -1 0\nvn 0 0 1\nvn 0 0 -1\nvn 0 0 1.004\nvn 0 0 1.006\n"
    for k, fq in enumerate(faces_q):
        a, b, c, d = fq
        n = k + 1
        body += "f {0}//{4} {1}//{4} {2}//{4}\nf {0}//{4} {2}//{4} {3}//{4}\n".format(a, b, c, d, n)
    body += "f 9//5 10//7 11//5\nf 9//8 10//5 11//8\n"
    write("dup_pos_normals", body)
    cases["dup_pos_normals"] = "v//vn faces: shared v with different vn split; normals equal at 1e-2 merge"

    # 4. all quads, plain indices, one unreferenced vertex.
    vs = grid(5, 4, z=0.25)
    body = "# quads\n" + vlines(vs) + "v 9 9 9\n"
    body += "".join("f {} {} {} {}\n".format(*f) for f in quads_of(5, 4))
    write("quads", body)
    cases["quads"] = "all faces quads (plain), one unreferenced vertex"

    # 5. all quads with UVs and a defined material (8 columns: UVs dropped).
    vs = grid(3, 3)
    body = "mtllib quads_uv.mtl\nusemtl m\n" + vlines(vs) + vlines([vs[4]])
    body += "".join("vt {} {}\n".format(fmt(i / 9.0), fmt(1 - i / 9.0)) for i in range(10))
    qs = quads_of(3, 3)
    qs[3] = (qs[3][0], qs[3][1], qs[3][2], 10)
    body += "".join("f {0}/{0} {1}/{1} {2}/{2} {3}/{3}\n".format(*f) for f in qs)
    write("quads_uv", body, "newmtl m\nKd 1 1 1\n")
    cases["quads_uv"] = "all quads v/vt with a defined material: the loader ignores their UVs"

    # 6. triangles and quads mixed, v/vt/vn (slow fallback path, quads split).
    vs = grid(4, 4, z=-0.1)
    body = "mtllib mixed_tri_quad.mtl\nusemtl m\n" + vlines(vs)
    body += "".join("vt {} {}\n".format(fmt((i % 4) / 3.0), fmt((i // 4) / 3.0)) for i in range(16))
    body += "vt 0.123 0.456\nvn 0 0 1\nvn 0 0 -1\n"
    for k, (a, b, c, d) in enumerate(quads_of(4, 4)):
        if k % 2 == 0:
            body += "f {0}/{0}/1 {1}/{1}/1 {2}/{2}/1 {3}/{3}/1\n".format(a, b, c, d)
        else:
            body += "f {0}/{0}/2 {1}/17/2 {2}/{2}/2\nf {0}/{0}/1 {2}/{2}/1 {3}/{3}/1\n".format(a, b, c, d)
    write("mixed_tri_quad", body, "newmtl m\nKd 0.5 0.5 0.5\n")
    cases["mixed_tri_quad"] = "triangles + quads v/vt/vn (per-line fallback parser)"

    # 7. all pentagons (vectorised parser keeps 5-wide faces).
    ring = [(np.cos(2 * np.pi * k / 5) * 0.3, np.sin(2 * np.pi * k / 5) * 0.3, 0.0) for k in range(5)]
    ring2 = [(x, y, 0.2) for x, y, _ in ring]
    body = vlines(ring) + vlines(ring2) + "v 0 0 5\n"
    body += "f 1 2 3 4 5\nf 10 9 8 7 6\nf 1 2 7 6 1\n"
    write("ngons", body)
    cases["ngons"] = "every face a pentagon (vectorised parser, 5-wide faces kept)"

    # 8. triangles, quads, pentagons, a hexagon mixed (fallback skips >4).
    vs = grid(4, 3, z=0.5) + [(2.0, 2.0, 2.0), (2.5, 2.0, 2.0), (3.0, 2.5, 2.0)]
    body = "mtllib ngons_mixed.mtl\n" + vlines(vs)
    body += "usemtl p\nf 1 2 6\nf 2 3 7 6\nf 3 4 8 7 13\nf 13 14 15 9 10 11\nf 5 6 10 9\n"
    body += "usemtl q\nf 6 7 11\nf 14 15 12 8 4\nf 7 8 12\n"
    write("ngons_mixed", body, "newmtl p\nKd 1 0 0\nnewmtl q\nKd 0 0 1\n")
    cases["ngons_mixed"] = "tri/quad/pentagon/hexagon mixed in two materials; vertices only in n-gons dropped"

    # 9. negative (relative) indices, with vt; trimesh reads -k as k+1 from the end.
    vs = grid(3, 2, z=0.3)
    body = "mtllib negative_indices.mtl\nusemtl m\n"
    body += vlines(vs[:3]) + "vt 0 0\nvt 1 0\nvt 1 1\n" + "f -3/-3 -2/-2 -1/-1\n"
    body += vlines(vs[3:]) + "vt 0 1\nvt 0.5 0.5\nvt 0.25 0.75\n" + "f -3/-3 -2/-2 -1/-1\nf 1/1 -1/-1 -4/-4\n"
    write("negative_indices", body, "newmtl m\nKd 0.3 0.3 0.3\n")
    cases["negative_indices"] = "relative face indices -1..-4 (vertex and vt)"

    # 10. OBJ naming an MTL file that does not exist (UV split lost).
    body = "mtllib no_such_file.mtl\nusemtl wood\n" + vlines(cube)
    body += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
    for fq in faces_q:
        a, b, c, d = fq
        body += "f {}/1 {}/2 {}/3\nf {}/1 {}/3 {}/4\n".format(a, b, c, a, c, d)
    write("missing_mtl", body)
    cases["missing_mtl"] = "mtllib names a missing file; the same cube as dup_pos_uv"

    # 11. comments, objects, groups, smoothing, blank lines, a leading blank.
    vs = grid(3, 3, z=0.7)
    body = "\n\n# a comment\n# another: v 1 2 3\nmtllib comments_groups.mtl\n\no first_object\ng group_one\n"
    body += vlines(vs[:5]) + "vt 0 0\nvt 1 0\nvt 0 1\ns 1\nusemtl mA\n"
    body += "f 1/1 2/2 4/3\n# between faces\nf 2/1 5/2 4/3\ng group_two\no second\n"
    body += vlines(vs[5:]) + "s off\nf 2/1 3/2 5/3\nusemtl mB\nf 3/1 6/2 5/3\n\n  v 5 5 5\nf 5/1 6/2 8/3\nf 6/1 9/2 8/3\nf 4/1 5/2 7/3\n"
    body += "g\n# trailing comment\n"
    write("comments_groups", body, "# materials\nnewmtl mA\nKa 0 0 0\nKd 1 0 0\nillum 2\nnewmtl mB\nKd 0 1 0\n")
    cases["comments_groups"] = "comments, o/g/s lines, blank lines, an indented v line (ignored)"

    # 12. no UVs, exact duplicate positions, -0.0 vs 0.0, unreferenced vertices.
    body = "v 0.0 0.0 0.0\nv -0.0 0.0 0.0\nv 1 0 0\nv 0 1 0\nv 1 0 0\nv 7 7 7\nv 0 0 1\n"
    body += "f 2 3 4\nf 1 5 7\nf 4 5 7\n"
    write("no_uv", body)
    cases["no_uv"] = "plain triangles, duplicate positions, -0.0 vs 0.0, unreferenced vertex"

    # 13. tiny coordinates (|x| * 1e8 < 2^20: integer-xor hash path).
    rng = np.random.RandomState(13)
    vs = [tuple(r) for r in (rng.uniform(-0.0100, 0.0100, size=(40, 3)))]
    vs += [vs[3], (vs[5][0] + 3e-9, vs[5][1], vs[5][2])]
    body = vlines(vs) + "".join("f {} {} {}\n".format(3 * i + 1, 3 * i + 2, 3 * i + 3) for i in range(13))
    body += "f 41 42 1\n"
    write("small_coords", body)
    cases["small_coords"] = "coordinates under 0.0105 (xor hash of rounded rows); near duplicates"

    # 14. large coordinates (|x| * 1e8 > 2^31: int32 wrap), with UVs.
    vs = [tuple(r) for r in (rng.uniform(-100, 100, size=(30, 3)))]
    vs += [(vs[0][0] + 42.94967296, vs[0][1], vs[0][2])]
    body = "mtllib large_coords.mtl\nusemtl m\n" + vlines(vs)
    body += "".join("vt {} {}\n".format(fmt(u), fmt(w)) for u, w in rng.uniform(0, 1, size=(31, 2)))
    body += "".join("f {0}/{0} {1}/{1} {2}/{2}\n".format(3 * i + 1, 3 * i + 2, 3 * i + 3) for i in range(10))
    body += "f 31/31 2/2 3/3\n"
    write("large_coords", body, "newmtl m\nKd 0.1 0.1 0.1\n")
    cases["large_coords"] = "coordinates up to 100 (rounded 1e8 rows wrap in int32), UVs"

    # 15. near duplicates around the 1e-8 rounding grid (half-even ties).
    base = [0.125, -0.375, 0.0625]
    vs = []
    for d in (0.0, 4e-9, 5e-9, 6e-9, -4e-9, -5e-9, 1e-8, 1.5e-8, 2.5e-8, 1e-12):
        vs.append((base[0] + d, base[1], base[2]))
        vs.append((base[0], base[1] - d, base[2] + d))
    vs.append((0.5, 0.5, 0.5))
    body = vlines(vs) + "".join("f {} {} 21\n".format(i + 1, i + 2) for i in range(0, 20, 2))
    write("near_dups", body)
    cases["near_dups"] = "positions within 1e-8 of each other (round half even of x * 1e8)"

    # 16. vertex colours on v lines.
    vs = grid(3, 2, z=0.1)
    body = "".join("v {} {} {} 0.5 0.25 1.0\n".format(*map(fmt, v)) for v in vs)
    body += "f 1 2 5\nf 1 5 4\nf 2 3 6\nf 2 6 5\n"
    write("vertex_colors", body)
    cases["vertex_colors"] = "v lines with RGB colours (first three values are the position)"

    # 17. CRLF line endings, UVs, defined material.
    vs = grid(3, 2, z=0.9)
    body = "mtllib crlf.mtl\r\nusemtl m\r\n" + vlines(vs).replace("\n", "\r\n")
    body += "vt 0 0\r\nvt 1 0\r\nvt 1 1\r\nvt 0 1\r\n"
    body += "f 1/1 2/2 5/3\r\nf 1/1 5/3 4/4\r\nf 2/2 3/1 6/4\r\nf 2/3 6/4 5/1\r\n"
    write("crlf", body, "newmtl m\r\nKd 1 1 1\r\n")
    cases["crlf"] = "CRLF line endings"

    # 18. mtllib mentioned in a comment first: the loader takes that line.
    body = "# this model has no mtllib of its own\nmtllib comment_mtllib.mtl\nusemtl wood\n" + vlines(cube)
    body += "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
    for fq in faces_q:
        a, b, c, d = fq
        body += "f {}/1 {}/2 {}/3\nf {}/1 {}/3 {}/4\n".format(a, b, c, a, c, d)
    write("comment_mtllib", body, "newmtl wood\nKd 1 1 1\n")
    cases["comment_mtllib"] = "the first 'mtllib' substring is inside a comment (materials lost)"

    # 19. faces before any usemtl, a usemtl absent from the MTL, a defined one.
    vs = grid(4, 2, z=0.4)
    body = "mtllib three_groups.mtl\n" + vlines(vs) + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0.5 0.5\n"
    body += "f 1/1 2/2 6/3\nf 1/1 6/3 5/4\n"
    body += "usemtl not_in_mtl\nf 2/1 3/2 7/3\nf 2/4 7/3 6/1\n"
    body += "usemtl real\nf 3/1 4/2 8/3\nf 3/4 8/3 7/2\n"
    body += "usemtl not_in_mtl\nf 1/4 2/4 6/4\n"
    write("three_groups", body, "newmtl real\nKd 0.5 0.5 0.5\n")
    cases["three_groups"] = "faces with no usemtl, with an undefined material and with a defined one"

    # 20. vt with three components, quads in the fallback path.
    vs = grid(3, 3, z=-0.3)
    body = "mtllib vt_uvw.mtl\nusemtl m\n" + vlines(vs)
    body += "".join("vt {} {} 0\n".format(fmt(i / 8.0), fmt((8 - i) / 8.0)) for i in range(9))
    body += "f 1/1 2/2 5/5 4/4\nf 2/2 3/3 6/6\nf 2/9 6/6 5/5\nf 4/4 5/5 8/8 7/7\nf 5/5 6/6 9/9 8/8\n"
    write("vt_uvw", body, "newmtl m\nKd 0.9 0.9 0.9\n")
    cases["vt_uvw"] = "vt u v w lines; tri/quad mix"

    # 21-22. inputs the release cannot load (trimesh raises).
    write("index_out_of_range", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n")
    cases["index_out_of_range"] = "a face index past the vertex count (trimesh raises IndexError)"
    write("vt_out_of_range", "mtllib vt_out_of_range.mtl\nusemtl m\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/2 3/1\n",
          "newmtl m\nKd 1 1 1\n")
    cases["vt_out_of_range"] = "a vt index past the vt count (trimesh raises IndexError)"
    write("no_faces", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    cases["no_faces"] = "vertices but no faces (the release gets no mesh)"
    write("bad_color", "mtllib bad_color.mtl\nusemtl m\nv 0 0 0\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 1\n"
          "f 1/1 3/1 4/1\nf 2/2 3/1 4/1\n", "newmtl m\nKd 0.5 0.5\nnewmtl n\nKd 1 1 1\n")
    cases["bad_color"] = "an MTL colour with two values: trimesh drops every material of the file"
    return cases


def make_fuzz(count=24):
    """Small random OBJ files within the supported grammar: a few positions
    on a coarse grid (so some coincide) plus noise below and above the 1e-8
    merge grid, random vt/vn, random face formats, materials and relative
    indices."""
    rng = np.random.RandomState(20240611)
    names = {}
    for k in range(count):
        name = "fuzz_{:02d}".format(k)
        nv = int(rng.randint(4, 40))
        scale = [0.004, 0.5, 30.0][k % 3]
        pos = rng.randint(-3, 4, size=(nv, 3)) * (scale / 3)
        noise = rng.choice([0.0, 0.0, 3e-9, 6e-9, 2e-8, 1e-6], size=(nv, 3)) * rng.choice([-1, 1], size=(nv, 3))
        pos = pos + noise * (scale if scale > 1 else 1)
        if k % 5 == 0:
            pos[rng.randint(nv)] = -0.0
        nvt = int(rng.randint(1, 12))
        vt = np.round(rng.uniform(0, 1, size=(nvt, 2)), int(rng.choice([2, 4, 6])))
        nvn = int(rng.randint(1, 6))
        vn = rng.choice([0.0, 1.0, -1.0, 0.5, 0.004, 0.006], size=(nvn, 3))
        fmt_kind = ["v", "v/vt", "v//vn", "v/vt/vn"][int(rng.randint(4))]
        mats = [None, "a", "b", "zz"][: int(rng.randint(1, 5))]
        use_mtl = bool(rng.randint(2))
        nf = int(rng.randint(1, 14))
        lines = []
        if use_mtl:
            lines.append("mtllib {}.mtl".format(name))
        for p in pos:
            lines.append("v {} {} {}".format(*map(fmt, p)))
        for t in vt:
            lines.append("vt {} {}".format(fmt(t[0]), fmt(t[1])))
        for n in vn:
            lines.append("vn {} {} {}".format(*map(fmt, n)))
        quad_mode = int(rng.randint(3))  # 0 tris, 1 all quads, 2 mixed
        current = None
        for fi in range(nf):
            m = mats[int(rng.randint(len(mats)))]
            if m != current and m is not None:
                lines.append("usemtl " + m)
                current = m
            nverts = 3 if quad_mode == 0 else 4 if quad_mode == 1 else int(rng.choice([3, 4]))
            ids = rng.choice(nv, size=nverts, replace=False) + 1
            toks = []
            for i in ids:
                ti = int(rng.randint(nvt)) + 1
                ni = int(rng.randint(nvn)) + 1
                vi = int(i)
                if k % 4 == 3 and rng.randint(3) == 0:
                    vi = vi - nv - 1  # relative form of the same vertex
                    ti = ti - nvt - 1
                toks.append({"v": "{}".format(vi), "v/vt": "{}/{}".format(vi, ti),
                             "v//vn": "{}//{}".format(vi, ni),
                             "v/vt/vn": "{}/{}/{}".format(vi, ti, ni)}[fmt_kind])
            lines.append("f " + " ".join(toks))
        mtl = None
        if use_mtl:
            mtl = "newmtl a\nKd 1 0 0\nnewmtl b\nKd 0 1 0\n"
        write(name, "\n".join(lines) + "\n", mtl)
        names[name] = "random: {} faces of {} vertices, {}, quad mode {}, materials {}, mtl {}".format(
            nf, nv, fmt_kind, quad_mode, [m for m in mats], use_mtl)
    return names


# ------------------------------------------------------------ main
def main():
    for old in CASES.glob("*") if CASES.exists() else []:
        old.unlink()
    cases = make_cases()
    cases.update(make_fuzz())

    meshes = {}
    for name, rel in COMMITTED.items():
        meshes[name] = {"path": rel, "about": "committed mesh"}
    for name, about in cases.items():
        meshes["case_" + name] = {"path": "golden/release_points/cases/{}.obj".format(name), "about": about}

    tensors = {}
    index = {
        "generator": "golden/release_points/generate.py",
        "versions": {"python": sys.version.split()[0], "numpy": np.__version__,
                     "trimesh": trimesh.__version__},
        "doc": "docs/release_points.md",
        "n_points": 2000,
        "meshes": {},
        "batched": {},
    }
    verts = {}
    for name, info in meshes.items():
        path = REPO / info["path"]
        text = path.read_bytes()
        entry = {"path": info["path"], "about": info["about"],
                 "v_lines": text.count(b"\nv ") + int(text.startswith(b"v "))}
        try:
            mesh = release_mesh(path)
            if mesh is None:
                raise ValueError("empty scene: no geometry")
            v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
            if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
                raise ValueError("vertex array of shape {}".format(v.shape))
        except Exception as e:  # noqa: BLE001 -- the outcome is the golden
            entry["outcome"] = "error"
            entry["error"] = "{}: {}".format(type(e).__name__, str(e).splitlines()[0] if str(e) else "")
            index["meshes"][name] = entry
            continue
        entry["outcome"] = "ok"
        entry["vertex_count"] = int(len(v))
        verts[name] = v
        tensors[name + ".vertices_f64"] = v
        tensors[name + ".vertices_f32"] = v.astype(np.float32)
        ids = sample_ids(len(v))
        if ids is None:
            entry["sample_points_2000"] = "AssertionError: n_points 2000 > {} points".format(len(v))
        else:
            entry["sample_points_2000"] = "ok"
            tensors[name + ".sample_ids"] = ids
            tensors[name + ".sample_points_f32"] = v.astype(np.float32)[ids]
        index["meshes"][name] = entry

    for bname, members in {"pair": ["toy_chair", "toycar"],
                           "triple": ["snowman", "toy_chair", "blob"]}.items():
        sizes = [len(verts[m]) for m in members]
        pids = pad_ids(sizes)
        padded = np.stack([verts[m][p] for m, p in zip(members, pids)]).astype(np.float32)
        sids = sample_ids(padded.shape[1])
        tensors["batched_{}.points_f32".format(bname)] = padded
        for i, p in enumerate(pids):
            tensors["batched_{}.pad_ids_{}".format(bname, i)] = p
        b = {"meshes": members, "sizes": sizes, "n_pad": int(padded.shape[1])}
        if sids is None:
            b["sample_points_2000"] = "AssertionError"
        else:
            b["sample_points_2000"] = "ok"
            tensors["batched_{}.sample_ids".format(bname)] = sids
            tensors["batched_{}.sample_points_f32".format(bname)] = padded[:, sids]
        index["batched"][bname] = b

    # safetensors writes the raw buffer: make every array C-contiguous first
    tensors = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    save_file(tensors, str(HERE / "release_points.safetensors"))
    os.chmod(HERE / "release_points.safetensors", 0o644)
    with open(HERE / "index.json", "w") as f:
        json.dump(index, f, indent=1, sort_keys=True)
        f.write("\n")
    for name, e in index["meshes"].items():
        print("{:28s} {:6s} {:>6} v-lines {:>5}  {}".format(
            name, e["outcome"], e.get("vertex_count", "-"), e["v_lines"],
            e.get("error", e.get("sample_points_2000", ""))))


if __name__ == "__main__":
    main()
