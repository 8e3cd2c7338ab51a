"""The output folder of `track synth`: what a path holds, and the overwrite-safe swap of a finished
replacement for an old sequence (never removing what `track synth` did not make)."""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path


from recon.errors import InputError
from recon.fileio import atomic_temp_target


# --- the output folder ---------------------------------------------------------------
TOOL = "track synth"                 # the marker in STATE that says a folder is ours
STATE = ".synth-config.json"
# every top-level entry of a sequence folder that `track synth` writes (overview.png:
# `track overview` writes it there by default)
SYNTH_ENTRIES = frozenset({"meta.json", STATE, "intri.yml", "extri.yml", "images", "background", "tpose", "gt",
                           "overview.png"})


def _is_temp(name: str) -> bool:
    """Whether ``name`` is an atomic-write temporary of one of SYNTH_ENTRIES."""
    return atomic_temp_target(name) in SYNTH_ENTRIES


@dataclass
class Folder:
    """What an output path holds: ``kind`` 'absent', 'empty' or 'synth' (made by track synth)."""
    kind: str
    digest: str | None = None   # settings digest of a 'synth' folder
    complete: bool = False      # meta.json, written last, is there


def _marker_digest(state: Path) -> str | None:
    """The settings digest in a .synth-config.json that marks its folder as ours, else None.

    Accepts ``{"tool": "track synth", "digest", "config"}`` and the older ``{"digest", "config"}``."""
    try:
        d = json.loads(state.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if (isinstance(d, dict) and d.get("tool", TOOL) == TOOL and isinstance(d.get("digest"), str)
            and isinstance(d.get("config"), dict)):
        return d["digest"]
    return None


def inspect_folder(path: Path) -> Folder:
    """Classify ``path`` as an output folder; InputError if it is not ``track synth``'s to write.

    A non-empty folder is ours only if its .synth-config.json carries the marker and every
    top-level entry is one synth writes (atomic-write temporaries of those included); such
    temporaries alone count as empty. Reads only; touches nothing.
    """
    if not path.exists():
        return Folder("absent")
    if not path.is_dir():
        raise InputError(path, "exists and is not a folder; choose another output folder")
    entries = sorted(e for e in os.listdir(path) if not _is_temp(e))
    if not entries:
        return Folder("empty")
    foreign = [e for e in entries if e not in SYNTH_ENTRIES]
    if foreign:
        listed = ", ".join(foreign[:8]) + (f" and {len(foreign) - 8} more" if len(foreign) > 8 else "")
        raise InputError(path, f"holds files track synth did not write: {listed}; move them or choose another folder")
    digest = _marker_digest(path / STATE)
    if digest is None:
        raise InputError(path, f"folder is not empty and was not made by track synth (no valid {STATE}); "
                               "move its contents or choose another folder")
    return Folder("synth", digest, (path / "meta.json").is_file())


def _output_path(out: str | Path) -> Path:
    """``out`` made absolute (a symlink to a folder: the folder); InputError if it or a parent is a file."""
    out = Path(os.path.abspath(out))
    if out.is_symlink():
        out = out.resolve()
    p = out
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise InputError(p, "exists and is not a folder; choose another output folder")
    return out


def _sibling(out: Path, role: str) -> Path:
    """The fixed-name folder beside ``out`` for a replacement: role 'new' (being rendered) or 'old' (moved aside)."""
    return out.parent / f".{out.name}.synth-{role}"


def _plan(out: Path, digest: str, overwrite: bool) -> str:
    """What to do with ``out``: 'done' (complete with these settings), 'write' (render into it,
    resuming what is there) or 'replace' (render beside it, then swap it in); InputError if the
    folder is not ours, or holds other settings and ``overwrite`` is off."""
    f = inspect_folder(out)
    if f.kind != "synth":
        return "write"
    if overwrite:
        return "replace"
    if f.digest != digest:
        raise InputError(out, "folder holds a sequence made with other settings; use --overwrite to replace it, "
                              "or choose another folder")
    return "done" if f.complete else "write"


def _remove_synth_folder(path: Path) -> None:
    """Remove a folder that inspect_folder accepts as ours (InputError otherwise), its marker last,
    so that a removal that is killed leaves a folder still recognisably ours."""
    inspect_folder(path)
    for name in sorted(os.listdir(path), key=lambda e: e == STATE):
        p = path / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
    path.rmdir()


def _recover_swap(out: Path) -> None:
    """Undo the remains of a replacement killed while swapping folders (see _swap).

    Killed after the old sequence was moved aside: it is moved back (the complete new one stays
    beside it, and a rerun swaps it in without rendering); killed while the old one was being
    removed: the rest of it is removed."""
    old = _sibling(out, "old")
    if not old.exists():
        return
    if not out.exists():
        os.rename(old, out)
    else:
        _remove_synth_folder(old)


def _swap(new: Path, out: Path) -> None:
    """Put the complete sequence ``new`` in the place of ``out``: old aside, new in, old removed."""
    old = _sibling(out, "old")
    os.rename(out, old)
    os.rename(new, out)
    _remove_synth_folder(old)


def _nothing_rendered() -> dict:
    """synthesize's figures when the sequence was already complete."""
    return {"resumed": True, "frames_rendered": 0, "clipped": {}, "s_per_frame": 0.0, "median_s_per_frame": 0.0}
