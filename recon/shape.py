"""Change a template's proportions: limb lengths and girths, segment by segment."""
from __future__ import annotations

import numpy as np

from .skeleton import JOINT_INDEX, JOINT_SEGMENT, SEGMENT_INDEX, SEGMENTS, Skeleton
from .template import Template


def reshape(template: Template, shape: dict[str, tuple[float, float]]) -> Template:
    """Change limb lengths and girths: each segment scales its rest geometry by ``length``
    along its bone and ``girth`` across it; the skin weights blend the segment maps."""
    rest = template.skeleton.rest_joints
    origins = template.skeleton.rest_origins
    new_origins = origins.copy()
    maps = []  # per segment: (old origin, new origin, axis, length, girth)

    def apply(m, p):
        o, o2, d, L, G = m
        r = p - o
        along = (r @ d)[..., None] * d
        return o2 + L * along + G * (r - along)

    for s, seg in enumerate(SEGMENTS):
        d = rest[JOINT_INDEX[seg.end]] - rest[JOINT_INDEX[seg.origin]]
        d = d / np.linalg.norm(d)
        L, G = shape.get(seg.name, (1.0, 1.0))
        if seg.parent >= 0:
            new_origins[s] = apply(maps[seg.parent], origins[s])
        maps.append((origins[s], new_origins[s], d, L, G))
    per_seg = np.stack([apply(m, template.vertices) for m in maps])            # (S, V, 3)
    verts = np.einsum("vs,svc->vc", template.weights, per_seg)
    joints = np.array([apply(maps[SEGMENT_INDEX[JOINT_SEGMENT[j]]], rest[i]) for j, i in JOINT_INDEX.items()])
    floor = verts[:, 2].min()
    verts[:, 2] -= floor
    joints[:, 2] -= floor
    return Template(verts, template.faces, template.colors, template.weights, Skeleton(joints),
                    name=template.name, meta=dict(template.meta, shape=shape))
