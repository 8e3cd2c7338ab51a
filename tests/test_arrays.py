"""The one shape check (recon.arrays.checked) that every entry point uses."""
import numpy as np
import pytest

from recon.arrays import checked


def test_exact_named_and_leading_dimensions():
    a = np.zeros((4, 10, 2))
    assert checked("uv", a, ("B", "V", 2)) is a                       # no copy when nothing changes
    assert checked("pts", np.zeros((5, 6, 3)), (..., 3)).shape == (5, 6, 3)
    assert checked("pts", np.zeros(3), (..., 3)).shape == (3,)        # no leading dimension at all
    assert checked("pose", [0.0] * 25, (25,)).dtype == np.float64
    for bad, shape in ((np.zeros((4, 10, 3)), ("B", "V", 2)), (np.zeros((4, 10)), ("B", "V", 2)),
                       (np.zeros((2, 3)), (..., 2)), (np.zeros(()), (..., 3)), (np.zeros((3, 4)), ("N", "N"))):
        with pytest.raises(ValueError, match=r"must be \("):
            checked("x", bad, shape)


def test_sizes_hold_several_arrays_to_the_same_dimensions():
    dims = {}
    checked("uv", np.zeros((4, 10, 2)), ("B", "V", 2), sizes=dims)
    assert dims == {"B": 4, "V": 10}
    assert checked("z", np.zeros((4, 10)), ("B", "V"), sizes=dims).shape == (4, 10)
    with pytest.raises(ValueError, match=r"z must be \(B, V\) with B = 4, V = 10, got \(4, 9\)"):
        checked("z", np.zeros((4, 9)), ("B", "V"), sizes=dims)
    assert dims == {"B": 4, "V": 10}                                   # a refused array adds nothing


def test_dtype_and_contiguity():
    a = np.arange(12, dtype=np.int64).reshape(3, 4)[:, ::2]
    out = checked("a", a, (3, 2), dtype=np.float32, contiguous=True)
    assert out.dtype == np.float32 and out.flags.c_contiguous and np.array_equal(out, a)
    with pytest.raises(TypeError):
        checked("a", a, (3, ...))


def test_entry_points_refuse_wrong_shapes_by_name():
    """A few of the functions that use it: the message names the argument and both shapes."""
    from recon.camera import Camera
    from recon.colour import rgb_to_lab
    from recon.mesh import vertex_normals
    from track.posefile import write_poses

    cam = Camera("c", np.array([[500.0, 0, 160], [0, 500, 120], [0, 0, 1]]), np.eye(3), np.array([0, 0, 2000.0]), 320, 240)
    for call, text in ((lambda: cam.project(np.zeros((5, 2))), "points must be (..., 3), got (5, 2)"),
                       (lambda: cam.undistort_pixels(np.zeros((5, 3))), "pixels must be (..., 2), got (5, 3)"),
                       (lambda: rgb_to_lab(np.zeros((4, 4))), "rgb must be (..., 3), got (4, 4)"),
                       (lambda: vertex_normals(np.zeros((5, 3)), np.zeros((2, 4), int)), "faces must be (F, 3), got (2, 4)"),
                       (lambda: write_poses("/nonexistent/p.csv", [0], np.zeros((1, 24))), "poses must be (F, 25), got (1, 24)")):
        with pytest.raises(ValueError) as e:
            call()
        assert text in str(e.value)
