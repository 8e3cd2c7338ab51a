"""Reading images and videos, checked: a file that is missing, unreadable, truncated or not an image
is an InputError naming it; videos through OpenCV (any container it reads)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np


def read_image(path: str | Path):
    """Read an image file as RGB uint8 (H, W, 3); InputError if missing, unreadable, or a JPEG or
    PNG whose end is missing (a truncated file decodes with a warning into a half-grey picture,
    which must not be tracked as if it were a frame)."""
    import cv2

    from .errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "image file is missing")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror or e})") from None
    if truncated_image(data):
        raise InputError(path, TRUNCATED)
    # as stored: an EXIF orientation tag is not applied (the calibration is of the sensor's pixels)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) if data else None
    if img is None:
        raise InputError(path, "image cannot be decoded (corrupt or not an image)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def image_file_problem(path: str | Path, size: tuple[int, int] | None = None) -> str | None:
    """What is wrong with an image file, from its first 4 KiB (64 KiB for a JPEG with a long header) and last 1 KiB only (cheap enough for
    every frame of a sequence): missing, empty, a truncated JPEG/PNG, or (given ``size``, (width,
    height)) a PNG or JPEG whose header gives another size; None when it looks whole."""
    path = Path(path)
    try:
        n = path.stat().st_size
        if n == 0:
            return "image file is empty"
        with open(path, "rb") as f:
            head = f.read(4096)
            if head[:2] == b"\xff\xd8" and header_size(head) is None:
                head += f.read(65536 - len(head))     # an EXIF block before the start of frame
            f.seek(max(n - 1024, 0))
            tail = f.read()
    except FileNotFoundError:
        return "image file is missing"
    except OSError as e:
        return f"cannot be read ({e.strerror or e})"
    if _end_marker_missing(head, tail):
        return TRUNCATED
    got = header_size(head)
    if size is not None and got is not None and tuple(got) != tuple(size):
        return f"image is {got[0]}x{got[1]} but its camera's calibration says {size[0]}x{size[1]}"
    return None


def header_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from the first bytes of a PNG or a JPEG (see ``image_header``); None for other
    formats or when it is not found."""
    h = image_header(head)
    return None if h is None else h[:2]


def image_header(head: bytes) -> tuple[int, int, bool] | None:
    """(width, height, greyscale) from the first bytes of a PNG (its IHDR: colour types 0 and 4 are
    grey) or a JPEG (its start-of-frame marker, if it lies in ``head``: one component is grey);
    None for other formats or when it is not found."""
    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 26 and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"), head[25] in (0, 4)
    if head[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 10 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker == 0xFF:              # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(head[i + 7:i + 9], "big"), int.from_bytes(head[i + 5:i + 7], "big"), head[i + 9] == 1
        i += 2 + int.from_bytes(head[i + 2:i + 4], "big")
    return None


def is_grey(img: np.ndarray) -> bool:
    """Whether an (H, W, 3) image holds no colour (its three channels equal, as a greyscale file read as RGB)."""
    return bool(np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2]))


def check_same_colour_mode(frame: Path | None, still: Path | None, camera: str, still_file: Path) -> None:
    """InputError naming ``still_file`` when a camera's still (background, T-pose) is stored greyscale
    and its frames in colour, or the other way round: every colour would then differ between the
    two. ``frame`` and ``still`` are image files (their PNG/JPEG headers are read), or None for a
    video (colour); a file whose mode its header does not tell is not judged."""
    from .errors import InputError

    a = False if frame is None else is_greyscale_file(frame)
    b = False if still is None else is_greyscale_file(still)
    if a is not None and b is not None and a != b:
        raise InputError(still_file, f"is {'greyscale' if b else 'in colour'} but camera {camera!r}'s frames are "
                                     f"{'greyscale' if a else 'in colour'}: give the still and the frames in the same "
                                     "colour mode")


def is_greyscale_file(path: str | Path) -> bool | None:
    """Whether a PNG or JPEG file is stored as greyscale, from its header; None when unknown."""
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError:
        return None
    h = image_header(head)
    return None if h is None else h[2]


TRUNCATED = "image file is truncated (its end marker is missing)"


def _end_marker_missing(head: bytes, tail: bytes) -> bool:
    """From a file's first 8 and last 1024 bytes: a JPEG without its end-of-image marker there,
    or a PNG without its IEND chunk in the last 64."""
    if head[:2] == b"\xff\xd8":
        return b"\xff\xd9" not in tail
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return b"IEND" not in tail[-64:]
    return False


def truncated_image(data: bytes) -> bool:
    """A JPEG without its end-of-image marker near the end, or a PNG without its IEND chunk."""
    return _end_marker_missing(data[:8], data[-1024:])


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")


def cv_path(path: str | Path) -> str:
    """``path`` as OpenCV's video I/O takes it; InputError for a path that is not UTF-8 (OpenCV
    crashes on one)."""
    from .errors import InputError

    text = str(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(Path(path), "the path is not valid UTF-8, which OpenCV's video reader cannot open: "
                                     "rename the file or folder") from None
    return text


def media_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image or video file, read from the file; InputError when it cannot be."""
    import cv2

    from .errors import InputError

    path = Path(path)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        cap = cv2.VideoCapture(cv_path(path))
        try:
            ok, frame = cap.read() if cap.isOpened() else (False, None)
        finally:
            cap.release()
        if not ok:
            raise InputError(path, "video cannot be opened or holds no frame")
        return frame.shape[1], frame.shape[0]
    img = read_image(path)
    return img.shape[1], img.shape[0]


def video_frames(path: str | Path) -> Iterator[np.ndarray]:
    """The frames of a video file as RGB uint8 (H, W, 3), in order; InputError when it cannot be opened."""
    import cv2

    from .errors import InputError

    cap = cv2.VideoCapture(cv_path(path))
    if not cap.isOpened():
        cap.release()
        raise InputError(path, "video cannot be opened (a container or codec OpenCV cannot read?)")
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    finally:
        cap.release()
