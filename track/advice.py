"""What a run is told once, after its first tracked frame, about what it can see.

* ``warn_blind_views`` — cameras whose silhouette hardly overlaps the tracked body (a calibration
  that does not fit the images).
* ``part_contrast`` / ``warn_low_contrast`` — body parts whose colours are close to the mean
  background where they fall. The MI compares the frame with the template drawn over the mean
  background, so a part drawn in nearly the background's colours changes the synthesised view
  little wherever it goes, and MI alone cannot hold it (the benchmark's hard room: trousers in the
  floor's colours, thighs 6-14 Delta E from the background against 32-45 on the plain bodies, the
  legs lost with MI, held with MI + silhouette: docs/tracking.md).
"""
from __future__ import annotations

import warnings

import numpy as np

from recon.colour import rgb_to_lab
from recon.skeleton import SEGMENT_NAMES

LOW_CONTRAST_DELTA_E = 12.0    # a part's median Delta E from the background, over the views, below which MI is warned of


def first_frame_advice(rec: dict, seq, cam_idx: list[int], template, pose: np.ndarray, likelihood: str) -> None:
    """Both warnings for a run's first tracked frame (record ``rec``, estimate ``pose``) of ``seq``'s
    cameras ``cam_idx``."""
    warn_blind_views(rec, [seq.camera_names[i] for i in cam_idx])
    warn_low_contrast(template, [seq.cameras[i] for i in cam_idx], [seq.background(i) for i in cam_idx], pose,
                      likelihood)


def warn_blind_views(rec: dict, names: list[str]) -> None:
    """A warning naming the cameras (``names``, in the record's order) whose silhouette IoU in the
    frame record ``rec`` is under 0.05: the body is tracked where that view does not see it."""
    blind = [n for n, v in zip(names, rec["silhouette_iou"], strict=True) if v < 0.05]
    if blind:
        warnings.warn(f"frame {rec['frame']}: the tracked body and the observed silhouette hardly overlap in camera(s) "
                      f"{blind} (IoU < 0.05): is their calibration right?")


def part_contrast(template, cameras, backgrounds, pose: np.ndarray) -> dict[str, np.ndarray]:
    """Per segment (by name), per camera ``(C,)``: the median CIELab distance (Delta E 76) between
    the template's vertex colours at ``pose`` (25,) and the background ``(H, W, 3)`` RGB of that
    camera at the pixels the segment's vertices project to (NaN where none falls in the image);
    each vertex counts for the segment it is weighted to most. A heuristic: the baked vertex
    colours stand for a textured template's, and hidden vertices count as seen."""
    V = template.posed_vertices(np.asarray(pose, float)[None])[0]
    seg = np.argmax(template.weights, axis=1)
    lab = rgb_to_lab(np.asarray(template.colors, np.float32))
    out = {name: np.full(len(cameras), np.nan) for name in SEGMENT_NAMES}
    for c, (cam, bg) in enumerate(zip(cameras, backgrounds, strict=True)):
        uv, z = cam.project(V, return_depth=True)
        x, y = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        ok = (z > 0) & (x >= 0) & (x < cam.width) & (y >= 0) & (y < cam.height)
        bg_lab = rgb_to_lab(np.asarray(bg, np.float32)[y[ok].astype(int), x[ok].astype(int)])
        d = np.linalg.norm(lab[ok] - bg_lab, axis=1)
        for s, name in enumerate(SEGMENT_NAMES):
            here = seg[ok] == s
            if here.any():
                out[name][c] = float(np.median(d[here]))
    return out


def warn_low_contrast(template, cameras, backgrounds, pose: np.ndarray, likelihood: str,
                      threshold: float = LOW_CONTRAST_DELTA_E) -> list[str]:
    """A warning naming the parts whose ``part_contrast`` (median over the cameras that see them)
    is under ``threshold`` Delta E, when ``likelihood`` is MI alone; returns those parts."""
    if likelihood != "mi":
        return []
    contrast = {k: float(np.nanmedian(v)) for k, v in part_contrast(template, cameras, backgrounds, pose).items()
                if np.isfinite(v).any()}
    low = [k for k, v in contrast.items() if v < threshold]
    if low:
        warnings.warn(f"the template's {', '.join(low)} are within Delta E "
                      f"{', '.join(f'{contrast[k]:.0f}' for k in low)} of the mean background where they fall "
                      f"(median over the views; under {threshold:g}): MI alone can hardly see them move there; "
                      "--likelihood mi+silhouette held such a scene (docs/tracking.md)")
    return low
