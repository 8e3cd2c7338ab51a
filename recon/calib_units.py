"""Units of a calibration's translations: their factors to mm, and a check that the cameras read in them form a capture volume."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .camera import Camera
from .errors import InputError


UNIT_MM = {"m": 1000.0, "mm": 1.0, "cm": 10.0}


def _unit(units: str) -> float:
    if units not in UNIT_MM:
        raise ValueError(f"units must be one of {sorted(UNIT_MM)}, got {units!r}")
    return UNIT_MM[units]


# camera centres further apart than this, or all closer than that, mean the units are wrong
_SPREAD_MM = (100.0, 200_000.0)


def check_optics(cameras: Sequence[Camera], path: Path) -> None:
    """Refuse a camera whose horizontal field of view is not a lens's (under 0.5 or over 175
    degrees: a focal length in the wrong units, or a typo), naming it and its focal length."""
    for c in cameras:
        for axis, (fov, f, n) in enumerate(zip(c.fov_deg(), (c.K[0, 0], c.K[1, 1]), (c.width, c.height), strict=True)):
            if not 0.5 <= fov <= 175.0:
                raise InputError(path, f"camera {c.name!r}: a {'horizontal' if axis == 0 else 'vertical'} focal length of "
                                       f"{f:.6g} px gives a {fov:.3g} degree field of view over {n} px: not a camera's")
        if not 0.1 <= c.K[0, 0] / c.K[1, 1] <= 10.0:
            raise InputError(path, f"camera {c.name!r}: focal lengths {c.K[0, 0]:.6g} and {c.K[1, 1]:.6g} px give pixels "
                                   f"{c.K[0, 0] / c.K[1, 1]:.3g} times as wide as they are high")
        cx, cy = c.K[0, 2], c.K[1, 2]
        if not (-c.width <= cx <= 2 * c.width and -c.height <= cy <= 2 * c.height):
            raise InputError(path, f"camera {c.name!r}: the principal point ({cx:.6g}, {cy:.6g}) lies far outside its "
                                   f"{c.width}x{c.height} image")
        if abs(c.K[0, 1]) > 0.5 * c.K[0, 0]:
            raise InputError(path, f"camera {c.name!r}: a skew of {c.K[0, 1]:.6g} px is not a camera's")
        if np.any(np.abs(c.dist) > 1e4):
            raise InputError(path, f"camera {c.name!r}: distortion coefficients {np.asarray(c.dist).tolist()} are not a lens's")


def check_calibration(cameras: Sequence[Camera], path: Path, units: str) -> None:
    """Every reader's checks of the cameras it read from ``path``: their names (``check_names``),
    optics (``check_optics``) and the spread of their centres in ``units`` (``check_units``)."""
    check_names(cameras, path)
    check_optics(cameras, path)
    check_units(cameras, path, units)


def check_names(cameras: Sequence[Camera], path: Path) -> None:
    """Refuse camera names that the sequence's own calibration files (EasyMocap YAML, whose keys
    may hold only letters, digits, ``-``, ``_`` and spaces) and image folders cannot carry, and
    names given twice; naming the file."""
    import re

    names = [c.name for c in cameras]
    for n in names:
        if not re.fullmatch(r"[A-Za-z0-9_\- ]+", n) or n.strip() != n:
            raise InputError(path, f"camera name {n!r} holds characters the sequence's calibration files cannot "
                                   "(letters, digits, '-', '_' and inner spaces only): rename the camera")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(path, f"camera name(s) {dupes} appear more than once")


def check_units(cameras: Sequence[Camera], path: Path, units: str, *, units_from: str = "--units") -> None:
    """Refuse a calibration whose cameras are implausibly far apart (> 200 m) or close together
    (all within 10 cm) once read in ``units``, naming the units that would make them plausible
    and where to give them (``units_from``: an option, or a sequence's meta.json)."""
    if len(cameras) < 2:
        return
    C = np.array([c.centre for c in cameras])
    with np.errstate(over="ignore", invalid="ignore"):
        spread = float(np.max(np.linalg.norm(C[:, None] - C[None], axis=2)))
    if _SPREAD_MM[0] <= spread <= _SPREAD_MM[1]:
        return
    fits = [u for u, s in UNIT_MM.items() if _SPREAD_MM[0] <= spread / UNIT_MM[units] * s <= _SPREAD_MM[1]
            and 500.0 <= spread / UNIT_MM[units] * s <= 50_000.0]
    hint = f"; the translations look like {fits[0]}: give {units_from} {fits[0]}" if fits else ""
    raise InputError(path, f"cameras read in {units} are {spread / 1000:.4g} m apart, not a capture volume{hint}")
