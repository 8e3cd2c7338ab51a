"""A body's proportions from its visual hull, measured the same way on the hull and on a template (so
the definitions cancel): height (floor to crown), crotch height (the top of the gap between the
legs in the frontal projection) and arm span (extent along the lateral axis), giving length
factors for the legs, the torso and head, and the arms (``recon.shape.reshape``): the first step of
``recon.register``.
"""
from __future__ import annotations


import numpy as np
from scipy.spatial import cKDTree

from .skeleton import SEGMENTS
from .template import Template


def surface_stats(verts: np.ndarray, tree: cKDTree, hull_pts: np.ndarray) -> dict:
    """Distances (mm) between template vertices ``verts`` (N, 3) and hull points ``hull_pts`` (M, 3) (``tree`` a
    cKDTree of them): template-to-hull mean and RMS, hull-to-template mean, and the mean of the two means."""
    d1, _ = tree.query(verts)
    d2, _ = cKDTree(verts).query(hull_pts)
    return {"template_to_hull_mean_mm": float(d1.mean()), "template_to_hull_rms_mm": float(np.sqrt((d1 ** 2).mean())),
            "hull_to_template_mean_mm": float(d2.mean()), "two_sided_mean_mm": float((d1.mean() + d2.mean()) / 2)}


# --- 1. proportions ----------------------------------------------------------------------
def _frontal_measures(points: np.ndarray, lateral: np.ndarray, *, cell: float = 10.0) -> dict:
    """Height, crotch height and span of a T-posed body given as points (N, 3) mm."""
    z0 = points[:, 2].min()
    x = (points - points.mean(0)) @ lateral
    z = points[:, 2] - z0
    ix = np.floor((x - x.min()) / cell).astype(int)
    iz = np.floor(z / cell).astype(int)
    img = np.zeros((iz.max() + 1, ix.max() + 1), bool)
    img[iz, ix] = True
    # the legs' gap: the column through the middle between the two feet, from the floor up
    low = img[: max(3, int(150 / cell))]
    cols = np.flatnonzero(low.any(0))
    left_foot, right_foot = cols[cols < img.shape[1] / 2], cols[cols >= img.shape[1] / 2]
    crotch = np.nan
    if len(left_foot) and len(right_foot):
        mid = int(round((left_foot.max() + right_foot.min()) / 2))
        column = img[:, max(mid - 1, 0): mid + 2].any(1)
        below = np.flatnonzero(~column[: int(0.6 * len(column))])   # empty cells of the gap
        if len(below):
            crotch = (below.max() + 1) * cell
    # the arms' height: centre of the filled cells beyond 70 % of the half span (T-pose arms)
    half = np.ptp(x) / 2
    centre_x = (x.max() + x.min()) / 2
    arms = np.abs(x - centre_x) > 0.7 * half
    arm_z = float(np.median(z[arms])) if arms.any() else np.nan
    return {"height": float(np.ptp(points[:, 2])), "crotch": float(crotch), "span": float(np.ptp(x)), "arm_height": arm_z}


def lateral_axis(points: np.ndarray) -> np.ndarray:
    """The horizontal unit axis (3,) (z = 0) along which ``points`` (N, 3) spread most: the principal axis of their
    x, y (sign arbitrary)."""
    xy = points[:, :2] - points[:, :2].mean(0)
    w, v = np.linalg.eigh(xy.T @ xy)
    a = v[:, np.argmax(w)]
    return np.array([a[0], a[1], 0.0])


def _dense(vertices: np.ndarray, faces: np.ndarray, n: int = 200_000) -> np.ndarray:
    import trimesh

    return trimesh.Trimesh(vertices, faces, process=False).sample(n, seed=0)


def proportions(template: Template, hull_vertices: np.ndarray, hull_faces: np.ndarray) -> dict:
    """Length factors per segment from the hull's height, crotch height and arm span; when the
    hull's span is too short for a T-pose (arms lowered), one factor from the height alone."""
    t = _frontal_measures(_dense(template.vertices, template.faces), np.array([1.0, 0, 0]))
    hull_pts = _dense(hull_vertices, hull_faces)
    h = _frontal_measures(hull_pts, lateral_axis(hull_pts))
    if h["span"] < 0.85 * h["height"] * t["span"] / t["height"]:
        f = h["height"] / t["height"]
        return {"measures_hull": h, "measures_template": t, "crotch_measured": False, "t_pose": False,
                "shape": {s.name: (float(f), float(f)) for s in SEGMENTS}}
    # the arms' height is better defined than the crown, which a hull from cameras above the
    # head leaves as a wedge
    overall = h["arm_height"] / t["arm_height"] if np.isfinite(h["arm_height"]) else h["height"] / t["height"]
    leg = h["crotch"] / t["crotch"] if np.isfinite(h["crotch"]) and np.isfinite(t["crotch"]) else np.nan
    # a hull from few views fills the gap between the legs: then the crotch cannot be measured
    crotch_ok = np.isfinite(leg) and 0.85 < leg / overall < 1.18
    if crotch_ok:
        upper = (h["arm_height"] - h["crotch"]) / (t["arm_height"] - t["crotch"])
    else:
        leg = upper = overall
    J = template.skeleton.rest_joints
    from .skeleton import JOINT_INDEX as JI

    shoulders = abs(J[JI["r_shoulder"], 0] - J[JI["l_shoulder"], 0])
    arm = (h["span"] - shoulders * upper) / (t["span"] - shoulders)
    f = {"l_thigh": leg, "r_thigh": leg, "l_shin": leg, "r_shin": leg, "torso": upper, "head": upper,
         "l_upperarm": arm, "r_upperarm": arm, "l_forearm": arm, "r_forearm": arm}
    girth = float(np.sqrt(leg * upper))  # keep the body's build as the generic one's, scaled with it
    return {"measures_hull": h, "measures_template": t, "crotch_measured": bool(crotch_ok), "t_pose": True,
            "shape": {k: (float(v), girth) for k, v in f.items()}}
