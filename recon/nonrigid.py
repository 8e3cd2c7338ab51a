"""Non-rigid refinement of a fitted template: per-vertex displacements, Laplacian-smoothed.

``silhouette_nonrigid`` moves every outline vertex across its viewing ray onto the observed outline,
pulls vertices outside the hull into it, and lets the rest follow their neighbours; displacements
are pulled back into the rest pose through each vertex's blended skinning transform
(``blended_transforms``), so the skin weights still apply. ``self_intersections`` guards the result.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .mesh import vertex_adjacency, vertex_normals
from .silhouette import signed_distance_maps
from .silhouette_fit import outline_vertices, sample
from .skinning import skinning_matrices
from .template import Template


# --- free shape ----------------------------------------------------------------------------
def laplacian(n: int, faces: np.ndarray):
    """(n, n) sparse uniform graph Laplacian of a triangle mesh: I - D^-1 A."""
    import scipy.sparse as sp

    A = vertex_adjacency(n, faces)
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
        for cam, f in zip(cameras, sdf, strict=True):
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
