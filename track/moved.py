"""Full-image energies of poses that differ from their batch's common pose in a few limbs.

A local search's candidates (one DOF up or down) and a limb's grid each turn one limb of one pose,
so most of their faces are the same in every candidate. ``moved_energies(energy, poses, level,
whole)`` finds the batch's common pose (the median per DOF: the search's current pose, or the
grid's held body), draws it once with every fragment kept (``recon.raster_fragments``), and draws
of each candidate whose root stays put only the faces its moved segments carry, listing where its
views differ from the common pose's (``recon.raster_moved``: bit for bit what drawing all faces at
the same vertices gives). The MI then swaps only those pixels into the common pose's joint
histograms (``track.mi_covered.mutual_information_moved``: the same sums in another order, so
equal to the whole-view energies to rounding); a likelihood without that form gets the covered
lists rebuilt from the changes. The candidates' fixed vertices are the common pose's (the same
numbers: skinning each candidate afresh gives them to the last bit or so). Candidates that move the
root, or so many segments that most faces move, go to ``whole`` (every face drawn).
"""
from __future__ import annotations

import numpy as np

from recon.camera import project_all
from recon.colour import rgb_to_lab
from recon.raster_fragments import base_fragments
from recon.raster_moved import Changes, covered_lists, rasterize_moved
from recon.raster_points import Covered, point_targets
from recon.skeleton import ROT_COLUMNS, SEGMENTS

from .padding import keep_covered, sizes_of, valid_masks

_ROOT_COLUMNS = np.r_[0:3, list(ROT_COLUMNS[0])]


def moved_segments(moved_dofs: np.ndarray) -> tuple[int, ...] | None:
    """The segments whose place changes when the DOFs ``moved_dofs (25,) bool`` change (those the
    DOFs turn and every segment below them), or None when the root moves (every segment)."""
    if moved_dofs[_ROOT_COLUMNS].any():
        return None
    turned = {s for s, cols in enumerate(ROT_COLUMNS) if moved_dofs[list(cols)].any()}
    changed = True
    while changed:
        more = {s for s, seg in enumerate(SEGMENTS) if seg.parent in turned} - turned
        turned |= more
        changed = bool(more)
    return tuple(sorted(turned))


def moved_energies(energy, poses: np.ndarray, level, whole, *, pixels: list[np.ndarray] | None = None,
                   max_moving: float = 0.5, min_moved: int = 4) -> np.ndarray | None:
    """(P, C) per-view whole-image energies of ``poses (P, 25)`` (``energy`` a
    ``track.energy.ParticleEnergy`` on its sampled path, ``level`` at the working level): the
    candidates that keep the root drawn by their moved faces only, the others by ``whole(energy,
    poses, level) -> (n, C)`` (every face drawn); None when fewer than ``min_moved`` candidates
    keep the root (the common pose's drawing, about three whole ones, would not pay).
    ``pixels`` (one flat array per view): the energies on those working-level pixels only (as
    ``ParticleEnergy.__call__`` computes them), for a likelihood with ``view_energy_moved`` and
    views of one size (else None). ``max_moving``: the largest fraction of faces a group may move."""
    poses = np.atleast_2d(np.asarray(poses, float))
    C, H, W = energy.shape
    lookup = None
    if pixels is not None:                                  # flat pixels -> their index in each view's set
        if energy.view_sizes is not None or not hasattr(level.likelihood, "view_energy_moved"):
            return None
        try:
            lookup = point_targets(pixels, H, W).lookup.reshape(C, -1)
        except ValueError:           # not a set of the image's pixels: the reference says why
            return None
    views, template, faces = energy.views, energy.template, energy.template.faces
    base = np.median(poses, axis=0)
    groups, masks, rest = _groups(template, poses, base, max_moving)
    if sum(map(len, groups.values())) < min_moved:     # the base's drawing would cost more than it saves
        return None
    per_view = np.zeros((len(poses), C))
    if rest:
        rest = sorted(rest)
        per_view[rest] = whole(energy, poses[rest], level)
    keys = list(groups)
    order = np.array([p for k in keys for p in groups[k]])
    member = np.concatenate([np.full(len(groups[k]), g) for g, k in enumerate(keys)])
    moving = np.stack([masks[k][1] for k in keys])
    with views.clock("skinning"):
        vb = views.posed_vertices(base[None])[0]
    with views.clock("projection"):
        uvb, zb = project_all(views.cameras, vb[None])
    with views.clock("rasterising"):
        frags = base_fragments(uvb[0], zb[0], faces, views.synth_colors, H, W, cull_back_faces=views.cull,
                               texture=views.synth_texture)
    sizes = sizes_of(views.cameras)
    valid = None if sizes is None else valid_masks(sizes, (H, W))
    lab_of = (lambda rgb: rgb_to_lab(rgb)) if energy.colour_space == "rgb" else (lambda col: col)    # noqa: E731
    by_changes = hasattr(level.likelihood, "view_energy_moved")      # else the covered lists, rebuilt
    scored = [c for c in range(C) if pixels is None or len(pixels[c])]    # a view with no pixel to score: 0, as the reference
    state = {}
    for c in scored if by_changes else ():                 # each view's base prepared once for every chunk
        px, lab = frags.covered.of(c)
        px, lab = px.astype(np.int64), lab_of(lab)
        if lookup is not None:
            sub = lookup[c][px]
            px, lab = sub[sub >= 0].astype(np.int64), lab[sub >= 0]
        state[c] = level.likelihood.moved_base(c, px, lab, pixels=None if pixels is None else pixels[c])
    for s in range(0, len(order), energy.chunk):
        idx, grp = order[s:s + energy.chunk], member[s:s + energy.chunk]
        n = len(idx)
        with views.clock("skinning"):
            V = views.posed_vertices(poses[idx])
            for g in np.unique(grp):                        # the fixed vertices: the base's own numbers
                fixed = ~masks[keys[g]][0]
                V[np.ix_(grp == g, fixed)] = vb[fixed]
        with views.clock("projection"):
            uv, z = project_all(views.cameras, V)           # (n, C, V, 2): items view-major below
        with views.clock("rasterising"):
            item_view = np.repeat(np.arange(C), n)
            ch = rasterize_moved(frags, np.ascontiguousarray(uv.transpose(1, 0, 2, 3)).reshape(C * n, -1, 2),
                                 np.ascontiguousarray(z.transpose(1, 0, 2)).reshape(C * n, -1), faces, views.synth_colors,
                                 moving, H, W, view=item_view, group=np.tile(grp, C), cull_back_faces=views.cull,
                                 texture=views.synth_texture)
            cov = None if by_changes else covered_lists(frags, ch, item_view)
        for c in scored:
            its = slice(c * n, (c + 1) * n)
            with energy.clock("likelihood"):
                if by_changes:
                    a, e = ch.start[c * n], ch.start[(c + 1) * n] if c + 1 < C else len(ch.pixel)
                    part = Changes(ch.count[its], ch.start[its] - a, ch.pixel[a:e], ch.hit[a:e], lab_of(ch.colour[a:e]))
                    if lookup is not None:
                        part = _in_set(part, lookup[c])
                    per_view[idx, c] = level.likelihood.view_energy_moved(c, state[c], part)
                    continue
                a, e = cov.start[c * n], cov.start[(c + 1) * n] if c + 1 < C else len(cov.pixel)
                part = Covered(cov.count[its], cov.start[its] - a, cov.pixel[a:e], cov.colour[a:e])
                if valid is not None:
                    part = keep_covered(part.items(slice(None)), valid[c])
                per_view[idx, c] = level.likelihood.view_energy_covered(c, part._replace(colour=lab_of(part.colour)))
    return per_view


def _groups(template, poses: np.ndarray, base: np.ndarray, max_moving: float) -> tuple[dict, dict, list]:
    """The poses that keep the root, by the segments they move from ``base`` ({segments: [pose
    index]}), each group's (moving vertices, moving faces) masks, and the other poses' indices (the
    root moved, or more than ``max_moving`` of the faces)."""
    groups: dict = {}
    rest = []
    for p, row in enumerate(poses):
        segs = moved_segments(row != base)
        (rest if segs is None else groups.setdefault(segs, [])).append(p)
    masks = {}
    for segs in list(groups):
        verts = (template.weights[:, list(segs)] > 0).any(1)
        moving = verts[template.faces].any(1)
        if moving.sum() > max_moving * len(template.faces):
            rest += groups.pop(segs)
        else:
            masks[segs] = (verts, moving)
    return groups, masks, rest


def _in_set(changes: Changes, lookup: np.ndarray) -> Changes:
    """``changes`` packed and kept to the pixels of a set, as indices into it (``lookup``: flat
    pixel -> index, -1 outside)."""
    item = np.repeat(np.arange(len(changes.count)), changes.count)
    slot = np.repeat(changes.start, changes.count) + np.arange(len(item)) - np.repeat(
        np.r_[0, np.cumsum(changes.count)][:-1], changes.count)
    sub = lookup[changes.pixel[slot]]
    keep = sub >= 0
    count = np.bincount(item[keep], minlength=len(changes.count)).astype(np.int64)
    return Changes(count, np.r_[0, np.cumsum(count)][:-1].astype(np.int64), sub[keep], changes.hit[slot][keep],
                   changes.colour[slot][keep])

