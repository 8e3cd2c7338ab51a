"""Tracker settings given as data (a ``--config`` JSON file, a batch manifest's settings), checked into an ``APFConfig``."""
from __future__ import annotations

from .apf import APFConfig


def config_from(over, where):
    """The tracker's settings (``track.apf.APFConfig``): the defaults with ``over``'s (a dict read
    from ``where``, a JSON config file or a batch manifest) put in, each checked by name and type;
    InputError naming ``where`` otherwise."""
    from recon.errors import InputError

    cfg = APFConfig()
    if not isinstance(over, dict):
        raise InputError(where, "must hold a JSON object of settings (see track.apf.APFConfig)")
    for k, v in over.items():
        if not hasattr(cfg, k):
            raise InputError(where, f"unknown setting {k!r}")
        want = type(getattr(cfg, k))
        ok = isinstance(v, want) or (want is float and isinstance(v, int) and not isinstance(v, bool))
        if not ok or (want is int and isinstance(v, bool)):
            raise InputError(where, f"setting {k!r} must be {want.__name__}, got {v!r}")
        setattr(cfg, k, float(v) if want is float else v)
    try:
        cfg.check()
    except ValueError as e:
        raise InputError(where, f"bad tracker setting: {e}") from None
    return cfg
