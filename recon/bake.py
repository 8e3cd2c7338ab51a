"""Colour baking: each vertex takes the colour of the views that see it.

A vertex is seen by a view when it passes the z-buffer test (``recon.raster.vertex_visibility``),
faces the camera, and projects inside that view's foreground. Its colour is the mean of the
(bilinearly sampled, gain-corrected) pixel colours, weighted by the squared cosine of the viewing
angle, so that grazing views count little. A vertex that no view sees takes the colour of the
nearest vertex that some view sees (the paper's rule).
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .camera import Camera
from .mesh import vertex_normals
from .raster import vertex_visibility


def bake_colours(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], images: Sequence[np.ndarray],
                 masks: Sequence[np.ndarray] | None = None, *, gains: np.ndarray | None = None,
                 min_cos: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """Vertex colours (V, 3) uint8 and which vertices some view saw (V,) bool.

    ``vertices`` (V, 3) mm are the posed template in the capture; ``gains`` (C, 3) divide each
    camera's colours (e.g. those estimated by voxel colouring)."""
    V = np.asarray(vertices, dtype=np.float64)
    normals = vertex_normals(V, faces)
    acc = np.zeros((len(V), 3))
    wsum = np.zeros(len(V))
    for k, (cam, img) in enumerate(zip(cameras, images)):
        vis = vertex_visibility(cam, V, faces)
        to_cam = cam.centre - V
        cos = np.einsum("ij,ij->i", normals, to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True))
        uv = cam.project(V)
        ok = vis & (cos > min_cos) & np.all(np.isfinite(uv), axis=1)
        if masks is not None:
            px = np.rint(uv[ok]).astype(int)
            inside = masks[k][np.clip(px[:, 1], 0, cam.height - 1), np.clip(px[:, 0], 0, cam.width - 1)]
            idx = np.flatnonzero(ok)
            ok[idx[~inside]] = False
        if not ok.any():
            continue
        m = uv[ok].astype(np.float32)
        sample = cv2.remap(np.asarray(img, np.float32), m[:, 0:1], m[:, 1:2], cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)[:, 0]
        if gains is not None:
            sample = sample / np.asarray(gains)[k]
        w = cos[ok] ** 2
        acc[ok] += w[:, None] * sample
        wsum[ok] += w
    seen = wsum > 0
    colours = np.zeros((len(V), 3))
    colours[seen] = acc[seen] / wsum[seen, None]
    if seen.any() and not seen.all():
        _, nn = cKDTree(V[seen]).query(V[~seen])
        colours[~seen] = colours[seen][nn]
    return np.clip(np.rint(colours), 0, 255).astype(np.uint8), seen

