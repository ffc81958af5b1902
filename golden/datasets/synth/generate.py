"""Expected values for `src/dataset/synth.rs` (SPEC 8) from transforms3d
(the library the released code calls): `euler2mat(..., 'sxyz')` and the
released camera placement `set_extrinsic_spherical` (camera centre and
R_WC = euler2mat(pi, theta, phi) @ euler2mat(0, 0, -pi/2 + roll)).
Also the first outputs of SplitMix64 for seed 1234567 (reference algorithm
written out here in Python integers).

Regenerate: /work/venv/py/bin/python golden/datasets/synth/generate.py
"""
import json
from pathlib import Path

import numpy as np
import transforms3d

OUT = Path(__file__).resolve().parent


def splitmix64(seed, n):
    out, s, m = [], seed, (1 << 64) - 1
    for _ in range(n):
        s = (s + 0x9E3779B97F4A7C15) & m
        z = s
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & m
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & m
        out.append(z ^ (z >> 31))
    return out


def main():
    rng = np.random.default_rng(0)
    eul = []
    for _ in range(6):
        a = rng.uniform(-np.pi, np.pi, size=3)
        eul.append(dict(angles=a.tolist(), R=transforms3d.euler.euler2mat(*a, axes="sxyz").tolist()))
    cams = []
    for _ in range(6):
        rho, theta, phi = rng.uniform(0.8, 2.4), rng.uniform(0, np.pi / 2), rng.uniform(0, 2 * np.pi)
        roll = rng.uniform(-10, 10) * np.pi / 180
        t = np.array([rho * np.sin(theta) * np.cos(phi), rho * np.sin(theta) * np.sin(phi), rho * np.cos(theta)])
        R = transforms3d.euler.euler2mat(np.pi, theta, phi, axes="sxyz")
        R = R @ transforms3d.euler.euler2mat(0, 0, -np.pi / 2 + roll, axes="sxyz")
        cams.append(dict(rho=rho, theta=theta, phi=phi, roll=roll, R_wc=R.tolist(), centre=t.tolist()))
    sm = [str(v) for v in splitmix64(1234567, 5)]
    (OUT / "expected.json").write_text(json.dumps(dict(
        transforms3d=transforms3d.__version__, euler_sxyz=eul, cameras=cams,
        splitmix64_seed_1234567=sm), indent=1))


if __name__ == "__main__":
    main()
