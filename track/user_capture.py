"""A synthetic sequence stripped to what a user of another tool has, for testing the own-capture path.

``strip_sequence(seq, out)`` writes, from a folder ``track synth`` made: the frames
(``images/<cam>/000000.jpg`` as EasyMocap lays them out, or ``videos=True``: one ``<cam>.avi``
per camera), the calibration as EasyMocap's own ``intri.yml`` / ``extri.yml`` (quoted names,
``dist_`` or ``D_``, no image size, ``T`` in metres), and ``background/<cam>.png`` and
``tpose/<cam>.png`` (each optional). No meta.json, no ground truth.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np

from recon.fileio import write_text

from .sequence import open_sequence


def _matrix(name: str, m: np.ndarray) -> str:
    m = np.asarray(m, np.float64)
    m = m.reshape(m.shape[0], -1) if m.ndim > 1 else m.reshape(-1, 1)
    data = ", ".join(repr(float(v)) for v in m.ravel())
    return f"{name}: !!opencv-matrix\n  rows: {m.shape[0]}\n  cols: {m.shape[1]}\n  dt: d\n  data: [{data}]\n"


def easymocap_text(cameras, *, dist_key: str = "dist") -> tuple[str, str]:
    """(intri.yml, extri.yml) text as EasyMocap writes them (no H_/W_; T in metres)."""
    head = "%YAML:1.0\n---\nnames:\n" + "".join(f'  - "{c.name}"\n' for c in cameras)
    intri = head + "".join(_matrix(f"K_{c.name}", c.K) + _matrix(f"{dist_key}_{c.name}", np.asarray(c.dist).reshape(1, 5))
                           for c in cameras)
    extri = head + "".join(_matrix(f"R_{c.name}", cv2.Rodrigues(np.asarray(c.R, np.float64))[0])
                           + _matrix(f"Rot_{c.name}", c.R) + _matrix(f"T_{c.name}", np.asarray(c.t) / 1000.0)
                           for c in cameras)
    return intri, extri


def strip_sequence(seq_dir: str | Path, out: str | Path, *, videos: bool = False, background: bool = True,
                   tpose: bool = True, dist_key: str = "dist") -> Path:
    """Write the stripped copy of ``seq_dir`` into ``out`` (created; must not exist)."""
    seq = open_sequence(seq_dir)
    out = Path(out)
    out.mkdir(parents=True)
    intri, extri = easymocap_text(seq.cameras, dist_key=dist_key)
    write_text(out / "intri.yml", intri)
    write_text(out / "extri.yml", extri)
    for c in seq.cameras:
        if videos:
            (out / "videos").mkdir(exist_ok=True)
            w = cv2.VideoWriter(str(out / "videos" / f"{c.name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), seq.fps,
                                (c.width, c.height))
            for k in range(seq.n_frames):
                w.write(cv2.cvtColor(seq.image(c.name, k), cv2.COLOR_RGB2BGR))
            w.release()
        else:
            d = out / "images" / c.name
            d.mkdir(parents=True)
            for k in range(seq.n_frames):
                shutil.copyfile(seq.image_path(c.name, k), d / seq.image_path(c.name, k).name)
        for what, keep in (("background", background), ("tpose", tpose)):
            src = Path(seq_dir) / what / f"{c.name}.png"
            if keep and src.is_file():
                (out / what).mkdir(exist_ok=True)
                shutil.copyfile(src, out / what / f"{c.name}.png")
    return out
