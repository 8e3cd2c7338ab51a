"""Colour baking: each vertex takes the colour of the views that see it.

A vertex is seen by a view when it passes the z-buffer test (``recon.raster.vertex_visibility``),
faces the camera (the cosine of the viewing angle above ``min_cos``: ``recon build`` uses 0.5,
``recon.settings.BUILD.bake_min_cos``), and projects inside that view's foreground. Its colour is
the mean of the (bilinearly sampled, gain-corrected) pixel colours, weighted by the squared cosine
of the viewing angle, so that grazing views count little. A vertex that no view sees takes the colour of the
nearest vertex that some view sees (the paper's rule).
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .camera import Camera
from .mesh import vertex_normals
from .raster import points_visible, rasterize


def view_weights(points: np.ndarray, normals: np.ndarray, cameras: Sequence[Camera], masks: Sequence[np.ndarray] | None,
                 rasters: Sequence, *, min_cos: float = 0.15, power: float = 2.0) -> np.ndarray:
    """(C, N) weights: each view's cos^``power`` weight for each surface point (unit
    ``normals``), 0 where the view does not see the point by the rules of the module docstring
    (``rasters``, the mesh's rasterisations in ``cameras``, for the z-buffer test)."""
    P = np.asarray(points, dtype=np.float64)
    W = np.zeros((len(cameras), len(P)))
    for k, (cam, r) in enumerate(zip(cameras, rasters, strict=True)):
        vis = points_visible(cam, P, r)
        to_cam = cam.centre - P
        cos = np.einsum("ij,ij->i", normals, to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True))
        uv = cam.project(P)
        ok = vis & (cos > min_cos) & np.all(np.isfinite(uv), axis=1)
        if masks is not None:
            px = np.rint(uv[ok]).astype(int)
            inside = masks[k][np.clip(px[:, 1], 0, cam.height - 1), np.clip(px[:, 0], 0, cam.width - 1)]
            idx = np.flatnonzero(ok)
            ok[idx[~inside]] = False
        W[k, ok] = cos[ok] ** power
    return W


def bake_points(points: np.ndarray, normals: np.ndarray, cameras: Sequence[Camera], images: Sequence[np.ndarray],
                masks: Sequence[np.ndarray] | None, rasters: Sequence, *, gains: np.ndarray | None = None,
                min_cos: float = 0.15, power: float = 2.0, offsets: np.ndarray | None = None,
                weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Colours (N, 3) float and which points some view saw (N,) bool, for points on a mesh
    surface with their unit normals; ``rasters`` are the mesh's rasterisations in ``cameras``
    (for the z-buffer test). The rules of the module docstring (weights cos^``power``); unseen
    points stay 0. With ``offsets`` (N,) mm, which views see a point is decided at the point and
    its colour is sampled ``offsets`` along its normal (``recon.bake_offsets``). ``weights``: the
    points' ``view_weights`` when the caller has them already."""
    P = np.asarray(points, dtype=np.float64)
    W = view_weights(P, normals, cameras, masks, rasters, min_cos=min_cos, power=power) if weights is None else weights
    at = P if offsets is None else P + np.asarray(offsets, np.float64)[:, None] * normals
    acc = np.zeros((len(P), 3))
    for k, (cam, img) in enumerate(zip(cameras, images, strict=True)):
        ok = W[k] > 0
        if ok.any():
            sample = bilinear_samples(np.asarray(img, np.float32), cam.project(at[ok]))[:, :3]
            if gains is not None:
                sample = sample / np.asarray(gains)[k]
            acc[ok] += W[k, ok, None] * sample
    wsum = W.sum(axis=0)
    seen = wsum > 0
    colours = np.zeros((len(P), 3))
    colours[seen] = acc[seen] / wsum[seen, None]
    return colours, seen


def bilinear_samples(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 3) bilinear samples at pixel positions ``uv`` (N, 2); OpenCV's remap takes maps of
    fewer than 32767 rows, so the points go in as rows of 4096."""
    n = len(uv)
    if n == 0:
        return np.zeros((0, img.shape[2] if img.ndim == 3 else 1), np.float32)
    cols = min(n, 4096)
    rows = -(-n // cols)
    m = np.zeros((rows * cols, 2), np.float32)
    m[:n] = uv
    m = m.reshape(rows, cols, 2)
    out = cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:n]


def fill_unseen(points: np.ndarray, colours: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Colours with every unseen point given the colour of the nearest seen point (the paper's rule)."""
    out = np.array(colours, dtype=np.float64)
    if seen.any() and not seen.all():
        _, nn = cKDTree(points[seen]).query(points[~seen])
        out[~seen] = out[seen][nn]
    return out


def bake_colours(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], images: Sequence[np.ndarray],
                 masks: Sequence[np.ndarray] | None = None, *, gains: np.ndarray | None = None,
                 min_cos: float = 0.15, power: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Vertex colours (V, 3) uint8 and which vertices some view saw (V,) bool.

    ``vertices`` (V, 3) mm are the posed template in the capture; ``gains`` (C, 3) divide each
    camera's colours (e.g. those estimated by voxel colouring)."""
    V = np.asarray(vertices, dtype=np.float64)
    rasters = [rasterize(cam, V, faces) for cam in cameras]
    colours, seen = bake_points(V, vertex_normals(V, faces), cameras, images, masks, rasters, gains=gains,
                                min_cos=min_cos, power=power)
    return np.clip(np.rint(fill_unseen(V, colours, seen)), 0, 255).astype(np.uint8), seen
