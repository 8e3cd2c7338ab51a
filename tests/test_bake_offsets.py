"""Texels take their colour where the views agree: recon.bake_offsets on a striped floor seen by two
views, with the template a few millimetres above the true floor."""
import numpy as np
import pytest

from recon.bake_offsets import colour_spread, texel_offsets
from recon.camera import look_at
from recon.raster import rasterize
from recon.texture import bake_texture, make_atlas, sample_texture, surface_samples

from test_texture import _plane   # a square facing +z

PERIOD = 40.0      # mm, the stripes' period along x
LIFT = 6.0         # mm, how far the template lies above the true floor


def _stripes(x):
    """RGB (..., 3) of the true floor at x (mm): a sinusoid between a red and a blue."""
    s = 0.5 + 0.5 * np.sin(2 * np.pi * np.asarray(x) / PERIOD)
    return np.stack([40 + 180 * s, 60 + 0 * s, 220 - 180 * s], axis=-1)


def _views(uniform=False):
    """Two views 35 degrees either side of the vertical in the x-z plane, and what each sees of the
    true floor z = 0 (each pixel's ray met with the floor)."""
    cams, images = [], []
    for i, a in enumerate(np.radians([-35.0, 35.0])):
        cam = look_at(f"c{i}", (3000 * np.sin(a), 0.0, 3000 * np.cos(a)), (0, 0, 0), width=320, height=240,
                      fov_deg=20, up=(0, 1, 0))
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        o, d = cam.backproject(np.stack([u, v], axis=-1).astype(np.float64))
        hit = o + (-o[..., 2:3] / d[..., 2:3]) * d
        img = np.full(hit.shape, 128.0) if uniform else _stripes(hit[..., 0])
        cams.append(cam)
        images.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return cams, images


@pytest.fixture(scope="module")
def floor():
    V, F = _plane(LIFT, n=24, size=480.0)
    uvs, uv_faces = make_atlas(V, F, size=256)
    return V, F, uvs, uv_faces


def _error(V, F, tex):
    """Mean RGB distance, at surface points away from the rim, between the texture and the true
    floor straight below."""
    pts, col = surface_samples(V, F, tex, n=4000, seed=0)
    inner = (np.abs(pts[:, 0]) < 180) & (np.abs(pts[:, 1]) < 180)
    return float(np.linalg.norm(col[inner] - _stripes(pts[inner, 0]), axis=1).mean())


def test_offsets_find_the_true_surface_and_sharpen_the_texture(floor):
    V, F, uvs, uv_faces = floor
    cams, images = _views()
    flat, fig0 = bake_texture(V, F, uvs, uv_faces, cams, images, size=256, min_cos=0.5)
    moved, fig = bake_texture(V, F, uvs, uv_faces, cams, images, size=256, min_cos=0.5, offset_mm=12.0,
                              offset_smooth_mm=60.0)
    # at the template, the two views see the stripes about 8 mm apart (a fifth of a period): their
    # mean is washed out; 6 mm down, they agree
    assert fig["offset_mean_abs_mm"] == pytest.approx(LIFT, abs=1.0) and fig["offset_range_mm"] == 12.0
    assert fig["spread_after"] < 0.2 * fig["spread_before"]
    e0, e1 = _error(V, F, flat), _error(V, F, moved)
    assert e0 > 15 and e1 < 0.25 * e0, (e0, e1)                # measured 19.6 and 3.4
    assert "offset_mean_abs_mm" not in fig0                    # offset 0: the bake of before


def test_the_offsets_point_down_to_the_true_floor(floor):
    from recon.bake import view_weights
    from recon.bake_offsets import photo_offsets
    from recon.mesh import vertex_normals
    from recon.texture import texel_points, uv_raster

    V, F, uvs, uv_faces = floor
    cams, images = _views()
    face, bary = uv_raster(uvs, uv_faces, 256, 256)
    P, N, idx = texel_points(V, F, face, bary, vertex_normals(V, F))
    W = view_weights(P, N, cams, None, [rasterize(c, V, F) for c in cams], min_cos=0.5)
    inner = (np.abs(P[:, 0]) < 150) & (np.abs(P[:, 1]) < 150)
    off, _ = photo_offsets(V, F, P, N, face.ravel()[idx], bary.reshape(-1, 3)[idx], W, cams, images, max_mm=12.0,
                           smooth_mm=60.0)
    assert np.median(off[inner]) == pytest.approx(-LIFT, abs=1.0)
    # a sweep shorter than one step is no sweep
    none, fig = photo_offsets(V, F, P, N, face.ravel()[idx], bary.reshape(-1, 3)[idx], W, cams, images, max_mm=0.6)
    assert not none.any() and fig["offset_range_mm"] == 0.0


def test_uniform_colour_and_single_views_keep_offset_zero(floor):
    V, F, uvs, uv_faces = floor
    cams, images = _views(uniform=True)
    _, fig = bake_texture(V, F, uvs, uv_faces, cams, images, size=256, min_cos=0.5, offset_mm=12.0)
    assert fig["offset_mean_abs_mm"] == 0.0                    # nothing to agree on: the tie goes to 0
    # one view only: no texel is compared, so none moves, however striped the view
    cams, images = _views()
    _, fig1 = bake_texture(V, F, uvs, uv_faces, cams[:1], images[:1], size=256, min_cos=0.5, offset_mm=12.0)
    assert fig1["offset_mean_abs_mm"] == 0.0


def test_colour_spread_is_the_weighted_variance_of_the_views():
    cams, images = _views()
    pts = np.array([[0.0, 0.0, 0.0], [13.0, 5.0, 0.0]])
    nrm = np.tile([0.0, 0.0, 1.0], (2, 1))
    W = np.array([[1.0, 1.0], [0.25, 0.0]])
    d = np.array([-4.0, 0.0, 4.0])
    gains = np.array([[1.0, 1.0, 1.0], [1.2, 0.9, 1.1]])
    got = colour_spread(pts, nrm, W, cams, images, d, gains=gains)
    for j, off in enumerate(d):
        q = pts + off * nrm
        c = np.stack([sample_texture(images[k], np.c_[(cams[k].project(q)[:, 0] + 0.5) / 320,
                                                       (cams[k].project(q)[:, 1] + 0.5) / 240]) / gains[k]
                      for k in range(2)])
        mean = (W[..., None] * c).sum(0) / W.sum(0)[:, None]
        want = (W * ((c - mean) ** 2).sum(-1)).sum(0) / W.sum(0)
        assert got[j] == pytest.approx(want, rel=1e-4, abs=1e-3)
    plain = colour_spread(pts, nrm, W, cams, images, d)
    assert plain[1, 0] < 5.0 < plain[0, 0]                   # on the true floor the views agree
    assert np.all(got[:, 1] == 0.0)                          # one view: no spread


def test_texel_offsets_smooth_votes_and_tie_break():
    """Crafted votes on a strip of faces: the minimum moves with the votes, and the smoothing
    carries a vote to texels whose own spread is flat."""
    V, F = _plane(0.0, n=8, size=160.0)
    d = np.array([-2.0, 0.0, 2.0])
    n = len(F)
    tf = np.arange(n)
    tb = np.full((n, 3), 1 / 3)
    spread = np.zeros((3, n))
    spread[0], spread[1] = 1.0, 0.5                           # every texel: +2 the best, -2 the worst
    assert np.all(texel_offsets(V, F, tf, tb, spread, np.ones(n, bool), d, smooth_mm=0) == 2.0)
    flat = np.zeros((3, n))
    assert np.all(texel_offsets(V, F, tf, tb, flat, np.ones(n, bool), d, smooth_mm=0) == 0.0)
    # votes only from the first faces, the rest uncompared: smoothing spreads them to neighbours
    compared = np.zeros(n, bool)
    compared[:16] = True
    near = texel_offsets(V, F, tf, tb, spread, compared, d, smooth_mm=20.0)       # one ring of 20 mm edges
    alone = texel_offsets(V, F, tf, tb, spread, compared, d, smooth_mm=0.0)
    assert np.all(near[:16] == 2.0) and np.all(alone[:16] == 2.0)
    # unsmoothed, only faces sharing a vertex with a voting face hear the vote; a ring further out, more
    assert 16 < np.count_nonzero(alone == 2.0) < np.count_nonzero(near == 2.0) < n
