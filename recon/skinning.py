"""SSD / linear blend skinning, batched.

``skin(skeleton, rest_vertices, weights, poses)`` returns ``(N, V, 3)`` mm: every
rest vertex is carried by each segment's transform (rest-relative, see
``recon.skeleton``) and the results are blended by the skin weights ``(V, 10)``.
"""
from __future__ import annotations

import numpy as np

from .skeleton import SEGMENTS, Skeleton


def check_weights(weights, n_vertices: int) -> np.ndarray:
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n_vertices, len(SEGMENTS)):
        raise ValueError(f"weights must be ({n_vertices}, {len(SEGMENTS)}), got {w.shape}")
    if np.any(w < -1e-6) or not np.allclose(w.sum(1), 1.0, atol=1e-3):
        raise ValueError("skin weights must be non-negative and sum to 1 per vertex")
    w = np.clip(w, 0.0, None)
    return w / w.sum(1, keepdims=True)  # exact in float64, whatever precision they were stored in


def skinning_matrices(skeleton: Skeleton, poses: np.ndarray) -> np.ndarray:
    """(N, 10, 3, 4): per segment, the affine map from a rest point to its posed place."""
    T = skeleton.segment_transforms(poses)
    origins = skeleton.rest_origins
    A = T[:, :, :3, :].copy()
    # p' = R (p - o) + t  =  R p + (t - R o)
    A[:, :, :, 3] -= np.einsum("nsab,sb->nsa", T[:, :, :3, :3], origins)
    return A


def skin(skeleton: Skeleton, rest_vertices, weights, poses) -> np.ndarray:
    """Posed vertices (N, V, 3) mm for poses (N, 25), rest vertices (V, 3) mm, weights (V, 10)."""
    v = np.asarray(rest_vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"rest_vertices must be (V, 3), got {v.shape}")
    w = check_weights(weights, len(v))
    A = skinning_matrices(skeleton, poses)                 # (N, S, 3, 4)
    # sum_s w_vs A_s [v; 1] as one product: (V, S*4) weights x homogeneous point, times the
    # (N, S*4, 3) stacked transforms (8x faster than blending the matrices per vertex first)
    vh = np.c_[v, np.ones(len(v))]
    M = (w[:, :, None] * vh[:, None, :]).reshape(len(v), -1)
    return M @ A.transpose(0, 1, 3, 2).reshape(A.shape[0], -1, 3)
