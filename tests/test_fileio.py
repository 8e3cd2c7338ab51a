"""Reading images: truncated and empty files are refused, naming the file."""
import cv2
import numpy as np
import pytest

from recon.errors import InputError
from recon.images import read_image


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_truncated_and_empty_images_are_refused(tmp_path, ext):
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), (0, 0), 2)
    path = tmp_path / f"000000{ext}"
    assert cv2.imwrite(str(path), img)
    good = read_image(path)
    assert np.array_equal(good, cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])           # half a file: decodes, with a warning, into grey
    with pytest.raises(InputError, match="truncated") as e:
        read_image(path)
    assert str(path) in str(e.value)
    path.write_bytes(b"")
    with pytest.raises(InputError, match="cannot be decoded"):
        read_image(path)
    with pytest.raises(InputError, match="missing"):
        read_image(tmp_path / "nope.jpg")


def test_a_small_truncated_jpeg_is_truncated():
    from recon.images import truncated_image

    assert truncated_image(b"\xff\xd8" + b"x" * 500)
    assert not truncated_image(b"\xff\xd8" + b"x" * 500 + b"\xff\xd9")
    assert truncated_image(b"\x89PNG\r\n\x1a\n" + b"x" * 30)


def test_a_full_disk_while_writing_names_the_file_and_leaves_nothing(tmp_path):
    """An OSError with no file name (ENOSPC) inside an atomic write becomes an error naming the
    file being written; the temporary file is removed and an older file there is kept."""
    import errno

    from recon.fileio import atomic_path

    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(InputError, match="out.txt: cannot be written .No space left on device"):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    with pytest.raises(FileNotFoundError):          # an error about another file passes through as it was
        with atomic_path(tmp_path / "b.txt"):
            open(tmp_path / "missing" / "x")


def test_a_pipe_or_device_is_not_replaced_by_an_output(tmp_path):
    """Writing onto a FIFO (or a device such as /dev/full, as root) would rename a regular file
    over it: refused, naming it, and the pipe is still a pipe."""
    import os
    import stat

    from recon.errors import InputError
    from recon.fileio import write_text

    fifo = tmp_path / "pipe.ply"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="device or a pipe"):
        write_text(fifo, "ply")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
