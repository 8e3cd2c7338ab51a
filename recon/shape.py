"""Change a template's proportions: limb lengths and girths, segment by segment."""
from __future__ import annotations

import numpy as np

from .skeleton import JOINT_INDEX, JOINT_SEGMENT, SEGMENT_INDEX, SEGMENTS, Skeleton
from .template import Template

# The shape a fit may change, symmetric: one (length, girth) pair per part, both sides alike
SHAPE_PARTS = ("torso", "head", "upperarm", "forearm", "thigh", "shin")
N_SHAPE = 2 * len(SHAPE_PARTS)


def shape_from_vector(q) -> dict[str, tuple[float, float]]:
    """Per-segment (length, girth) factors from a (12,) vector of their logarithms, ordered as
    SHAPE_PARTS (length, girth, length, girth, ...); both sides of a limb alike."""
    q = np.exp(np.asarray(q, dtype=np.float64))
    out = {}
    for i, part in enumerate(SHAPE_PARTS):
        f = (float(q[2 * i]), float(q[2 * i + 1]))
        for name in ((part,) if part in ("torso", "head") else ("l_" + part, "r_" + part)):
            out[name] = f
    return out


def _maps(template: Template, shape: dict[str, tuple[float, float]]):
    """Per segment (old origin, new origin, unit bone axis, length, girth), and the moved joints."""
    rest = template.skeleton.rest_joints
    origins = template.skeleton.rest_origins
    maps = []
    for s, seg in enumerate(SEGMENTS):
        d = rest[JOINT_INDEX[seg.end]] - rest[JOINT_INDEX[seg.origin]]
        d = d / np.linalg.norm(d)
        L, G = shape.get(seg.name, (1.0, 1.0))
        o2 = _apply(maps[seg.parent], origins[s]) if seg.parent >= 0 else origins[s]
        maps.append((origins[s], o2, d, L, G))
    joints = np.array([_apply(maps[SEGMENT_INDEX[JOINT_SEGMENT[j]]], rest[i]) for j, i in JOINT_INDEX.items()])
    return maps, joints


def _apply(m, p):
    o, o2, d, L, G = m
    r = p - o
    along = (r @ d)[..., None] * d
    return o2 + L * along + G * (r - along)


def reshape_points(template: Template, shape: dict, vertices: np.ndarray, weights: np.ndarray):
    """(rest vertices (k, 3), rest joints (15, 3)) of some of ``template``'s rest vertices after
    ``reshape`` without its floor shift (which moves a posed body not at all)."""
    maps, joints = _maps(template, shape)
    o = np.stack([m[0] for m in maps])
    o2 = np.stack([m[1] for m in maps])
    d = np.stack([m[2] for m in maps])
    LG = np.array([(m[3], m[4]) for m in maps])
    r = vertices[None] - o[:, None]                                       # (S, k, 3)
    t = np.einsum("skc,sc->sk", r, d)
    along = t[..., None] * d[:, None]
    per_seg = o2[:, None] + LG[:, 0, None, None] * along + LG[:, 1, None, None] * (r - along)
    return np.einsum("ks,skc->kc", weights, per_seg), joints


def reshape(template: Template, shape: dict[str, tuple[float, float]]) -> Template:
    """Change limb lengths and girths: each segment scales its rest geometry by ``length``
    along its bone and ``girth`` across it; the skin weights blend the segment maps."""
    verts, joints = reshape_points(template, shape, template.vertices, template.weights)
    floor = verts[:, 2].min()
    verts[:, 2] -= floor
    joints[:, 2] -= floor
    return Template(verts, template.faces, template.colors, template.weights, Skeleton(joints),
                    name=template.name, meta=dict(template.meta, shape=shape))
