"""Pictures: the ground-truth (or tracked) skeleton drawn over every camera's view."""
from __future__ import annotations

import numpy as np

from recon.camera import Camera
from recon.skeleton import BONES, JOINT_INDEX, JOINTS

_LEFT, _RIGHT, _MID = (60, 200, 255), (255, 120, 40), (80, 255, 80)


def _colour(name: str):
    return _LEFT if name.startswith("l_") else _RIGHT if name.startswith("r_") else _MID


def draw_skeleton(image: np.ndarray, cam: Camera, joints: np.ndarray, *, thickness: int = 2) -> np.ndarray:
    """Return a copy of ``image`` (H, W, 3) uint8 with joints (15, 3) mm drawn (left blue, right orange)."""
    import cv2

    img = np.ascontiguousarray(image.copy())
    uv = cam.project(np.asarray(joints, dtype=np.float64))
    for a, b in BONES:
        pa, pb = uv[JOINT_INDEX[a]], uv[JOINT_INDEX[b]]
        if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
            cv2.line(img, tuple(np.rint(pa).astype(int)), tuple(np.rint(pb).astype(int)), _colour(b), thickness, cv2.LINE_AA)
    for name, p in zip(JOINTS, uv, strict=True):
        if np.all(np.isfinite(p)):
            cv2.circle(img, tuple(np.rint(p).astype(int)), thickness + 1, _colour(name), -1, cv2.LINE_AA)
    return img


def mosaic(images: list[np.ndarray], labels: list[str], *, columns: int | None = None) -> np.ndarray:
    """Tile images (H, W, 3) into one picture with a label on each; images of different sizes
    (cameras of different resolutions) each at the top left of a cell of the largest size."""
    import cv2

    n = len(images)
    cols = columns or int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    h, w = max(im.shape[0] for im in images), max(im.shape[1] for im in images)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, (img, lab) in enumerate(zip(images, labels, strict=True)):
        r, c = divmod(k, cols)
        tile = np.ascontiguousarray(img.copy())
        cv2.putText(tile, lab, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, lab, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1, cv2.LINE_AA)
        out[r * h:r * h + tile.shape[0], c * w:c * w + tile.shape[1]] = tile
    return out


def sequence_overview(seq, frame: int = 0, joints: np.ndarray | None = None) -> np.ndarray:
    """Every camera's ``frame`` with the skeleton (ground truth unless ``joints`` (15, 3) given)."""
    if joints is None:
        if seq.gt_joints is None:
            raise ValueError(f"{seq.root}: no ground truth joints to draw (gt/joints.csv)")
        joints = seq.gt_joints[frame]
    tiles = [draw_skeleton(seq.image(i, frame), cam, joints) for i, cam in enumerate(seq.cameras)]
    return mosaic(tiles, [f"{cam.name}  frame {frame}" for cam in seq.cameras])
