"""Lost limbs found again from the silhouettes (``APFConfig.limb_recovery``).

When a forearm or a shin is misplaced, the whole-view MI hardly changes (it is a few per cent of a
view's pixels), so the search has nothing to pull it back with and it stays lost for the rest of
the take. The silhouettes say it plainly: the limb's own vertices project onto the background.

``recover_limbs`` checks, after a frame is tracked, each limb's distal segment (forearm, shin): if
in ``min_views`` or more views under half of its vertices fall inside the frame's foreground (the
background subtraction at the working level, dilated by 2 px), the limb is lost. A lost limb is
tried at the limb grid of ``recon.register.limb_grids`` (arms: abduction, flexion, twist, elbow;
legs: hip flexion, knee) with the rest of the body held, each configuration scored by the whole
body's silhouette IoU with the foreground, mean over views; the best is kept when it raises the
IoU by at least ``min_gain`` and covers more of the foreground (not merely a smaller union: a limb
hidden over the torso), the limb is then no longer lost by the same test, and the tracker's own
full-image energy is no higher there (the two cues agree). Views that see under half of the
segment's vertices in their image give no evidence either way.
"""
from __future__ import annotations

import numpy as np

from recon.register import limb_grids
from recon.silhouette import subtract_background
from recon.skeleton import DOF_INDEX, SEGMENT_INDEX

from .padding import crop, per_view
from .temporal import reflect

# a limb by its distal segment and the DOF columns its grid sets (as in limb_grids)
LIMBS = {
    "l_arm": ("l_forearm", ("l_shoulder_ry", "l_shoulder_rz", "l_shoulder_rx", "l_elbow")),
    "r_arm": ("r_forearm", ("r_shoulder_ry", "r_shoulder_rz", "r_shoulder_rx", "r_elbow")),
    "l_leg": ("l_shin", ("l_hip_rx", "l_knee")),
    "r_leg": ("r_shin", ("r_hip_rx", "r_knee")),
}


def foreground(energy, images) -> np.ndarray:
    """(C, H, W) bool: each view's foreground at the working level, dilated by 2 px (in the view's
    own image: a padded view's padding is never foreground, ``track.padding``)."""
    import cv2

    k = np.ones((5, 5), np.uint8)
    return per_view(lambda w, b: cv2.dilate(subtract_background(w, b, min_area_frac=0.0002).astype(np.uint8), k) > 0,
                    energy.working_images(images), energy.backgrounds, energy.view_sizes)


def _inside(energy, pose: np.ndarray, verts: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(C,) the fraction of the vertices ``verts`` of ``pose`` inside each view's image that fall
    inside its mask; 1 (no evidence) for a view that sees fewer than half of them in its image."""
    uv = energy.project(pose[None])[0][:, verts]             # (C, n, 2) px
    out = np.ones(len(masks))
    for c, cam in enumerate(energy.cameras):
        H, W = cam.height, cam.width                          # the view's own image (track.padding)
        x, y = np.round(uv[c, :, 0]).astype(int), np.round(uv[c, :, 1]).astype(int)
        ok = (x >= 0) & (x < W) & (y >= 0) & (y < H)
        if ok.sum() >= 0.5 * len(x):
            out[c] = masks[c, y[ok], x[ok]].sum() / ok.sum()
    return out


def silhouette_iou(energy, poses: np.ndarray, masks: np.ndarray, chunk: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """(n,) the mean over views of each pose's silhouette IoU with ``masks`` (C, H, W), and (n,)
    the foreground pixels its silhouettes cover, summed over views."""
    from recon.raster import rasterize

    iou, covered = np.zeros(len(poses)), np.zeros(len(poses))
    for s in range(0, len(poses), chunk):
        V = energy.template.posed_vertices(poses[s:s + chunk])
        for c, cam in enumerate(energy.cameras):
            m = rasterize(cam, V, energy.template.faces).mask                 # (n, h, w): the camera's own size
            own = crop(masks[c], m.shape[1:])[None]
            inter = np.logical_and(m, own).sum((1, 2))
            union = np.logical_or(m, own).sum((1, 2))
            iou[s:s + chunk] += inter / np.maximum(union, 1)
            covered[s:s + chunk] += inter
    return iou / len(energy.cameras), covered


def recover_limbs(energy, images: np.ndarray, pose: np.ndarray, *, min_views: int = 2,
                  min_gain: float = 0.005, score=None) -> tuple[np.ndarray, dict]:
    """The pose (25,) with each lost limb put back where the silhouettes say it is (see the module
    docstring), and a record: per limb checked, whether it was lost and what was done. With
    ``score(poses (n, 25)) -> (n,)`` (the tracker's full-image energy) a limb is moved only when
    that energy agrees (is no higher at the new pose)."""
    masks = foreground(energy, images)
    seg = np.argmax(energy.template.weights, axis=1)
    grids = {tuple(int(i) for i in k): v for k, v in limb_grids().items()}
    pose = np.asarray(pose, np.float64).copy()
    record = {}
    for limb, (segment, dofs) in LIMBS.items():
        verts = np.flatnonzero(seg == SEGMENT_INDEX[segment])
        if len(verts) < 10:          # a template whose segment has (almost) no vertices of its own: no evidence
            continue
        inside = _inside(energy, pose, verts, masks)
        if int((inside < 0.5).sum()) < min_views:
            continue
        cols = [DOF_INDEX[d] for d in dofs]
        grid = grids[tuple(cols)]
        trial = np.repeat(pose[None], len(grid) + 1, axis=0)
        trial[1:, cols] = grid
        score_iou, covered = silhouette_iou(energy, trial, masks)
        k = int(np.argmax(score_iou))
        entry = {"inside": [round(float(v), 3) for v in inside], "iou": round(float(score_iou[0]), 4)}
        # the limb must cover foreground it did not: a better IoU from a smaller union alone (the
        # limb hidden over the torso) is no evidence of where it is
        if k > 0 and score_iou[k] - score_iou[0] >= min_gain and covered[k] > covered[0]:
            after = _inside(energy, trial[k], verts, masks)
            e = None if score is None else score(np.stack([pose, trial[k]]))
            if e is not None:
                entry["energy"] = [round(float(v), 6) for v in e]
            if int((after < 0.5).sum()) < min_views and (e is None or e[1] <= e[0]):
                pose = trial[k]
                entry.update({"recovered": True, "iou_after": round(float(score_iou[k]), 4),
                              "inside_after": [round(float(v), 3) for v in after]})
        record[limb] = entry
    return pose, record


def recover(energy, images: np.ndarray, est: np.ndarray, x: np.ndarray, levels: dict):
    """(estimate, particles, record) after ``recover_limbs`` (the full-image energy at
    the working level, from ``levels`` or made into it, as its second opinion): the particle set
    moves with the estimate."""
    if (1.0, 0.0) not in levels:
        levels[(1.0, 0.0)] = energy.level(images)
    with energy.clock("recovery"):
        new, record = recover_limbs(energy, images, est, score=lambda P: energy.full(P, levels[(1.0, 0.0)]).energies)
    return new, reflect(x + (new - est)), record
