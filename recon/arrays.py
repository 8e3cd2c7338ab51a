"""One shape check for every function that takes arrays: ``checked(name, a, shape)``.

    uv = checked("uv", uv, ("B", "V", 2), dtype=np.float64, sizes=dims)
    z = checked("z", z, ("B", "V"), dtype=np.float64, sizes=dims)     # the same B and V as uv

A shape is a tuple of ints (exactly that size), names (any size, written in the message; a name
used twice, or already in ``sizes``, must have the same size everywhere) and, first, ``...``
(any number of leading dimensions). A mismatch is a ValueError that says what was expected and
what came: ``uv must be (B, V, 2), got (4, 10, 3)``.
"""
from __future__ import annotations

import numpy as np


def _spec(shape: tuple) -> str:
    return "(" + ", ".join("..." if d is Ellipsis else str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def checked(name: str, a, shape: tuple, *, dtype=None, contiguous: bool = False,
            sizes: dict | None = None) -> np.ndarray:
    """``a`` as an ndarray (of ``dtype`` when given; C-contiguous with ``contiguous``) whose
    shape matches ``shape`` (see the module docstring), or ValueError naming ``name``, the shape
    it must have and the one it has. ``sizes`` (name -> size) is read and filled in, so that the
    arrays of one call can be held to the same sizes."""
    arr = np.ascontiguousarray(a, dtype=dtype) if contiguous else np.asarray(a, dtype=dtype)
    lead = bool(shape) and shape[0] is Ellipsis
    dims = shape[1:] if lead else shape
    if Ellipsis in dims:
        raise TypeError(f"'...' may only come first in a shape, got {shape}")
    got = arr.shape
    ok = len(got) >= len(dims) if lead else len(got) == len(dims)
    seen = {} if sizes is None else sizes
    new = {}
    if ok:
        for want, have in zip(dims, got[len(got) - len(dims):], strict=True):
            if isinstance(want, str):
                size = seen.get(want, new.get(want))
                if size is not None and size != have:
                    ok = False
                    break
                new[want] = have
            elif want != have:
                ok = False
                break
    if not ok:
        known = {k: v for k, v in {**seen, **new}.items() if k in dims}
        where = f" with {', '.join(f'{k} = {v}' for k, v in known.items())}" if known and sizes else ""
        raise ValueError(f"{name} must be {_spec(shape)}{where}, got {tuple(got)}")
    if sizes is not None:
        sizes.update(new)
    return arr
