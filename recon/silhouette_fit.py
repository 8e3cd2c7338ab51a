"""Fitting a template to the silhouettes of a capture: pose, per-segment proportions, free shape.

The silhouettes are what a visual hull is cut from, without the excess volume that few views
leave in a hull, so with 4 views they carry the body's shape better than the hull does. Three
fits, each an ICP against the silhouette cones (correspondences fixed within a round, refound
between rounds):

* ``fit_pose_and_shape``: the 25 DOF and, optionally, 12 proportions (the log of a length and a
  girth factor for the torso, head, upper arms, forearms, thighs and shins, both sides alike: see
  ``recon.shape.shape_from_vector``). Residuals, in mm at the point's depth: each outline vertex
  of the template (visible, tangent to the viewing ray, on the edge of its own silhouette) to
  the observed silhouette's outline (the signed distance map), and each sampled point of the
  observed outline to the nearest outline vertex (so a part of the body that the template
  misses pulls it out). Weak priors hold the joint angles near the starting ones and the
  proportions near the template's.
* ``recon.nonrigid.silhouette_nonrigid``: per-vertex displacements, Laplacian-smoothed, onto the
  observed outlines (it uses this module's outline and signed-distance helpers).
* ``silhouette_ious`` (``recon.quality``) measures the result.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from .lsq import fit_subset
from .mesh import vertex_normals
from .shape import N_SHAPE, SHAPE_PARTS, reshape_points, shape_from_vector
from .silhouette import signed_distance_maps
from .skeleton import DOF_INDEX, DOF_NAMES, LOWER, NDOF, UPPER, Skeleton
from .skinning import skin
from .template import Template

# How firmly each joint angle is held at its starting value, relative to the prior's base
# weight: twists (about a bone's own axis) are barely visible in silhouettes, so hold them hard.
PRIOR_SCALE = np.ones(NDOF)
for _name in ("neck_rz", "l_shoulder_rx", "r_shoulder_rx", "l_hip_rz", "r_hip_rz"):
    PRIOR_SCALE[DOF_INDEX[_name]] = 5.0
for _name in ("l_knee", "r_knee", "l_elbow", "r_elbow"):
    PRIOR_SCALE[DOF_INDEX[_name]] = 2.0

# The DOF groups fitted in turn: the root, then all but the elbows and knees, then all
ROOT_COLS = np.arange(6)
PROXIMAL_COLS = np.flatnonzero(~np.isin(DOF_NAMES, ("l_elbow", "r_elbow", "l_knee", "r_knee")))
POSE_COLS = np.arange(NDOF)

# Pairs of shape-vector entries (log length factors) held together: in a capture with straight
# arms (the T- or A-pose) silhouettes show a whole arm's length but not where along it the elbow
# is, so the split between upper arm and forearm is kept at the template's; a free split put the
# heavy body's elbows 23 mm towards the shoulders (upper arm 207 mm against 229, forearm 244
# against 228). The legs are left free: tied too, the tall body's thighs came out 9 mm shorter.
LIMB_LENGTH_PAIRS = ((2 * SHAPE_PARTS.index("upperarm"), 2 * SHAPE_PARTS.index("forearm")),)


def sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at pixel positions ``uv`` (..., 2), clamped at the border."""
    from scipy.ndimage import map_coordinates

    uv = np.nan_to_num(uv)
    return map_coordinates(img, [uv[..., 1].ravel(), uv[..., 0].ravel()], order=1, mode="nearest").reshape(uv.shape[:-1])


def outline_vertices(cam, V, faces, normals, *, contour_cos: float = 0.35, band_px: float = 2.0,
                     offsets: bool = False):
    """Indices of vertices on the mesh's outer outline in ``cam``: visible, nearly tangent to the
    viewing ray, and within ``band_px`` of the edge of the mesh's own silhouette. With
    ``offsets``, also the signed distance (px) of each from that edge: such vertices lie half a
    pixel inside it on average, an offset a fit must take off, or it inflates the mesh."""
    from .raster import rasterize, vertex_visibility

    r = rasterize(cam, V, faces)
    vis = vertex_visibility(cam, V, faces, raster=r)
    ray = V - cam.centre
    cos = np.einsum("ij,ij->i", normals, ray / np.linalg.norm(ray, axis=1, keepdims=True))
    sel = np.flatnonzero(vis & (np.abs(cos) < contour_cos))
    uv = cam.project(V[sel])
    ok = cam.in_image(uv)
    sel, uv = sel[ok], uv[ok]
    own_sdf = signed_distance_maps([r.mask[0]])[0]
    off = sample(own_sdf, uv)
    keep = np.abs(off) <= band_px
    return (sel[keep], off[keep]) if offsets else sel[keep]


def outline_points(mask: np.ndarray, n: int) -> np.ndarray:
    """(k <= n, 2) pixel positions (x, y) evenly spaced along the outer outlines of ``mask``."""
    import cv2

    contours, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    pts = np.concatenate([c[:, 0, :] for c in contours]).astype(np.float64)
    step = max(1, len(pts) // n)
    return pts[::step][:n]


class _Rounds:
    """The correspondences of one round: per view, the template's outline vertices and the
    observed outline points matched to their nearest outline vertex."""

    def __init__(self, template, V, cameras, masks, sdf, rng, *, per_view: int, match_px: float):
        n0 = vertex_normals(V, template.faces)
        self.views = []
        used = []
        self.offsets = []
        for cam, m in zip(cameras, masks, strict=True):
            sel, off = outline_vertices(cam, V, template.faces, n0, offsets=True)
            if len(sel) > per_view:
                pick = rng.choice(len(sel), per_view, replace=False)
                sel, off = sel[pick], off[pick]
            self.offsets.append(off)
            pts = outline_points(m, per_view)
            match = np.zeros(0, int)
            if len(sel) and len(pts):
                d, j = cKDTree(cam.project(V[sel])).query(pts)
                keep = d < match_px
                pts, match = pts[keep], sel[j[keep]]
            self.views.append((sel, pts, match))
            used += [sel, match]
        self.vertices = np.unique(np.concatenate(used)) if used else np.zeros(0, int)
        pos = np.full(template.n_vertices, -1)
        pos[self.vertices] = np.arange(len(self.vertices))
        self.views = [(pos[s], p, pos[m]) for s, p, m in self.views]
        self.n = sum(len(s) + 2 * len(p) for s, p, _ in self.views)


def _residual_fn(template, R: _Rounds, cameras, sdf, prior_pose, *, prior_mm_per_rad, shape_mm, match_weight,
                 limb_tie_mm):
    rest_v = template.vertices[R.vertices]
    w = template.weights[R.vertices]
    free = np.arange(NDOF) >= 6
    scale = np.sqrt(max(R.n, 1) / 100)

    def posed(X):
        out = np.empty((len(X), len(rest_v), 3))
        groups = {}
        for i, x in enumerate(X):  # rows that share a shape share its skeleton
            groups.setdefault(x[NDOF:].tobytes(), []).append(i)
        for rows in groups.values():
            q = X[rows[0], NDOF:]
            if np.any(q):
                v, joints = reshape_points(template, shape_from_vector(q), rest_v, w)
                out[rows] = skin(Skeleton(joints), v, w, X[rows, :NDOF])
            else:
                out[rows] = skin(template.skeleton, rest_v, w, X[rows, :NDOF])
        return out

    def residuals(X):
        V = posed(X)
        parts = []
        for cam, f, (sel, pts, match), off in zip(cameras, sdf, R.views, R.offsets, strict=True):
            uv, z = cam.project(V[:, sel], return_depth=True)
            parts.append((sample(f, uv) - off) * z / cam.K[0, 0])
            uv, z = cam.project(V[:, match], return_depth=True)
            parts.append((match_weight * (uv - pts[None]) * (z / cam.K[0, 0])[..., None]).reshape(len(X), -1))
        parts.append(prior_mm_per_rad * ((X[:, :NDOF] - prior_pose) * PRIOR_SCALE)[:, free] * scale)
        parts.append(shape_mm * X[:, NDOF:] * scale)
        for a, b in LIMB_LENGTH_PAIRS:
            parts.append(limb_tie_mm * (X[:, NDOF + a] - X[:, NDOF + b])[:, None] * scale)
        return np.concatenate(parts, axis=1)

    return residuals


def fit_pose_and_shape(template: Template, pose: np.ndarray, cameras, masks, *, shape: bool = True,
                       prior_pose: np.ndarray | None = None, rounds: int = 6, prior_mm_per_rad: float = 150.0,
                       shape_mm: float = 60.0, match_weight: float = 0.7, per_view: int = 400,
                       limb_tie_mm: float = 600.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(pose (25,), shape vector (12,)): the template's pose (and proportions) fitted to the
    silhouettes ``masks`` of ``cameras``; the prior holds the joint angles near ``prior_pose``
    (default: the starting pose) and the proportions near the template's own (shape vector 0);
    ``limb_tie_mm`` holds each limb's two length factors together (``LIMB_LENGTH_PAIRS``; 0: free)."""
    rng = np.random.default_rng(seed)
    sdf = signed_distance_maps(masks)
    x = np.r_[np.asarray(pose, np.float64), np.zeros(N_SHAPE)]
    prior_pose = x[:NDOF].copy() if prior_pose is None else np.asarray(prior_pose, np.float64)
    lo = np.r_[LOWER, np.full(N_SHAPE, np.log(0.6))]
    hi = np.r_[UPPER, np.full(N_SHAPE, np.log(1.7))]
    all_cols = np.r_[POSE_COLS, NDOF + np.arange(N_SHAPE)] if shape else POSE_COLS
    schedule = [ROOT_COLS, PROXIMAL_COLS] + [all_cols] * max(rounds - 2, 1)
    for k, cols in enumerate(schedule):
        t = _shaped(template, x[NDOF:])
        V = t.posed_vertices(x[:NDOF])[0]
        R = _Rounds(t, V, cameras, masks, sdf, rng, per_view=per_view, match_px=80.0 if k < 2 else 40.0)
        if not len(R.vertices):
            break
        fn = _residual_fn(template, R, cameras, sdf, prior_pose, prior_mm_per_rad=prior_mm_per_rad,
                          shape_mm=shape_mm, match_weight=match_weight, limb_tie_mm=limb_tie_mm)
        x = fit_subset(fn, x, cols, lo, hi, loss="soft_l1", f_scale=20.0, max_nfev=25)
    return x[:NDOF], x[NDOF:]


def _shaped(template: Template, q: np.ndarray) -> Template:
    if not np.any(q):
        return template
    v, joints = reshape_points(template, shape_from_vector(q), template.vertices, template.weights)
    return Template(v, template.faces, template.colors, template.weights, Skeleton(joints), name=template.name,
                    meta=template.meta)


def apply_shape(template: Template, q: np.ndarray) -> Template:
    """The template with the proportions of shape vector ``q`` (as fitted) applied to its rest mesh."""
    from .shape import reshape

    t = reshape(template, shape_from_vector(q))
    return dataclasses.replace(t, meta=dict(template.meta, shape_fit={k: [round(a, 4), round(b, 4)]
                                                                    for k, (a, b) in shape_from_vector(q).items()}))


