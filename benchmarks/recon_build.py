"""Stage-one benchmark: `recon build` on synthetic captures (4 and 8 cameras) and the
Middlebury dino, against the issue's targets.

    .venv/bin/python benchmarks/recon_build.py [--cameras 4 8] [--seed 0] [--no-middlebury]

For each synthetic capture (a `track synth` T-pose, 656x490) it prints:
  * the silhouette-only hull and the photo-consistent hull against the true mesh
    (pymeshlab two-sided distance, and the hull volume outside / inside the true body);
  * the built template against the true mesh: two-sided mean/RMS/max surface distance,
    colour error (CIELab Delta E after one global gain), and as a floor the colour error of
    baking the same images onto the *true* mesh in the same run;
  * the build time and the build's peak memory (measured in a child process).
For the dino: the silhouette IoU of the hull's projection in every good view.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _build_child(args, queue):
    from recon.build import build

    t0 = time.perf_counter()
    report = build(*args, quiet=True)
    queue.put({"seconds": time.perf_counter() - t0, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               "registration": report["registration"], "proportions": report["proportions"].get("shape")})


def synthetic(n_cams: int, seed: int, tmp: Path) -> dict:
    import numpy as np
    import open3d as o3d
    import trimesh

    from recon.bake import bake_colours
    from recon.build import reconstruct_hull
    from recon.capture import load_capture
    from recon.quality import colour_error, surface_distance
    from recon.template import load
    from recon.voxels import to_mesh, voxel_colouring
    from track.synth import SynthConfig, synthesize

    seq = tmp / f"synth{n_cams}"
    synthesize(SynthConfig(frames=1, cameras=n_cams, seed=seed), seq, progress=False)
    truth = trimesh.load(seq / "gt" / "subject_tpose.ply", process=False)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(truth.vertices.astype(np.float32)), o3d.core.Tensor(truth.faces.astype(np.uint32)))
    cap = load_capture(seq)
    out = {"cameras": n_cams, "true_volume_l": round(truth.volume / 1e6, 2)}
    for name, photo in (("silhouette_hull", False), ("photo_hull", True)):
        h = voxel_colouring(cap.cameras, cap.images, cap.masks, photo=photo)
        m = to_mesh(h)
        inside = scene.compute_occupancy(o3d.core.Tensor(h.centres().astype(np.float32))).numpy() > 0
        d = surface_distance(m.vertices, m.faces, truth.vertices, truth.faces)
        out[name] = {"volume_l": round(h.volume_mm3 / 1e6, 2), "outside_body_l": round((~inside).sum() * h.voxel_mm ** 3 / 1e6, 2),
                     "inside_body_l": round(inside.sum() * h.voxel_mm ** 3 / 1e6, 2),
                     "surface_mean_mm": round(d["surface_mean_mm"], 2), "hull_to_true_mean_mm": round(d["template_to_reference_mean_mm"], 2)}
    q = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=_build_child, args=((seq, tmp / f"t{n_cams}" / "subject.npz"), q))
    p.start()
    child = q.get()
    p.join()
    t = load(tmp / f"t{n_cams}" / "subject.npz")
    V = t.posed_vertices(np.array(t.meta["capture_pose"]))[0]
    d = surface_distance(V, t.faces, truth.vertices, truth.faces)
    seen = np.zeros(t.n_vertices, bool)
    seen[t.meta["seen"]] = True
    ce = colour_error(V, t.colors, truth, seen)
    hull, _ = reconstruct_hull(cap, quiet=True)
    gains = np.array(hull.stats["camera_gains"])
    fc, fseen = bake_colours(truth.vertices, truth.faces, cap.cameras, cap.images, cap.masks, gains=gains)
    floor = colour_error(truth.vertices, fc, truth, fseen)
    out["template"] = {k: round(v, 2) for k, v in d.items()}
    out["template"].update({"colour_delta_e": round(ce["colour_delta_e"], 2), "colour_delta_e_raw": round(ce["colour_delta_e_raw"], 2),
                            "colour_delta_e_floor_true_mesh": round(floor["colour_delta_e"], 2)})
    out["build_seconds"] = round(child["seconds"], 1)
    out["build_peak_rss_mb"] = round(child["peak_rss_mb"])
    out["registration_steps"] = [(r["step"], round(r["template_to_hull_mean_mm"], 1)) for r in child["registration"]]
    targets = {4: 15.0, 8: 10.0}
    out["targets"] = {"surface_mean_mm<=": targets.get(n_cams), "colour_delta_e<=": 10.0,
                      "seconds<=": 60.0 if n_cams <= 4 else 120.0, "peak_rss_mb<": 4096}
    return out


def middlebury() -> dict:
    from recon.build import reconstruct_hull
    from recon.capture import load_capture

    folder = ROOT.parent / "shared" / "data" / "middlebury" / "dinoSparseRing"
    if not folder.is_dir():
        return {"skipped": f"{folder} is absent"}
    cap = load_capture(folder)
    hull, _ = reconstruct_hull(cap, voxel_mm=0.5, quiet=True)
    ious = hull.stats["silhouette_iou"]
    return {"views": len(ious), "voxel_mm": 0.5, "min_iou": min(ious.values()), "median_iou": sorted(ious.values())[len(ious) // 2],
            "seconds": hull.stats["seconds"], "target_min_iou>=": 0.9, "iou": ious}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cameras", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-middlebury", action="store_true")
    a = ap.parse_args()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.cameras:
            res[f"synthetic_{n}_cameras"] = synthetic(n, a.seed, Path(tmp))
            print(json.dumps({f"synthetic_{n}_cameras": res[f"synthetic_{n}_cameras"]}, indent=1), flush=True)
    if not a.no_middlebury:
        res["middlebury_dino"] = middlebury()
        print(json.dumps({"middlebury_dino": res["middlebury_dino"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
