"""Stage-one benchmark: `recon build` on synthetic captures (4 and 8 cameras) and the
Middlebury dino, against the issue's targets.

    .venv/bin/python benchmarks/recon_build.py [--cameras 4 8] [--subjects default child heavy tall loose hair]
        [--poses t a] [--scenes plain hard] [--seed 0] [--repeat] [--keep DIR] [--no-middlebury]

For each synthetic capture (a `track synth` body preset in a T- or A-pose, 656x490, in a plain
room or the ``hard`` one of track.synth.config.SCENES: the subject's shadow, props that the
background images lack, gain drift, clothes in the wall's colours) it prints:
  * the foreground masks that background subtraction gives against the true silhouettes (IoU);
  * the silhouette-only hull and the photo-consistent hull against the true mesh
    (pymeshlab two-sided distance, and the hull volume outside / inside the true body);
  * the built template against the true mesh posed as captured: two-sided mean/RMS/max surface
    distance, height error, silhouette IoU per view against the capture's masks (what the build
    sees) and against the true masks, colour error at the seen vertices and, at 20,000 area-uniform
    surface points, of the texture, of the vertex colours and of the floor (the same images baked
    onto the true mesh's vertices),
    colour error (CIELab Delta E after one global gain), and as a floor the colour error of
    baking the same images onto the *true* mesh in the same run;
  * the build time and the build's peak memory (measured in a child process); with --repeat,
    whether a second build of the same capture writes the same template bytes.
Then one markdown table of every capture.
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


SUBJECTS = ("default", "child", "heavy", "tall", "loose", "hair")


def synthetic(n_cams: int, seed: int, tmp: Path, body: str = "default", pose: str = "t", repeat: bool = False,
              scene: str = "plain") -> dict:
    import numpy as np
    import open3d as o3d
    import trimesh

    from recon.bake import bake_colours
    from recon.build import reconstruct_hull
    from recon.capture import load_capture
    from recon.images import read_image
    from recon.quality import colour_error, silhouette_ious, surface_distance
    from recon.template import load
    from recon.voxels import to_mesh, voxel_colouring
    from track import posefile
    from recon.silhouette import iou
    from track.synth import SynthConfig, synthesize
    from track.synth.config import SCENES

    name = f"{body}-{pose}-{n_cams}" + ("" if scene == "plain" else f"-{scene}")
    seq = tmp / f"synth-{name}"
    synthesize(SynthConfig(frames=1, cameras=n_cams, seed=seed, body=body, capture_pose=pose, **SCENES[scene]), seq,
               progress=False)
    true_t = load(seq / "gt" / "subject.npz")
    cp = seq / "gt" / "capture_pose.csv"
    true_pose = posefile.read_poses(cp)[1][0] if cp.is_file() else true_t.skeleton.rest_pose()
    truth = trimesh.Trimesh(true_t.posed_vertices(true_pose)[0], true_t.faces, vertex_colors=true_t.colors, process=False)
    ray = o3d.t.geometry.RaycastingScene()
    ray.add_triangles(o3d.core.Tensor(truth.vertices.astype(np.float32)), o3d.core.Tensor(truth.faces.astype(np.uint32)))
    cap = load_capture(seq)
    true_masks = [read_image(seq / "gt" / "tpose_masks" / f"{c.name}.png")[..., 0] > 127 for c in cap.cameras]
    out = {"subject": body, "capture_pose": pose, "cameras": n_cams, "scene": scene,
           "mask_iou": {c.name: round(iou(m, g), 4) for c, m, g in zip(cap.cameras, cap.masks, true_masks, strict=True)},
           "true_volume_l": round(truth.volume / 1e6, 2),
           "true_height_mm": round(float(np.ptp(truth.vertices[:, 2])), 1)}
    for hname, photo in (("silhouette_hull", False), ("photo_hull", True)):
        h = voxel_colouring(cap.cameras, cap.images, cap.masks, photo=photo)
        m = to_mesh(h)
        inside = ray.compute_occupancy(o3d.core.Tensor(h.centres().astype(np.float32))).numpy() > 0
        d = surface_distance(m.vertices, m.faces, truth.vertices, truth.faces)
        out[hname] = {"volume_l": round(h.volume_mm3 / 1e6, 2), "outside_body_l": round((~inside).sum() * h.voxel_mm ** 3 / 1e6, 2),
                      "inside_body_l": round(inside.sum() * h.voxel_mm ** 3 / 1e6, 2),
                      "surface_mean_mm": round(d["surface_mean_mm"], 2), "hull_to_true_mean_mm": round(d["template_to_reference_mean_mm"], 2)}
    builds = []
    for k in range(2 if repeat else 1):
        q = mp.get_context("spawn").Queue()
        path = tmp / f"t-{name}-{k}" / "subject.npz"
        p = mp.get_context("spawn").Process(target=_build_child, args=((seq, path), q))
        p.start()
        builds.append((q.get(), path))
        p.join()
    child, path = builds[0]
    t = load(path)
    V = t.posed_vertices(np.array(t.meta["capture_pose"]))[0]
    d = surface_distance(V, t.faces, truth.vertices, truth.faces)
    seen = np.zeros(t.n_vertices, bool)
    seen[t.meta["seen"]] = True
    ce = colour_error(V, t.colors, truth, seen)
    hull, _ = reconstruct_hull(cap, quiet=True)
    gains = np.array(hull.stats["camera_gains"])
    from recon.settings import BUILD

    fc, fseen = bake_colours(truth.vertices, truth.faces, cap.cameras, cap.images, cap.masks, gains=gains,
                             min_cos=BUILD.bake_min_cos)           # the build's own rule, on the true surface
    floor = colour_error(truth.vertices, fc, truth, fseen)
    # at area-uniform surface points, all three alike: the texture, the vertex colours
    # (interpolated) and the floor (the same images baked onto the true mesh's vertices)
    from recon.texture import surface_samples

    def interpolated(verts, faces, colours, n=20_000):
        m = trimesh.Trimesh(verts, faces, process=False)
        pts, fi = trimesh.sample.sample_surface(m, n, seed=0)
        b = trimesh.triangles.points_to_barycentric(m.triangles[fi], pts)
        return pts, np.einsum("nk,nkc->nc", np.clip(b, 0, 1), np.asarray(colours, float)[faces[fi]])

    area = {"vertex_colours": colour_error(*interpolated(V, t.faces, t.colors), truth)["colour_delta_e"],
            "floor_true_mesh": colour_error(*interpolated(truth.vertices, truth.faces, fc), truth)["colour_delta_e"]}
    if t.texture is not None:
        area["texture"] = colour_error(*surface_samples(V, t.faces, t.texture), truth)["colour_delta_e"]
    out["template"] = {k: round(v, 2) for k, v in d.items()}
    out["template"].update({"colour_delta_e": round(ce["colour_delta_e"], 2), "colour_delta_e_raw": round(ce["colour_delta_e_raw"], 2),
                            "colour_delta_e_floor_true_mesh": round(floor["colour_delta_e"], 2),
                            "colour_delta_e_surface": {k: round(v, 2) for k, v in area.items()},
                            "height_error_mm": round(float(np.ptp(V[:, 2]) - np.ptp(truth.vertices[:, 2])), 1),
                            "silhouette_iou_capture": {k: round(v, 4) for k, v in silhouette_ious(V, t.faces, cap.cameras, cap.masks).items()},
                            "silhouette_iou_true": {k: round(v, 4) for k, v in silhouette_ious(V, t.faces, cap.cameras, true_masks).items()}})
    out["build_seconds"] = round(child["seconds"], 1)
    out["build_peak_rss_mb"] = round(child["peak_rss_mb"])
    out["registration_steps"] = [(r["step"], round(r["template_to_hull_mean_mm"], 1)) for r in child["registration"]]
    if repeat:
        out["same_template_bytes"] = builds[0][1].read_bytes() == builds[1][1].read_bytes()
    targets = {4: 15.0, 8: 10.0}
    out["targets"] = {"surface_mean_mm<=": targets.get(n_cams), "silhouette_iou>=": 0.92, "colour_delta_e_above_floor<=": 1.0,
                      "seconds<=": 60.0 if n_cams <= 4 else 120.0, "peak_rss_mb<": 4096}
    return out


def summary_row(r: dict) -> str:
    t = r["template"]
    iou_c, iou_t = min(t["silhouette_iou_capture"].values()), min(t["silhouette_iou_true"].values())
    a = t["colour_delta_e_surface"]
    return (f"| {r['subject']} | {r['capture_pose'].upper()} | {r['cameras']} | {r['scene']} | {min(r['mask_iou'].values()):.3f} | "
            f"{t['surface_mean_mm']:.1f} | {iou_c:.3f} | "
            f"{iou_t:.3f} | {t['height_error_mm']:+.0f} | {t['colour_delta_e']:.1f} / {t['colour_delta_e_floor_true_mesh']:.1f} | "
            f"{a.get('texture', float('nan')):.1f} / {a['vertex_colours']:.1f} / {a['floor_true_mesh']:.1f} | "
            f"{r['build_seconds']:.0f} | {r['build_peak_rss_mb']} | {r.get('same_template_bytes', '')} |")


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
    ap.add_argument("--subjects", nargs="+", default=list(SUBJECTS), help=f"track synth --body presets ({', '.join(SUBJECTS)})")
    ap.add_argument("--poses", nargs="+", default=["t", "a"], help="capture poses: t (T-pose), a (A-pose)")
    ap.add_argument("--scenes", nargs="+", default=["plain"], help="plain, hard (see track.synth.config.SCENES)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", action="store_true", help="build every capture twice and compare the template bytes")
    ap.add_argument("--no-middlebury", action="store_true")
    ap.add_argument("--keep", help="folder to keep every capture and build in (templates, GLB, OBJ + texture, "
                                   "contact sheets); default a temporary folder")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        tmp = a.keep or scratch
        for n in a.cameras:
            for body in a.subjects:
                for pose in a.poses:
                    for scene in a.scenes:
                        r = synthetic(n, a.seed, Path(tmp), body, pose, repeat=a.repeat, scene=scene)
                        print(json.dumps({f"{body}-{pose}-{n}-{scene}": r}), flush=True)
                        rows.append(summary_row(r))
    print("| subject | pose | views | scene | mask IoU min | two-sided mm | IoU min (capture) | IoU min (true) | height err mm | "
          "Delta E / floor (seen vertices) | Delta E texture / vertex colours / floor (surface) | build s | peak MB | same bytes |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if not a.no_middlebury:
        print(json.dumps({"middlebury_dino": middlebury()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
