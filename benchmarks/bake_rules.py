"""Which views colour the surface: the texture's colour error under other baking rules.

    .venv/bin/python benchmarks/bake_rules.py [--subjects default heavy tall loose] [--rules 0.15:2 0.5:2 ...]
        [--work DIR]

A rule may add a third field, ``MIN_COS:POWER:OFFSET_MM``: the texture's texels then take their
colour where the views agree best within OFFSET_MM along the normal (``recon.bake_offsets``; the
build's default is ``recon.settings.BUILD.bake_offset_mm``; the floor is baked at the true surface
whatever the offset).

For each body preset (a T-pose capture, 4 views at 656x490, seed 0, made and built once in --work
by `track synth` and `recon build`), the built template's texture is baked again from the same
images under each rule ``MIN_COS:POWER`` (a view colours a point only when the cosine of its
viewing angle exceeds MIN_COS, weighted by cos^POWER), and so is the floor: the same images baked
by the same rule onto the true mesh's vertices. Printed: CIELab Delta E (after one gain) at
20,000 area-uniform surface points of the texture, of the floor, and their difference, as JSON
lines and one table. The build's own rule is ``recon.settings.BUILD.bake_min_cos`` with POWER 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", nargs="+", default=["default", "heavy", "tall", "loose"])
    ap.add_argument("--rules", nargs="+", default=["0.15:2", "0.3:2", "0.5:2", "0.7:2", "0.5:8", "0.5:1"])
    ap.add_argument("--work", default=str(ROOT / "out" / "bench-bake"))
    a = ap.parse_args()
    import numpy as np
    import trimesh

    from recon.bake import bake_colours
    from recon.build import build, reconstruct_hull
    from recon.capture import load_capture
    from recon.quality import colour_error
    from recon.template import load
    from recon.texture import bake_texture, surface_samples
    from track import posefile
    from track.synth import SynthConfig, synthesize

    def at_surface_points(verts, faces, colours, n=20_000):
        m = trimesh.Trimesh(verts, faces, process=False)
        pts, fi = trimesh.sample.sample_surface(m, n, seed=0)
        b = trimesh.triangles.points_to_barycentric(m.triangles[fi], pts)
        return pts, np.einsum("nk,nkc->nc", np.clip(b, 0, 1), np.asarray(colours, float)[faces[fi]])

    rules = [tuple(float(x) for x in (r.split(":") + ["0"])[:3]) for r in a.rules]
    rows = []
    for body in a.subjects:
        seq = Path(a.work) / f"capture-{body}"
        synthesize(SynthConfig(frames=1, cameras=4, seed=0, body=body, capture_pose="t"), seq, progress=False)
        path = Path(a.work) / f"template-{body}" / "subject.npz"
        if not path.is_file():
            build(seq, path, quiet=True)
        t, true_t = load(path), load(seq / "gt" / "subject.npz")
        cp = seq / "gt" / "capture_pose.csv"           # (A-pose captures; a T-pose capture is the rest pose)
        pose = posefile.read_poses(cp)[1][0] if cp.is_file() else true_t.skeleton.rest_pose()
        truth = trimesh.Trimesh(true_t.posed_vertices(pose)[0], true_t.faces, vertex_colors=true_t.colors, process=False)
        cap = load_capture(seq)
        hull, _ = reconstruct_hull(cap, quiet=True)
        gains = np.array(hull.stats["camera_gains"])
        V = t.posed_vertices(np.array(t.meta["capture_pose"]))[0]
        for min_cos, power, offset in rules:
            tex, fig = bake_texture(V, t.faces, t.texture.uvs, t.texture.uv_faces, cap.cameras, cap.images, cap.masks,
                                    size=t.texture.image.shape[0], gains=gains, min_cos=min_cos, power=power,
                                    offset_mm=offset)
            fc, _ = bake_colours(truth.vertices, truth.faces, cap.cameras, cap.images, cap.masks, gains=gains,
                                 min_cos=min_cos, power=power)
            te = colour_error(*surface_samples(V, t.faces, tex), truth)["colour_delta_e"]
            fl = colour_error(*at_surface_points(truth.vertices, truth.faces, fc), truth)["colour_delta_e"]
            rows.append({"subject": body, "min_cos": min_cos, "power": power, "offset_mm": offset, "texture": round(te, 2),
                         "floor": round(fl, 2), "above_floor": round(te - fl, 2),
                         "offset_mean_abs_mm": fig.get("offset_mean_abs_mm", 0.0)})
            print(json.dumps(rows[-1]), flush=True)
    print("\n| subject | min cos | power | offset mm | texture Delta E | floor | above the floor | mean abs offset mm |\n"
          "|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['subject']} | {r['min_cos']} | {r['power']:g} | {r['offset_mm']:g} | {r['texture']} | {r['floor']} | "
              f"{r['above_floor']} | {r['offset_mean_abs_mm']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
