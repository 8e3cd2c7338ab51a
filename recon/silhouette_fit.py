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
* ``silhouette_nonrigid``: per-vertex displacements, Laplacian-smoothed: every outline vertex is
  moved across its viewing ray onto the observed outline, vertices outside the hull are pulled
  into it, and the rest follow their neighbours. Displacements are pulled back into the rest
  pose through each vertex's blended skinning transform, so the skin weights still apply.
* ``silhouette_ious`` (``recon.quality``) measures the result; ``self_intersections`` guards it.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .lsq import fit_subset
from .mesh import vertex_normals
from .shape import N_SHAPE, reshape_points, shape_from_vector
from .skeleton import DOF_INDEX, DOF_NAMES, LOWER, NDOF, UPPER, Skeleton
from .skinning import skin, skinning_matrices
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


def signed_distance_maps(masks) -> list[np.ndarray]:
    """Per mask (H, W) float32: distance in pixels to its outline, positive outside, negative inside."""
    import cv2

    out = []
    for m in masks:
        m8 = np.asarray(m, np.uint8)
        out.append(cv2.distanceTransform(1 - m8, cv2.DIST_L2, 5) - cv2.distanceTransform(m8, cv2.DIST_L2, 5))
    return out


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
        for cam, m in zip(cameras, masks):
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


def _residual_fn(template, R: _Rounds, cameras, sdf, prior_pose, *, prior_mm_per_rad, shape_mm, match_weight):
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
        for cam, f, (sel, pts, match), off in zip(cameras, sdf, R.views, R.offsets):
            uv, z = cam.project(V[:, sel], return_depth=True)
            parts.append((sample(f, uv) - off) * z / cam.K[0, 0])
            uv, z = cam.project(V[:, match], return_depth=True)
            parts.append((match_weight * (uv - pts[None]) * (z / cam.K[0, 0])[..., None]).reshape(len(X), -1))
        parts.append(prior_mm_per_rad * ((X[:, :NDOF] - prior_pose) * PRIOR_SCALE)[:, free] * scale)
        parts.append(shape_mm * X[:, NDOF:] * scale)
        return np.concatenate(parts, axis=1)

    return residuals


def fit_pose_and_shape(template: Template, pose: np.ndarray, cameras, masks, *, shape: bool = True,
                       prior_pose: np.ndarray | None = None, rounds: int = 6, prior_mm_per_rad: float = 150.0,
                       shape_mm: float = 60.0, match_weight: float = 0.7, per_view: int = 400,
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(pose (25,), shape vector (12,)): the template's pose (and proportions) fitted to the
    silhouettes ``masks`` of ``cameras``; the prior holds the joint angles near ``prior_pose``
    (default: the starting pose) and the proportions near the template's own (shape vector 0)."""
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
                          shape_mm=shape_mm, match_weight=match_weight)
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
    t.meta = dict(template.meta, shape_fit={k: [round(a, 4), round(b, 4)] for k, (a, b) in shape_from_vector(q).items()})
    return t


# --- free shape ----------------------------------------------------------------------------
def laplacian(n: int, faces: np.ndarray):
    """(n, n) sparse uniform graph Laplacian of a triangle mesh: I - D^-1 A."""
    import scipy.sparse as sp

    e = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.vstack([e, e[:, ::-1]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A.data[:] = 1.0
    deg = np.asarray(A.sum(1)).ravel()
    return sp.diags(np.ones(n)) - sp.diags(1.0 / np.maximum(deg, 1)) @ A


def blended_transforms(template: Template, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B (V, 3, 4), inverse of B's linear part (V, 3, 3)): each vertex's blended SSD transform
    at ``pose`` (a rest point ``p`` goes to ``B[:, :3] p + B[:, 3]``), and the inverse that takes
    a posed displacement back into the rest pose."""
    A = skinning_matrices(template.skeleton, np.asarray(pose)[None])[0]              # (10, 3, 4)
    B = np.einsum("vs,sab->vab", template.weights, A)                                 # (V, 3, 4)
    return B, np.linalg.inv(B[:, :, :3])


def smooth_step(weights: np.ndarray, target: np.ndarray, smooth: float, LtL) -> np.ndarray:
    """(V, 3) displacements ``d`` minimising ``sum w |d - target|^2 + smooth |L d|^2`` (``LtL`` =
    L^T L, sparse): one factorisation, a solve per coordinate."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    solve = spla.factorized((sp.diags(weights) + smooth * LtL).tocsc())
    rhs = weights[:, None] * target
    return np.stack([solve(rhs[:, k]) for k in range(3)], axis=1)


def _with_rings(faces: np.ndarray, face_mask: np.ndarray, n: int, rings: int = 2) -> np.ndarray:
    """(n,) bool: the vertices of the faces in ``face_mask`` and ``rings`` rings of neighbours."""
    out = np.zeros(n, bool)
    out[faces[face_mask].ravel()] = True
    for _ in range(rings):
        out[faces[out[faces].any(1)].ravel()] = True
    return out


def intersecting_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces that intersect another face of the same mesh (pymeshlab)."""
    import pymeshlab as ml

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return np.asarray(ms.current_mesh().face_selection_array(), bool)


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Number of faces that intersect another face of the same mesh."""
    return int(intersecting_faces(vertices, faces).sum())


def silhouette_nonrigid(template: Template, pose: np.ndarray, cameras, masks, inside_fn=None, hull_pts=None, *,
                        iterations: int = 8, smooth: float = 20.0, max_step_mm: float = 12.0,
                        hull_weight: float = 0.5) -> tuple[Template, dict]:
    """The template's rest mesh deformed so that, posed by ``pose``, its outline lies on every
    view's silhouette outline (see the module docstring); ``inside_fn``/``hull_pts`` (the hull)
    keep it inside the visual hull. Guard against self-intersection: the vertices of faces that
    already intersect are held where they are; after every step, the vertices of faces that the
    step made intersect (and two rings of neighbours) are held too and the step is solved again,
    up to three times; what still intersects then is put back. Returns (template,
    figures: self-intersecting faces before and after, mean step)."""
    before = self_intersections(template.posed_vertices(pose)[0], template.faces)
    t, figures = _deform(template, pose, cameras, masks, inside_fn, hull_pts, iterations=iterations,
                         smooth=smooth, max_step_mm=max_step_mm, hull_weight=hull_weight)
    after = self_intersections(t.posed_vertices(pose)[0], t.faces)
    return t, {"self_intersecting_faces_before": before, "self_intersecting_faces": after, **figures}


def _deform(template, pose, cameras, masks, inside_fn, hull_pts, *, iterations, smooth, max_step_mm, hull_weight):
    sdf = signed_distance_maps(masks)
    n = template.n_vertices
    L = laplacian(n, template.faces)
    LtL = (L.T @ L).tocsc()
    Bv, Rinv = blended_transforms(template, pose)
    tree = cKDTree(hull_pts) if hull_pts is not None else None
    rest = template.vertices.copy()
    steps, n_pinned = [], []
    for _ in range(iterations):
        V = np.einsum("vab,vb->va", Bv[:, :, :3], rest) + Bv[:, :, 3]
        nrm = vertex_normals(V, template.faces)
        target = np.zeros_like(V)
        count = np.zeros(n)
        for cam, f in zip(cameras, sdf):
            sel, off = outline_vertices(cam, V, template.faces, nrm, offsets=True)
            if not len(sel):
                continue
            uv, z = cam.project(V[sel], return_depth=True)
            s_mm = np.clip((sample(f, uv) - off) * z / cam.K[0, 0], -max_step_mm, max_step_mm)
            ray = V[sel] - cam.centre
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            across = nrm[sel] - np.einsum("ij,ij->i", nrm[sel], ray)[:, None] * ray
            across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-9)
            np.add.at(target, sel, -s_mm[:, None] * across)
            np.add.at(count, sel, 1.0)
        w = (count > 0).astype(np.float64)
        target[count > 0] /= count[count > 0, None]
        if inside_fn is not None and tree is not None:
            out = (~inside_fn(V)) & (count == 0)
            if out.any():
                _, ci = tree.query(V[out])
                target[out] = np.clip(hull_pts[ci] - V[out], -max_step_mm, max_step_mm)
                w[out] = hull_weight
        was = intersecting_faces(V, template.faces)
        pinned = _with_rings(template.faces, was, n, rings=0)   # what already intersects may not get worse
        for _attempt in range(3):
            # pinned vertices held where they are (a hard constraint in effect)
            d = smooth_step(np.where(pinned, 1e6, w), np.where(pinned[:, None], 0.0, target), smooth, LtL)
            new = intersecting_faces(V + d, template.faces) & ~was
            if not new.any():
                break
            pinned |= _with_rings(template.faces, new, n)
        else:   # still intersecting after three solves: those vertices, and their neighbours, are put back
            d[_with_rings(template.faces, new, n) | pinned] = 0.0
        steps.append(float(np.linalg.norm(d, axis=1).mean()))
        n_pinned.append(int(pinned.sum()))
        rest = rest + np.einsum("vab,vb->va", Rinv, d)
    return (Template(rest, template.faces, template.colors, template.weights, template.skeleton,
                     name=template.name, meta=dict(template.meta)),
            {"mean_step_mm": float(np.mean(steps)) if steps else 0.0, "pinned_vertices": n_pinned})
