"""Atomic file writing: every output goes to a temporary file first, then is renamed (reading images
and videos is ``recon.images``).

Also ``folder_lock``: one writer at a time for an output folder."""
from __future__ import annotations

import contextlib
import os
import re
import tempfile
from pathlib import Path
from typing import Iterable, Iterator


def _check_folders_above(path: Path) -> None:
    """InputError when the nearest existing folder above ``path`` is a file."""
    from .errors import InputError

    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(parent, "is a file, so nothing can be written inside it")
            return


def check_writable_path(path: str | Path) -> None:
    """InputError unless ``path`` can become a file: not a folder, and no file where one of its
    folders should be (the folders that are missing are made when it is written)."""
    from .errors import InputError

    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder; give a file name")
    if path.exists() and not path.is_file():    # renaming onto it would replace the device or pipe
        raise InputError(path, "is a device or a pipe, not a file; give a file name")
    _check_folders_above(path)


def refuse_overwriting(outputs: Iterable[str | Path | None], protected: Iterable[str | Path]) -> None:
    """InputError naming the output when one of ``outputs`` (files a command will write; None
    skipped) is one of the ``protected`` files (what the command reads: a template, a run's
    records) or lies inside a protected folder (a sequence folder, a run's frames): a command
    never writes over its own inputs."""
    from .errors import InputError

    guard = [Path(g).resolve() for g in protected]
    for out in outputs:
        if out is None or str(out) == "":
            continue
        o = Path(out).resolve()
        for g in guard:
            if o == g or (g.is_dir() and o.is_relative_to(g)):
                raise InputError(Path(out), f"is {'inside ' if o != g else ''}{g}, which this command reads; "
                                            "write the output somewhere else")
        seq = sequence_input_holding(o)
        if seq is not None:
            raise InputError(Path(out), f"is {'inside ' if o != seq else ''}{seq}, a sequence folder's own input; "
                                        "write the output somewhere else")


def refuse_colliding(outputs: Iterable[tuple[str, str | Path | None]]) -> None:
    """InputError naming the path when two of a command's ``outputs`` (``(what, path)``; None
    skipped) are the same file: the first would be lost under the second."""
    from .errors import InputError

    seen: dict[Path, str] = {}
    for what, out in outputs:
        if out is None or str(out) == "":
            continue
        p = Path(out).resolve()
        if p in seen:
            raise InputError(Path(out), f"is given as both {seen[p]} and {what}: one would be lost; give each its own name")
        seen[p] = what


SEQUENCE_INPUTS = ("meta.json", "intri.yml", "extri.yml", "images", "videos", "background", "tpose", "gt")


def sequence_input_holding(path: Path) -> Path | None:
    """The input (``SEQUENCE_INPUTS``: meta.json, the calibration, frames, stills, ground truth) of any
    sequence folder (a folder holding meta.json and intri.yml) that ``path`` (resolved) is or lies
    inside; None when it is no sequence's input. Guards the sequences a command was not given."""
    for parent in path.parents:
        if (parent / "meta.json").is_file() and (parent / "intri.yml").is_file():
            rel = path.relative_to(parent).parts
            if rel and rel[0] in SEQUENCE_INPUTS:
                return parent / rel[0]
    return None


def check_writable_folder(path: str | Path) -> None:
    """InputError unless ``path`` can be (or is) a folder: not a file, and no file where one of
    the folders above it should be."""
    from .errors import InputError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(path, "is a file; give a folder")
    _check_folders_above(path)


@contextlib.contextmanager
def atomic_path(path: str | Path, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The temporary name keeps ``path``'s suffix (or ``suffix``) because some writers
    (OpenCV's FileStorage, ``cv2.imwrite``, trimesh) choose the format from it.
    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    check_writable_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from .errors import InputError

    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix or path.suffix, dir=path.parent)
    except OSError as e:        # name the user's file, not the temporary one
        raise InputError(path, f"cannot be written here ({e.strerror or e})") from None
    os.close(fd)
    tmp = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        if e.filename is None or Path(e.filename) == tmp:   # a full disk names no file, or the temporary one
            raise InputError(path, f"cannot be written ({e.strerror or e})") from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def folder_lock(folder: str | Path) -> Iterator[Path]:
    """Hold the exclusive write lock of ``folder`` for the ``with`` block, or fail at once.

    The lock is a non-blocking ``fcntl.flock`` on ``.<name>.lock`` beside the folder (not in
    it, so that it holds while the folder itself is renamed or replaced). If another process
    holds it, InputError "another process is writing ...". The (empty) lock file is removed on
    release; one left behind by a killed process is simply taken over, since the kernel drops
    a dead process's lock.
    """
    import fcntl

    from .errors import InputError

    folder = Path(os.path.abspath(folder))
    lock = folder.parent / f".{folder.name}.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise InputError(folder, f"another process is writing this folder (it holds {lock}); "
                                     "wait for it to finish or choose another folder") from None
        try:  # the previous holder may have removed the file between our open and our lock
            st, held = os.stat(lock), os.fstat(fd)
            if (st.st_dev, st.st_ino) == (held.st_dev, held.st_ino):
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        yield lock
    finally:
        try:
            if os.fstat(fd).st_size == 0:  # ours: never remove a file someone wrote into
                lock.unlink(missing_ok=True)
        finally:
            os.close(fd)


_TEMP_NAME = re.compile(r"\.(?P<stem>.+)\.[a-z0-9_]+(?P<suffix>\.[A-Za-z]+)")


def atomic_temp_target(name: str) -> str | None:
    """The file name that ``name`` is an ``atomic_path`` temporary of (``.stem.XXXX.suffix`` ->
    ``stem.suffix``; mkstemp's random part is lower-case letters, digits and ``_``), else None."""
    m = _TEMP_NAME.fullmatch(name)
    return None if m is None else m["stem"] + m["suffix"]


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file beside it, renamed onto it)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (a temporary file beside it, renamed onto it)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


IMAGE_WRITE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def write_image(path: str | Path, rgb, *, jpeg_quality: int = 95) -> None:
    """Write an RGB uint8 image (H, W, 3) atomically (format from the suffix)."""
    import cv2
    import numpy as np

    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim not in (2, 3):
        raise ValueError(f"write_image wants (H, W[, 3]) uint8, got {rgb.shape} {rgb.dtype}")
    img = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_WRITE_SUFFIXES:
        from .errors import InputError

        raise InputError(path, f"is not an image file name (use one of {', '.join(IMAGE_WRITE_SUFFIXES)})")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if suffix in (".jpg", ".jpeg") else []
    ok, data = cv2.imencode(suffix or ".png", img, params)     # encoded here, written by Python: any path
    if not ok:
        raise OSError(f"{path}: OpenCV could not encode the image")
    write_bytes(path, data.tobytes())


def read_json(path: str | Path, *, what: str = "file", expect: type | None = dict):
    """The JSON in ``path``; InputError naming the file when it is missing, unreadable, not
    valid JSON or (``expect``) not of that type."""
    import json

    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} is missing")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror or e})") from None
    if expect is not None and not isinstance(data, expect):
        raise InputError(path, f"must hold a JSON {'object' if expect is dict else expect.__name__}")
    return data


def read_toml(path: str | Path, *, what: str = "file") -> dict:
    """The TOML document in ``path``; InputError naming the file when it is missing, unreadable or
    not valid TOML (as ``read_json``)."""
    import tomllib

    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{what} is missing")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(path, f"not valid TOML ({e})") from None
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror or e})") from None


def staging_folder(stage: str | Path, mark: str, owner: str) -> Path:
    """A new, empty folder ``stage`` for outputs in progress, holding the file ``mark`` that says
    it is ``owner``'s (e.g. "recon build"): one left by a stopped run (it has the mark) is removed
    first, anything else there is refused, never removed. InputError when the place cannot be
    written."""
    import shutil

    from .errors import InputError

    stage = Path(stage)
    try:
        stage.parent.mkdir(parents=True, exist_ok=True)
        if stage.exists():
            if not (stage / mark).is_file():
                raise InputError(stage, f"is in the way and was not made by {owner}; move it away")
            shutil.rmtree(stage)
        stage.mkdir()
        (stage / mark).write_text(f"outputs of a {owner} in progress\n")
    except OSError as e:
        raise InputError(stage.parent, f"cannot write here ({e.strerror or e})") from None
    return stage
