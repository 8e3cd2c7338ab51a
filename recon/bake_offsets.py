"""Where along its normal each surface point should take its colour: the offsets that make the views agree.

The template is a few millimetres off the true surface (3-4 mm two-sided on the benchmark bodies),
so the views that see one template point look at different points of the true surface and a
shirt's checks, baked from several views, blur. Along each texel's normal, a plane sweep over
offsets ``-max_mm .. max_mm`` (``step_mm`` apart) measures how much the seeing views disagree (the
weighted variance of their gain-corrected colours, ``colour_spread``); the disagreement is
averaged onto the mesh's vertices by barycentric weight and smoothed over the vertex graph
(``smooth_mm`` of edges), which makes the choice of offset a smooth field rather than per-texel
noise; each texel then takes the offset of least smoothed disagreement (``texel_offsets``).
A texel that fewer than two views see casts no vote but takes the offset its neighbourhood's
votes choose (0 where no voting texel lies within the smoothing); a region of uniform colour keeps
offset 0 (a tiny penalty on ``|offset|`` breaks the tie towards 0).

Visibility is decided at the point itself, never at the offset one: the offsets move where a view
samples its colour, not which views count.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp

from .bake import bilinear_samples
from .camera import camera_pixels
from .mesh import vertex_adjacency


def colour_spread(points: np.ndarray, normals: np.ndarray, weights: np.ndarray, cameras: Sequence, images: Sequence[np.ndarray],
                  offsets_mm: np.ndarray, *, gains: np.ndarray | None = None) -> np.ndarray:
    """(D, N): for each offset in ``offsets_mm`` (D,), the weighted variance (RGB, squared units)
    of the views' colours at ``points + offset * normals``, views weighted by ``weights`` (C, N)
    (``recon.bake.view_weights``); 0 where no view sees a point. Each view's seeing points are
    moved into its camera frame once and the variance is accumulated as sums, with no (C, N, 3)
    array (a test checks it against the variance computed directly)."""
    P = np.asarray(points, np.float64)
    W = np.asarray(weights, np.float64)
    wsum = np.maximum(W.sum(axis=0), 1e-12)
    views = []
    for k, (cam, img) in enumerate(zip(cameras, images, strict=True)):
        idx = np.flatnonzero(W[k] > 0)
        if len(idx):
            g = np.ones(3) if gains is None else np.asarray(gains, np.float64)[k]
            views.append((cam, np.asarray(img, np.float32), idx, cam.to_camera(P[idx]), normals[idx] @ cam.R.T,
                          W[k, idx], g))
    out = np.zeros((len(offsets_mm), len(P)))
    for j, d in enumerate(offsets_mm):
        s1, s2 = np.zeros((len(P), 3)), np.zeros(len(P))
        for cam, img, idx, X, N, w, g in views:
            c = bilinear_samples(img, camera_pixels(cam, X + float(d) * N))[:, :3] / g
            s1[idx] += w[:, None] * c
            s2[idx] += w * np.einsum("nc,nc->n", c, c)
        mean = s1 / wsum[:, None]
        out[j] = np.maximum(s2 / wsum - np.einsum("nc,nc->n", mean, mean), 0.0)
    return out


def texel_offsets(vertices: np.ndarray, faces: np.ndarray, texel_faces: np.ndarray, texel_bary: np.ndarray,
                  spread: np.ndarray, compared: np.ndarray, offsets_mm: np.ndarray, *, smooth_mm: float = 100.0,
                  tie_break: float = 0.02) -> np.ndarray:
    """(N,) mm: each texel's offset, from its ``spread`` (D, N) (``colour_spread``) over
    ``offsets_mm`` (D,). ``texel_faces`` (N,) and ``texel_bary`` (N, 3) say where each texel lies
    on the mesh; only ``compared`` (N,) bool texels (seen by two views or more) vote. The votes are
    averaged onto vertices, smoothed over ``round(smooth_mm / mean edge length)`` rings of the
    vertex graph, interpolated back to each texel, and the least one wins (``tie_break`` per mm
    of offset favours 0, so a texel with no vote near it keeps 0)."""
    V, F = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    d = np.asarray(offsets_mm, np.float64)
    corners = F[np.asarray(texel_faces, np.int64)]                         # (N, 3)
    b = np.asarray(texel_bary, np.float64) * np.asarray(compared, np.float64)[:, None]
    weight = np.bincount(corners.ravel(), b.ravel(), minlength=len(V))
    votes = np.stack([np.bincount(corners.ravel(), (b * s[:, None]).ravel(), minlength=len(V)) for s in spread])
    edges = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=-1)
    rings = int(round(smooth_mm / max(float(edges.mean()), 1e-9))) if smooth_mm > 0 else 0
    A = (vertex_adjacency(len(V), F) + sp.identity(len(V), format="csr")).tocsr()   # a vertex and its ring
    for _ in range(rings):
        votes, weight = (A @ votes.T).T, A @ weight
        scale = max(float(weight.max()), 1e-300)          # the ratio is what counts: keep the sums finite
        votes, weight = votes / scale, weight / scale
    cost = votes / np.maximum(weight, 1e-12) + tie_break * np.abs(d)[:, None]   # (D, V)
    tb = np.asarray(texel_bary, np.float64)
    best, out = np.full(len(corners), np.inf), np.zeros(len(corners))
    for j in range(len(d)):                                # a running minimum: no (D, N, 3) array
        c = np.einsum("nk,nk->n", tb, cost[j][corners])
        better = c < best
        best[better], out[better] = c[better], d[j]
    return out


def photo_offsets(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, normals: np.ndarray,
                  texel_faces: np.ndarray, texel_bary: np.ndarray, weights: np.ndarray, cameras: Sequence,
                  images: Sequence[np.ndarray], *, gains: np.ndarray | None = None, max_mm: float = 12.0,
                  step_mm: float = 1.0, smooth_mm: float = 100.0) -> tuple[np.ndarray, dict]:
    """(offsets (N,) mm, figures): ``colour_spread`` over ``-max_mm .. max_mm`` then
    ``texel_offsets`` (see the module docstring; the sweep reaches the largest whole number of
    steps within ``max_mm``). Figures: that reach, and over the texels two views see, the mean
    |offset| and the mean spread at the surface and at the chosen offsets."""
    n = int(np.floor(max_mm / step_mm + 1e-9)) if max_mm > 0 and step_mm > 0 else 0
    compared = np.count_nonzero(np.asarray(weights) > 0, axis=0) >= 2
    if n == 0:                                             # nothing to sweep: every texel at the surface
        return np.zeros(len(points)), {"offset_range_mm": 0.0, "offset_mean_abs_mm": 0.0, "spread_before": 0.0,
                                       "spread_after": 0.0}
    d = np.arange(-n, n + 1) * float(step_mm)
    spread = colour_spread(points, normals, weights, cameras, images, d, gains=gains)
    off = texel_offsets(vertices, faces, texel_faces, texel_bary, spread, compared, d, smooth_mm=smooth_mm)
    j = np.searchsorted(d, off)
    chosen = spread[np.clip(j, 0, len(d) - 1), np.arange(len(off))]
    figures = {"offset_range_mm": float(d[-1]), "offset_mean_abs_mm": round(float(np.abs(off[compared]).mean()), 3) if compared.any() else 0.0,
               "spread_before": round(float(spread[n][compared].mean()), 2) if compared.any() else 0.0,
               "spread_after": round(float(chosen[compared].mean()), 2) if compared.any() else 0.0}
    return off, figures
