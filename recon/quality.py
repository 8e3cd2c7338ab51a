"""Mesh-quality metrics for ``recon check``, and comparison against a stored baseline.

* topology (pymeshlab): two-manifold, holes, boundary edges, components, watertight;
  self-intersecting faces; triangle quality ``4 sqrt(3) A / (a^2 + b^2 + c^2)`` (1 = equilateral);
* against a reference mesh: the two-sided surface distance by pymeshlab's Hausdorff filter
  (mean, RMS, max, each direction and both), and the colour error: mean CIELab Delta E (1976)
  between each seen template vertex and the reference colour at its closest point — raw, and
  after one global per-channel gain (an exposure difference between capture and reference); for
  a textured template also the texture's, at 20,000 area-uniform points of its surface;
* against images: the silhouette IoU of the template's projection in each view;
* against the visual hull (no ground truth needed): the mean distance from the template's
  surface to the hull's and back.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from .colour import rgb_to_lab
from .errors import InputError


def topology(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Topology and triangle quality of a mesh, vertices (V, 3) and faces (F, 3), by pymeshlab: counts,
    two-manifold, watertight, boundary edges, holes, components, self-intersecting faces, face quality mean and
    5th percentile (1 = equilateral), degenerate faces (quality < 1e-3)."""
    import pymeshlab as ml

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    t = ms.get_topological_measures()
    ms.compute_selection_by_self_intersections_per_face()
    selfx = ms.current_mesh().selected_face_number()
    tri = np.asarray(vertices)[np.asarray(faces)]
    a = np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1)
    b = np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1)
    c = np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    q = 4 * np.sqrt(3) * area / np.maximum(a * a + b * b + c * c, 1e-12)
    return {
        "vertices": int(len(vertices)), "faces": int(len(faces)),
        "two_manifold": bool(t["is_mesh_two_manifold"]),
        "watertight": bool(t["is_mesh_two_manifold"] and t["boundary_edges"] == 0),
        "boundary_edges": int(t["boundary_edges"]), "holes": int(t["number_holes"]),
        "components": int(t["connected_components_number"]),
        "self_intersecting_faces": int(selfx),
        "face_quality_mean": float(q.mean()), "face_quality_p05": float(np.percentile(q, 5)),
        "degenerate_faces": int((q < 1e-3).sum()),
    }


def surface_distance(vertices, faces, ref_vertices, ref_faces, *, samples: int = 50_000) -> dict:
    """Two-sided surface distance (mm) by pymeshlab's Hausdorff filter."""
    import pymeshlab as ml

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    ms.add_mesh(ml.Mesh(np.asarray(ref_vertices, np.float64), np.asarray(ref_faces, np.int32)))
    ab = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplenum=samples, sampleface=True)
    ba = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, samplenum=samples, sampleface=True)
    return {
        "template_to_reference_mean_mm": ab["mean"], "reference_to_template_mean_mm": ba["mean"],
        "surface_mean_mm": (ab["mean"] + ba["mean"]) / 2,
        "surface_rms_mm": float(np.sqrt((ab["RMS"] ** 2 + ba["RMS"] ** 2) / 2)),
        "surface_max_mm": max(ab["max"], ba["max"]),
    }


def _lab(rgb: np.ndarray) -> np.ndarray:
    return rgb_to_lab(np.asarray(rgb, np.float32).reshape(-1, 3))


def _reference_colours(ref_mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """The reference's interpolated vertex colour (N, 3) at the closest surface point of each point:
    trimesh's exact closest point, or, when points lie so far from the reference that trimesh's
    candidate search runs out of memory (a template that does not fit), the nearest of 400,000
    surface samples (about 2 mm apart on a body)."""
    cols = ref_mesh.visual.vertex_colors[:, :3].astype(float)
    try:
        closest, _, tri = trimesh.proximity.closest_point(ref_mesh, points)
    except MemoryError:
        from scipy.spatial import cKDTree

        rng = np.random.default_rng(0)
        tri = rng.choice(len(ref_mesh.faces), 400_000, p=ref_mesh.area_faces / ref_mesh.area)
        r = rng.random((len(tri), 2))
        flip = r.sum(1) > 1
        r[flip] = 1 - r[flip]
        bary = np.c_[1 - r.sum(1), r]
        samples = np.einsum("nk,nkc->nc", bary, ref_mesh.triangles[tri])
        _, nn = cKDTree(samples).query(points)
        return np.einsum("vk,vkc->vc", bary[nn], cols[ref_mesh.faces[tri[nn]]])
    bary = trimesh.triangles.points_to_barycentric(ref_mesh.triangles[tri], closest)
    return np.einsum("vk,vkc->vc", np.clip(bary, 0, 1), cols[ref_mesh.faces[tri]])


def _colour_figures(ours: np.ndarray, ref_rgb: np.ndarray) -> dict:
    """Mean CIELab Delta E between colours ``ours`` and ``ref_rgb`` (N, 3), raw and after one
    least-squares gain per channel."""
    raw = np.linalg.norm(_lab(ours) - _lab(ref_rgb), axis=1)
    gain = (ours * ref_rgb).sum(0) / np.maximum((ours * ours).sum(0), 1e-9)   # least-squares gain per channel
    corr = np.linalg.norm(_lab(np.clip(ours * gain, 0, 255)) - _lab(ref_rgb), axis=1)
    return {"colour_delta_e_raw": float(raw.mean()), "colour_delta_e": float(corr.mean()),
            "colour_gain": gain.round(4).tolist(), "colour_vertices": len(ours)}


def colour_error(vertices, colors, ref_mesh: trimesh.Trimesh, seen: np.ndarray | None = None) -> dict:
    """Mean CIELab Delta E between vertex colours and the reference's at the closest points
    (of the ``seen`` vertices only, when given)."""
    V = np.asarray(vertices, np.float64)
    sel = np.ones(len(V), bool) if seen is None else np.asarray(seen, bool)
    return _colour_figures(np.asarray(colors, float)[sel], _reference_colours(ref_mesh, V[sel]))


def colour_errors(vertices, colors, ref_mesh: trimesh.Trimesh, seen: np.ndarray) -> dict:
    """``colour_error`` over every vertex, and over the ``seen`` ones as ``colour_delta_e_seen`` and
    ``colour_seen_vertices``, from one closest-point lookup."""
    ref_rgb = _reference_colours(ref_mesh, np.asarray(vertices, np.float64))
    ours, sel = np.asarray(colors, float), np.asarray(seen, bool)
    by_seen = _colour_figures(ours[sel], ref_rgb[sel])
    return {**_colour_figures(ours, ref_rgb), "colour_delta_e_seen": by_seen["colour_delta_e"],
            "colour_seen_vertices": by_seen["colour_vertices"]}


def silhouette_ious(vertices, faces, cameras, masks) -> dict:
    """Per camera name, the IoU of the mesh's silhouette (vertices (V, 3) mm, faces (F, 3)) with that view's mask
    (H, W) bool."""
    return dict(zip([c.name for c in cameras], silhouette_ious_many(np.asarray(vertices)[None], faces, cameras,
                                                                    masks)[0].tolist(), strict=True))


def silhouette_ious_many(vertices, faces, cameras, masks, *, images_per_call: int = 32) -> np.ndarray:
    """(P, C) IoUs of P posed meshes (vertices (P, V, 3) mm) with each camera's mask: the same
    figures as ``silhouette_ious`` per mesh, rasterised up to ``images_per_call`` images a call
    (views of one size share a call, so the kernel runs them in parallel)."""
    from .raster_mask import rasterize_mask

    V = np.asarray(vertices, np.float64)
    if V.ndim != 3 or V.shape[2] != 3:
        raise ValueError(f"vertices must be (P, V, 3), got {V.shape}")
    cams = list(cameras)
    M = [np.asarray(m, bool) for m in masks]
    if len(M) != len(cams):
        raise ValueError(f"{len(M)} masks for {len(cams)} cameras")
    out = np.empty((len(V), len(cams)))
    by_size: dict = {}
    for p in range(len(V)):
        for c, cam in enumerate(cams):
            by_size.setdefault((cam.height, cam.width), []).append((p, c))
    for batch in by_size.values():
        for k in range(0, len(batch), images_per_call):
            part = batch[k:k + images_per_call]
            drawn = rasterize_mask([cams[c] for _, c in part], V[[p for p, _ in part]], faces)
            for (p, c), a in zip(part, drawn, strict=True):
                union = np.count_nonzero(a | M[c])
                out[p, c] = np.count_nonzero(a & M[c]) / union if union else 1.0
    return out


# --- baseline -------------------------------------------------------------------------
# metric -> ("lower" | "higher" is better, absolute tolerance)
DEFAULT_TOLERANCES = {
    "surface_mean_mm": ("lower", 1.5), "surface_rms_mm": ("lower", 2.0),
    "colour_delta_e": ("lower", 1.5), "texture_colour_delta_e": ("lower", 1.5), "self_intersecting_faces": ("lower", 20),
    "face_quality_mean": ("higher", 0.03), "silhouette_iou_min": ("higher", 0.02),
    "watertight": ("higher", 0),
}


def hull_distance(vertices, faces, hull_vertices, hull_faces, *, samples: int = 50_000) -> dict:
    """Mean distances (mm) between a template's surface and the visual hull's, from area-uniform
    samples of each (seeded: the same figures every run) to the other's nearest surface point
    (Open3D's exact point-to-triangle distance; 0 for a mesh against itself): template to hull
    (large where the template sticks out of the hull, which holds the body) and hull to template
    (large where the template misses part of the hull)."""
    import open3d as o3d

    def to_surface(points, v, f):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
        return float(scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float64).mean())

    a = trimesh.Trimesh(vertices, faces, process=False).sample(samples, seed=0)
    b = trimesh.Trimesh(hull_vertices, hull_faces, process=False).sample(samples, seed=1)
    return {"template_to_hull_mean_mm": to_surface(a, hull_vertices, hull_faces),
            "hull_to_template_mean_mm": to_surface(b, vertices, faces)}


LOW_IOU = 0.85  # recon build warns when a view's template silhouette IoU is below this


def low_iou_warnings(ious: dict) -> list[str]:
    """One line per view whose template silhouette IoU is below LOW_IOU."""
    return [f"view {k}: the template's silhouette overlaps the capture's with IoU {v:.2f} (< {LOW_IOU}); "
            "the template may not fit this subject (see the contact sheet)" for k, v in ious.items() if v < LOW_IOU]


def compare(metrics: dict, baseline: dict) -> list[str]:
    """Regressions of ``metrics`` against ``baseline`` (its "metrics" and optional "tolerances")."""
    base = baseline.get("metrics", baseline)
    tol = {**DEFAULT_TOLERANCES, **{k: tuple(v) for k, v in baseline.get("tolerances", {}).items()}}
    problems = []
    for key, (better, t) in tol.items():
        if key not in base:
            continue
        if key not in metrics:     # a gate that silently skips what it did not measure cannot fail
            problems.append(f"{key}: in the baseline but not measured now (give the same --reference / --images)")
            continue
        now, then = float(metrics[key]), float(base[key])
        if not np.isfinite(now):
            problems.append(f"{key}: {now} (not a finite number) vs baseline {then:.4g}")
            continue
        worse = now - then if better == "lower" else then - now
        if worse > t:
            problems.append(f"{key}: {now:.4g} vs baseline {then:.4g} (tolerance {t})")
    return problems


def load_baseline(path) -> dict:
    """Read a baseline metrics JSON (as ``recon check --out`` writes) and return it; InputError naming the file when
    it is missing, not JSON, holds none of the judged metrics or a non-finite one, or has malformed tolerances."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "baseline file is missing")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    base = data.get("metrics", data) if isinstance(data, dict) else None
    if not isinstance(base, dict):
        raise InputError(path, "must hold a JSON object of metrics (as recon check --out writes)")
    known = [k for k in DEFAULT_TOLERANCES if k in base]
    if not known:
        raise InputError(path, f"holds none of the metrics a regression is judged on ({sorted(DEFAULT_TOLERANCES)})")
    bad = [k for k in known if not isinstance(base[k], (int, float)) or not np.isfinite(float(base[k]))]
    if bad:
        raise InputError(path, f"metric(s) {bad} are not finite numbers")
    tol = data.get("tolerances", {}) if isinstance(data, dict) else {}
    if not isinstance(tol, dict) or not all(isinstance(v, (list, tuple)) and len(v) == 2 and v[0] in ("lower", "higher")
                                            and isinstance(v[1], (int, float)) for v in tol.values()):
        raise InputError(path, "'tolerances' must map metric names to [\"lower\"|\"higher\", tolerance]")
    return data
