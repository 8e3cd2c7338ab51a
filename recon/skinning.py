"""SSD / linear blend skinning, batched.

``skin(skeleton, rest_vertices, weights, poses)`` returns ``(N, V, 3)`` mm: every
rest vertex is carried by each segment's transform (rest-relative, see
``recon.skeleton``) and the results are blended by the skin weights ``(V, 10)``.
"""
from __future__ import annotations

import numpy as np

from .arrays import checked
from .skeleton import SEGMENTS, Skeleton


def check_weights(weights, n_vertices: int) -> np.ndarray:
    """Skin weights as (n_vertices, 10) float64, rows renormalised to sum to exactly 1; ValueError unless they have
    that shape, are non-negative and sum to 1 (within 1e-3) per vertex."""
    w = checked("weights", weights, (n_vertices, len(SEGMENTS)), dtype=np.float64)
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


def blend_matrix(rest_vertices, weights) -> np.ndarray:
    """(V, 10 * 4): each vertex's skin weights times its homogeneous rest position, the left
    factor of ``skin_blended`` (computed once for a template, used for any number of poses)."""
    v = checked("rest_vertices", rest_vertices, ("V", 3), dtype=np.float64)
    w = check_weights(weights, len(v))
    vh = np.c_[v, np.ones(len(v))]
    return np.ascontiguousarray((w[:, :, None] * vh[:, None, :]).reshape(len(v), -1))


def skin_blended(skeleton: Skeleton, blend: np.ndarray, poses) -> np.ndarray:
    """Posed vertices (N, V, 3) mm for poses (N, 25) from a template's ``blend_matrix``:
    sum_s w_vs A_s [v; 1] for all poses as one matrix product (V, S*4) x (S*4, N*3)."""
    A = skinning_matrices(skeleton, poses)                 # (N, S, 3, 4)
    N = A.shape[0]
    checked("blend", blend, ("V", A.shape[1] * 4))
    out = blend @ A.transpose(1, 3, 0, 2).reshape(-1, N * 3)          # (V, N*3)
    return np.ascontiguousarray(out.reshape(len(blend), N, 3).transpose(1, 0, 2))


def skin(skeleton: Skeleton, rest_vertices, weights, poses) -> np.ndarray:
    """Posed vertices (N, V, 3) mm for poses (N, 25), rest vertices (V, 3) mm, weights (V, 10)."""
    return skin_blended(skeleton, blend_matrix(rest_vertices, weights), poses)
