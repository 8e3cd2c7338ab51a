"""The chosen-pixel rasteriser with vertex colours and with a texture, timed in one run.

    .venv/bin/python benchmarks/raster_speed.py [--particles 100] [--pixels 3000] [--repeats 7]

The generic template at the rest pose, jittered per particle, in the 4-camera ring at the tracker's
working level (328x245): ``recon.raster_points.rasterize_points`` on ``pixels`` random pixels per view
for particles x 4 views, once with vertex colours and once with a 256x256 texture over a 1024
atlas. Prints the median milliseconds of each and the ratio.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    from recon.camera import ring
    from recon.generic import default_template
    from recon.raster_points import rasterize_points
    from recon.texture import make_atlas

    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--pixels", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    t = default_template()
    cams = [c.scaled(0.5) for c in ring(4)]
    rng = np.random.default_rng(0)
    P = a.particles
    poses = np.repeat(t.skeleton.rest_pose()[None], P, 0)
    poses[:, :3] += rng.normal(0, 20, (P, 3))
    V = t.posed_vertices(poses)
    uv = np.stack([c.project(V, return_depth=True)[0] for c in cams], 1).reshape(P * 4, -1, 2)
    z = np.stack([c.project(V, return_depth=True)[1] for c in cams], 1).reshape(P * 4, -1)
    H, W = cams[0].height, cams[0].width
    pix = [np.sort(rng.choice(H * W, a.pixels, replace=False)) for _ in cams]
    view = np.tile(np.arange(4), P)
    cols = t.colors.astype(np.float32)
    uvs, uv_faces = make_atlas(t.vertices, t.faces, size=1024)
    tex = (uvs[uv_faces], rng.uniform(0, 255, (256, 256, 3)).astype(np.float32))
    runs = {"vertex colours": lambda: rasterize_points(uv, z, t.faces, cols, pix, H, W, view=view, cull_back_faces=True),
            "texture": lambda: rasterize_points(uv, z, t.faces, cols, pix, H, W, view=view, cull_back_faces=True,
                                                texture=tex)}
    for f in runs.values():
        f()   # compile
    times = {k: [] for k in runs}
    for _ in range(a.repeats):
        for k, f in runs.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) * 1000 for k, v in times.items()}
    for k, v in med.items():
        print(f"{k}: {v:.1f} ms for {P * 4} views x {a.pixels} pixels")
    print(f"texture / vertex colours: {med['texture'] / med['vertex colours']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
