from dataclasses import replace

import cv2
import numpy as np
import pytest

from recon.camera import Camera, look_at, ring


@pytest.fixture
def cam():
    c = look_at("c", (3000, -2500, 1800), (0, 0, 1000), width=656, height=490, fov_deg=50)
    return replace(c, dist=np.array([-0.21, 0.08, 0.0012, -0.0007, -0.01]))


def test_projection_matches_opencv(cam, rng):
    X = rng.normal(0, 400, (200, 3)) + [0, 0, 1000]
    rvec = cv2.Rodrigues(cam.R)[0]
    ref = cv2.projectPoints(X, rvec, cam.t, cam.K, cam.dist)[0][:, 0]
    uv = cam.project(X)
    assert np.abs(uv - ref).max() < 1e-9
    # batched shapes
    assert cam.project(X.reshape(10, 20, 3)).shape == (10, 20, 2)


def test_backprojected_rays_pass_through_points(cam, rng):
    X = rng.normal(0, 400, (100, 3)) + [0, 0, 1000]
    o, d = cam.backproject(cam.project(X))
    # distance from each point to its ray
    v = X - o
    dist = np.linalg.norm(v - (v * d).sum(1, keepdims=True) * d, axis=1)
    assert dist.max() < 1e-4  # mm
    assert np.allclose(np.linalg.norm(d, axis=1), 1)


def test_points_behind_are_nan(cam):
    behind = cam.centre + (cam.centre - np.array([0, 0, 1000.0]))
    assert np.isnan(cam.project(behind)).all()


def test_scaled_camera_matches_resized_image(cam):
    c0 = replace(cam, dist=np.zeros(5))
    half = c0.scaled(0.5)
    X = np.array([[100.0, 200.0, 900.0]])
    u0 = c0.project(X)[0]
    u1 = half.project(X)[0]
    assert np.allclose((u0 + 0.5) * 0.5 - 0.5, u1)
    assert (half.width, half.height) == (328, 245)


def test_ring_looks_at_the_centre():
    cams = ring(4)
    for c in cams:
        uv = c.project(np.array([0, 0, 800.0]))
        assert np.allclose(uv, [(c.width - 1) / 2, (c.height - 1) / 2])
        assert np.linalg.norm(c.centre[:2]) == pytest.approx(4000)
        assert c.centre[2] == pytest.approx(2000)
        assert c.fov_deg()[0] == pytest.approx(50)


def test_invalid_rotation_is_refused():
    with pytest.raises(ValueError, match="not a rotation"):
        Camera("bad", np.eye(3), np.diag([1, 1, -1.0]), np.zeros(3), 10, 10)
    with pytest.raises(ValueError, match="not a rotation"):
        Camera("bad", np.eye(3), np.eye(3) * 1.1, np.zeros(3), 10, 10)


def test_project_all_matches_each_camera(cam, rng):
    """The batched kernel gives every camera's own projection, distortion and NaN-behind included."""
    from recon.camera import project_all

    cams = [cam, replace(cam, dist=np.array([0.12, -0.03, 0.002, -0.001, 0.01])), ring(4)[2]]
    X = rng.normal(0, 1500, (3, 40, 3)) + [0, 0, 1000]
    uv, z = project_all(cams, X)
    assert uv.shape == (3, 3, 40, 2) and z.shape == (3, 3, 40)
    for c, k in enumerate(cams):
        u2, z2 = k.project(X, return_depth=True)
        assert np.array_equal(np.isnan(uv[:, c]), np.isnan(u2))
        assert np.allclose(np.nan_to_num(uv[:, c]), np.nan_to_num(u2), atol=1e-9)
        assert np.allclose(z[:, c], z2)
    assert np.isnan(uv).any()                                  # some points fall behind a camera
