"""Gradual sampling (eq. 4-5): block counts, decay, floors, schedules, pixel draws."""
import numpy as np
import pytest

from track.sampling import (GradualSampler, SamplingConfig, block_errors, block_grid, centroid_distance, decay,
                            draw, frame_permutation, nep, silhouette_distance)


def test_grid_covers_every_pixel_once():
    g = block_grid(50, 70, 16)
    assert (g.rows, g.cols) == (4, 5)
    assert g.sizes.sum() == 50 * 70 and np.array_equal(np.sort(g.order), np.arange(50 * 70))
    assert g.sizes[0] == 256 and g.sizes[-1] == 2 * 6                   # the corner block is 2 x 6
    for i in (0, 7, 19):
        px = g.order[g.starts[i]:g.starts[i + 1]]
        assert np.all(g.block_of[px] == i)


def test_decay_is_one_inside_sigma_continuous_and_gaussian_beyond():
    s = 20.0
    d = np.array([0.0, 10.0, 19.999, 20.0, 30.0, 40.0])
    k = decay(d, s)
    assert np.allclose(k[:3], 1.0) and k[3] == pytest.approx(1.0)
    assert k[4] == pytest.approx(np.exp(-(900 - 400) / 800)) and k[5] == pytest.approx(np.exp(-(1600 - 400) / 800))
    assert np.all(np.diff(k[3:]) < 0)


def test_nep_equals_eq_4_and_5_for_crafted_errors():
    g = block_grid(32, 64, 16)                                          # 2 x 4 blocks of 256
    err = np.array([4.0, 2.0, 1.0, 0.0, 4.0, 3.0, 2.0, 1.0])
    dist = np.array([0.0, 0.0, 10.0, 40.0, 0.0, 50.0, 0.0, 0.0])
    beta, sigma = 0.5, 20.0
    k = nep(g, err, beta, dist, sigma)
    want = 256 * beta * err / 4.0 * decay(dist, sigma)
    assert np.array_equal(k, np.floor(want + 0.5).astype(int))
    assert k[0] == 128 and k[1] == 64 and k[3] == 0
    # first layer: no errors yet, every block alike
    assert np.array_equal(nep(g, None, 1.0, np.zeros(8), sigma), g.sizes)


def test_floors_keep_the_body_seen():
    g = block_grid(32, 64, 16)
    err = np.r_[1.0, np.full(7, 1e-4)]
    dist = np.zeros(8)
    k = nep(g, err, 0.2, dist, 20.0, min_block=5)
    assert np.all(k >= 5)                                              # every body block sampled
    k2 = nep(g, err, 0.2, np.full(8, 100.0), 20.0, min_view=400)
    assert k2.sum() >= 400 - 8                                         # the view's floor (rounding)


def test_draw_takes_distinct_pixels_of_each_block(rng):
    g = block_grid(40, 48, 16)
    perm = frame_permutation(g, rng)
    assert np.array_equal(np.sort(perm), np.arange(40 * 48))
    counts = rng.integers(0, g.sizes + 1)
    px = draw(g, counts, perm, rng)
    assert len(np.unique(px)) == len(px) == counts.sum()
    assert np.array_equal(np.bincount(g.block_of[px], minlength=g.n_blocks), counts)
    with pytest.raises(ValueError):
        draw(g, g.sizes + 1, perm, rng)


def test_block_errors_are_means_and_carried_forward():
    g = block_grid(32, 32, 16)
    px = np.array([0, 1, 16 * 32 + 20])                                 # two pixels of block 0, one of block 3
    e = block_errors(g, px, np.array([1.0, 3.0, 5.0]), previous=np.array([9.0, 8.0, 7.0, 6.0]))
    assert np.allclose(e, [2.0, 8.0, 7.0, 5.0])                         # blocks 1, 2 keep their errors


def test_distances_from_the_body():
    g = block_grid(64, 64, 16)
    uv = np.array([[5.0, 5.0], [6.0, 7.0]])                             # the body touches block 0 only
    d = silhouette_distance(g, uv)
    assert d[0] == 0 and d[1] == pytest.approx(16) and d[5] == pytest.approx(16 * np.sqrt(2), rel=1e-3)
    assert np.all(np.isinf(silhouette_distance(g, np.array([[-5.0, 3.0]]))))
    dc, r = centroid_distance(g, np.array([[0.0, 0.0], [20.0, 0.0]]))
    assert dc[0] == pytest.approx(np.hypot(8 - 10, 8)) and r > 9


def test_schedules_fall_over_the_layers():
    cfg = SamplingConfig(beta_first=1.0, beta_last=0.2, blur_first=2.0, blur_last=0.0)
    sched = [cfg.schedule(m, 5) for m in range(5)]
    assert sched[0] == (1.0, 2.0) and sched[-1] == pytest.approx((0.2, 0.0))
    assert all(a[0] > b[0] and a[1] > b[1] for a, b in zip(sched, sched[1:]))


def test_sampler_concentrates_on_large_errors(rng):
    s = GradualSampler(SamplingConfig(block=16, min_block=0, min_view=0, sigma_px=100.0), 64, 64, 1)
    s.start_frame(rng)
    body = [np.array([[8.0, 8.0], [56.0, 56.0]])]
    px = s.pixels(1.0, body, rng)
    assert len(px[0]) == 64 * 64                                       # the first layer: every pixel
    err = np.where(s.grid.block_of[px[0]] == 5, 10.0, 1.0)              # block 5 misaligned
    s.update(px, [err])
    px2 = s.pixels(0.5, body, rng)[0]
    counts = np.bincount(s.grid.block_of[px2], minlength=16)
    assert counts[5] == 128 and np.all(np.delete(counts, 5) == 13)      # 256 * 0.5 * (10 / 10) and * (1 / 10)
