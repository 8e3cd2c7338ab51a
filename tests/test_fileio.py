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


def test_an_exif_orientation_tag_is_not_applied(tmp_path):
    """A JPEG whose EXIF says "rotate 180" is read as its pixels are stored: the calibration is of
    the sensor, so turning the picture would put every silhouette where no camera saw it."""
    from PIL import Image

    from recon.images import read_image

    img = np.zeros((40, 60, 3), np.uint8)
    img[:10, :20] = (250, 20, 20)                          # a red corner, top left
    exif = Image.Exif()
    exif[0x0112] = 3
    Image.fromarray(img).save(tmp_path / "r.jpg", "JPEG", exif=exif, quality=95)
    got = read_image(tmp_path / "r.jpg")
    assert got.shape == (40, 60, 3) and got[:10, :20, 0].mean() > 200 and got[-10:, -20:, 0].mean() < 50


def test_a_spreadsheets_pose_table_with_a_byte_order_mark_reads(tmp_path):
    from recon.skeleton import DOF_NAMES
    from track import posefile

    posefile.write_poses(tmp_path / "p.csv", [0, 1], np.zeros((2, len(DOF_NAMES))))
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + (tmp_path / "p.csv").read_bytes())
    frames, poses = posefile.read_poses(tmp_path / "bom.csv")
    assert list(frames) == [0, 1] and poses.shape == (2, len(DOF_NAMES))


def test_image_folders_are_ordered_by_frame_number_not_by_name(tmp_path):
    from track.media import find_media

    d = tmp_path / "images" / "c1"
    d.mkdir(parents=True)
    for k in range(1, 12):
        (d / f"frame{k}.jpg").write_bytes(b"")
    m = find_media(tmp_path, "c1")
    assert [p.name for p in m.paths] == [f"frame{k}.jpg" for k in range(1, 12)]
