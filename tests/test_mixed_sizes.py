"""Cameras of different image sizes in one run (``track.padding``): each view padded at the right
and bottom to the largest size, its padding never sampled, scored or counted.

The mixed sequence is the suite's synthetic one with camera 1's frames, background and T-pose
downscaled by 2 (``cv2.INTER_AREA``) and its intrinsics scaled to match; the other three cameras
are as they were.
"""
import hashlib
import json
import shutil

import cv2
import numpy as np
import pytest

from conftest import ROOT
from recon.skeleton import DOF_INDEX
from track.apf import APFConfig, Tracker, body_points
from track.likelihood import make_likelihood
from track.sequence import open_sequence

EQUAL_SIZE_BASELINE = ROOT / "tests" / "baselines" / "equal_size_energies.json"


def halve_camera(root, dst, cam: int = 0):
    """A copy of the sequence ``root`` in ``dst`` whose camera ``cam`` has images of half the size
    (frames, background, T-pose and true masks) and intrinsics scaled to match."""
    from recon.calibration import write_easymocap

    shutil.copytree(root, dst)
    seq = open_sequence(root)
    name, small = seq.camera_names[cam], seq.cameras[cam].scaled(0.5)
    stills = [dst / d / f"{name}.png" for d in ("background", "tpose", "gt/tpose_masks")]
    frames = sorted((dst / "images" / name).iterdir()) + sorted((dst / "gt" / "masks" / name).glob("*.png"))
    for f in frames + [s for s in stills if s.is_file()]:
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        how = cv2.INTER_NEAREST if "masks" in f.parts or "tpose_masks" in f.parts else cv2.INTER_AREA
        cv2.imwrite(str(f), cv2.resize(img, (small.width, small.height), interpolation=how),
                    [cv2.IMWRITE_JPEG_QUALITY, 95] if f.suffix == ".jpg" else [])
    write_easymocap([small if i == cam else c for i, c in enumerate(seq.cameras)], dst)
    return dst


@pytest.fixture(scope="module")
def mixed_seq(synth_seq, tmp_path_factory):
    return halve_camera(synth_seq[0], tmp_path_factory.mktemp("mixed") / "seq")


def _true_pose(seq, template, frame=0):
    from track.motion import fit_poses

    return fit_poses(template.skeleton, seq.gt_joints[frame:frame + 1])[0][0]


def _tracker(seq, template, name="mi", cams=None, **cfg):
    cams = range(len(seq.cameras)) if cams is None else cams
    return Tracker(template, [seq.cameras[i] for i in cams], [seq.background(i) for i in cams], make_likelihood(name),
                   APFConfig(particles=8, layers=3, **cfg))


def _poses(pose):
    P = np.repeat(pose[None], 4, 0)
    P[1, DOF_INDEX["root_tx"]] += 50.0
    P[2, DOF_INDEX["root_ty"]] += 50.0
    P[3, DOF_INDEX["r_elbow"]] += 0.8
    return P


def test_the_sequence_copy_has_a_camera_at_half_size(synth_seq, mixed_seq):
    seq, orig = open_sequence(mixed_seq), open_sequence(synth_seq[0])
    assert [(c.width, c.height) for c in seq.cameras] == [(328, 245)] + [(656, 490)] * 3
    assert seq.image(0, 0).shape == (245, 328, 3) and seq.background(0).shape == (245, 328, 3)
    assert np.allclose(seq.cameras[0].K[:2, :2], orig.cameras[0].K[:2, :2] / 2)     # same camera, half the pixels
    assert np.allclose(seq.cameras[0].centre, orig.cameras[0].centre)


def _across_the_right_edge(energy, pose):
    """``pose`` moved sideways (along view 0's x axis) until its pelvis projects at view 0's right edge."""
    cam = energy.cameras[0]
    u, z = cam.project(pose[None, :3], return_depth=True)
    out = pose.copy()
    out[[DOF_INDEX["root_tx"], DOF_INDEX["root_ty"], DOF_INDEX["root_tz"]]] += cam.R[0] * (cam.width - u[0, 0]) * z[0] / cam.K[0, 0]
    return out


@pytest.mark.parametrize("name, cfg", [("mi", {}), ("silhouette", {}), ("mi", {"colour_space": "lab"}),
                                       ("mi", {"resolution": "blur"})])
def test_a_padded_view_scores_as_its_camera_alone(mixed_seq, built, name, cfg):
    """The half-size view (164 x 122 at the working scale 0.5, padded to the others' 328 x 245)
    scores exactly as a tracker of that camera alone (no padding): the full-image energy and, on
    pixel sets that include padded pixels, the sampled energy at every level, its pixel errors
    (zero at the padded ones) and the silhouette IoU; in RGB and Lab, and on the blurred
    whole-image path. Vertex colours: the texture's mip level is chosen for all the cameras
    together, so a camera alone may paint another."""
    from track.run import silhouette_quality
    from track.views import covered_views

    seq = open_sequence(mixed_seq)
    template, _ = built
    mixed = _tracker(seq, template, name, appearance="vertex", **cfg)
    alone = _tracker(seq, template, name, cams=[0], appearance="vertex", **cfg)
    C, H, W = mixed.energy.shape
    h, w = alone.energy.shape[1:]
    assert (C, H, W, h, w) == (4, 245, 328, 122, 164)
    assert mixed.energy.view_sizes.tolist() == [[122, 164]] + [[245, 328]] * 3 and alone.energy.view_sizes is None
    images = [seq.image(i, 1) for i in range(4)]
    P = _poses(_true_pose(seq, template, 1))
    P = np.r_[P, _across_the_right_edge(mixed.energy, P[0])[None]]      # and a body half out of view 0's own image
    uv = mixed.energy.project(P[-1])[0, 0]
    assert 0.2 < (uv[:, 0] >= w).mean() < 0.8 and (uv[:, 0] < W).all()  # drawn into the padding of the stack
    a, b = mixed.energy.full(P, mixed.energy.level(images)), alone.energy.full(P, alone.energy.level(images[:1]))
    assert np.array_equal(a.per_view[:, 0], b.per_view[:, 0]), (a.per_view[:, 0], b.per_view[:, 0])
    mine, its = covered_views(mixed.energy.views, P[-1:])[0], covered_views(alone.energy.views, P[-1:])[0]
    y, x = np.divmod(mine.pixel, W)                                      # what the body covers: view 0's own pixels
    assert len(its.pixel) > 100 and np.array_equal(y * w + x, its.pixel) and np.array_equal(mine.colour, its.colour)
    rng = np.random.default_rng(0)
    px = np.sort(rng.choice(H * W, 30_000, replace=False))           # three quarters of them in view 0's padding
    yy, xx = np.divmod(px, W)
    own = (yy < h) & (xx < w)
    assert 0.6 < (~own).mean() < 0.8
    levels = [(1.0, 2.0), (1.0, 0.5)] if cfg.get("resolution") == "blur" else [(1.0, 0.0), (1.5, 0.0), (2.0, 0.0)]
    for factor, blur in levels:          # coarser levels (the sampled path), or blurred whole images
        a = mixed.energy(P, mixed.energy.level(images, factor=factor, blur=blur), [px] + [px[:5000]] * 3)
        b = alone.energy(P, alone.energy.level(images[:1], factor=factor, blur=blur), [yy[own] * w + xx[own]])
        assert np.array_equal(a.per_view[:, 0], b.per_view[:, 0]), (factor, a.per_view[:, 0], b.per_view[:, 0])
        assert np.array_equal(a.pixel_errors[0][own], b.pixel_errors[0]) and not a.pixel_errors[0][~own].any()
        assert b.pixel_errors[0].mean() > 1.0                            # real errors, compared
    assert silhouette_quality(mixed, images, P[0])[0] == silhouette_quality(alone, images[:1], P[0])[0]


def test_the_full_image_energy_is_lowest_at_the_truth_with_a_camera_at_half_size(synth_seq, mixed_seq, built):
    template, _ = built
    rises = {}
    for name, root in (("one", synth_seq[0]), ("mixed", mixed_seq)):
        seq = open_sequence(root)
        tr = _tracker(seq, template)
        P = _poses(_true_pose(seq, template))
        r = tr.energy.full(P, tr.energy.level([seq.image(i, 0) for i in range(4)]))
        assert np.all(r.energies[1:] > r.energies[0]), (name, r.energies)   # 50 mm off either way, or an elbow: higher
        assert np.all(r.per_view[1:, 0] > r.per_view[0, 0]), r.per_view[:, 0]   # the (half-size) view 0 alone too
        rises[name] = r.energies[1:] - r.energies[0]
    # measured (root 50 mm along x, along y, the right elbow 0.8 rad): the energy rises by 0.0560,
    # 0.0550, 0.0027 at one size and 0.0550, 0.0544, 0.0024 with camera 1 at half size (view 0's
    # own by 0.068, 0.059, 0.0072 and 0.064, 0.056, 0.0063)
    assert np.all(rises["one"] > 0.001) and np.allclose(rises["mixed"], rises["one"], rtol=0.25), rises


def test_no_padded_pixel_is_sampled_or_scored_in_a_tracked_frame(mixed_seq, built):
    """Every pixel set the energy scores in a frame (gradual sampling's layers, the refinement's
    region, the limb refinement's) is each view's own: the padded ones are never drawn, and those
    of the refinement's region (made on the padded grid) are dropped before scoring."""
    seq = open_sequence(mixed_seq)
    template, _ = built
    tr = _tracker(seq, template, refine_iterations=2, refine_limbs=1)
    H, W = tr.energy.shape[1:]
    drawn, scored = [], []
    sampler_pixels, groups = tr.sampler.pixels, tr.energy.levels.pixel_groups
    tr.sampler.pixels = lambda *a: drawn.append(sampler_pixels(*a)) or drawn[-1]
    tr.energy.levels.pixel_groups = lambda f, px: scored.append(px) or groups(f, px)
    tr.track_frame([seq.image(i, 1) for i in range(4)], _true_pose(seq, template), np.random.default_rng(2))
    assert len(drawn) == 3 and len(scored) > 3 + 2
    for sets in drawn + scored:
        for px, (h, w) in zip(sets, tr.energy.view_sizes, strict=True):
            y, x = np.divmod(np.asarray(px), W)
            assert len(px) and y.max() < h and x.max() < w
    assert min(len(s[0]) for s in drawn) >= tr.config.min_view_pixels          # view 0 sampled, with its floor


def test_gradual_sampling_of_a_padded_view_reaches_its_edge_and_no_further(mixed_seq, built):
    """A body at the bottom-right corner of the half-size view: its blocks up to the corner are
    sampled, none beyond (the padded 122 x 164 of the 245 x 328 stack)."""
    seq = open_sequence(mixed_seq)
    template, _ = built
    tr = _tracker(seq, template)
    (h, w), (H, W) = tr.energy.view_sizes[0], tr.energy.shape[1:]
    rng = np.random.default_rng(0)
    corner = np.c_[rng.uniform(w - 30, w - 1, 500), rng.uniform(h - 30, h - 1, 500)]
    uv = [corner] + body_points(tr.energy, _true_pose(seq, template)[None], rng)[1:]
    tr.sampler.start_frame(rng)
    for beta in (1.0, 0.6, 0.2):
        px = tr.sampler.pixels(beta, uv, rng)
        y, x = np.divmod(px[0], W)
        assert y.max() == h - 1 and x.max() == w - 1                    # the last own row and column
        near = (y >= h - 30) & (x >= w - 30)
        assert near.sum() >= 0.5 * beta * 30 * 30                       # the body's corner blocks, densely
        tr.sampler.update(px, [np.ones(len(p)) for p in px])


def _mean_error(out):
    from track.records import load_frames

    return float(np.mean([r["diagnostics"]["mean_mm"]["estimate"] for r in load_frames(out)]))


def test_a_short_run_with_a_camera_at_half_size_tracks_as_the_same_run_at_one_size(synth_seq, mixed_seq, built,
                                                                                 tmp_path):
    """``track run`` (24 particles x 4 layers, 4 refinement iterations, no polish, 2 frames) on the
    mixed sequence and on the original. Measured over seeds 0-7 (mean joint error of the 2 frames):
    one size 12.6 9.8 6.4 9.8 10.3 8.4 8.4 7.9 mm, camera 1 at half size 10.3 8.2 9.1 15.7 7.3 8.0
    7.3 8.1 mm: the difference -3.0 to +5.9 mm (mean +0.04), so the mixed run must be within 8 mm
    of the one-size run, and under 20 mm. Then ``track overlay`` draws it."""
    from track.evaluate import overlays
    from track.run import run

    template, tpath = built
    cfg = APFConfig(particles=24, layers=4, refine_iterations=4, polish_iterations=0)
    for name, root in (("one", synth_seq[0]), ("mixed", mixed_seq)):
        run(open_sequence(root), template, tmp_path / name, config=cfg, frames=range(2), progress=False,
            template_path=str(tpath))
    one, mixed = _mean_error(tmp_path / "one"), _mean_error(tmp_path / "mixed")
    assert mixed < one + 8.0 and mixed < 20.0, (one, mixed)
    rec = json.loads((tmp_path / "mixed" / "frames" / "000001.json").read_text())
    assert len(rec["silhouette_iou"]) == 4 and min(rec["silhouette_iou"]) > 0.8, rec["silhouette_iou"]
    res = overlays(tmp_path / "mixed", open_sequence(mixed_seq), template=template, frames=[1])
    pic = cv2.imread(res["pictures"][0])
    assert pic.shape == (2 * 490, 2 * 656, 3) and pic[:245, :328].any()          # camera 1's tile, in its cell
    assert not pic[245:490, :656].any() and not pic[:245, 328:656].any()


def equal_size_figures(template, seq) -> dict:
    """Energies of four poses on frame 1 of a sequence of cameras of one size by the tracker's
    paths (full image; gradual sampling's three layers at levels 2, 1.5 and 1; RGB, Lab and the
    blurred whole-image path), as exact hex floats, with digests of the pixel sets drawn and the
    pixel errors: the figures ``tests/baselines/equal_size_energies.json`` holds as the code
    before ``track.padding`` (commit 6559f43) made them."""
    def digest(arrays):
        return hashlib.sha1(b"".join(np.ascontiguousarray(a, np.float64).tobytes() for a in arrays)).hexdigest()

    P = _poses(_true_pose(seq, template, 1))
    images = np.stack([seq.image(i, 1) for i in range(len(seq.cameras))])
    bgs = np.stack([seq.background(i) for i in range(len(seq.cameras))])
    out = {}
    for name, cfg in (("mi", {}), ("mi", {"colour_space": "lab"}), ("mi", {"resolution": "blur"}), ("silhouette", {})):
        tr = Tracker(template, seq.cameras, bgs, make_likelihood(name), APFConfig(particles=8, layers=3, **cfg))
        key = f"{name} {json.dumps(cfg)}"
        out[key + " full"] = [float(v).hex() for v in tr.energy.full(P, tr.energy.level(images)).per_view.ravel()]
        rng = np.random.default_rng(3)
        tr.sampler.start_frame(rng)
        for m in range(3):
            beta, blur = tr.config.schedule(m)
            factor, b = tr.config.level_of(blur)
            px = tr.sampler.pixels(beta, body_points(tr.energy, P, rng), rng)
            r = tr.energy(P, tr.energy.level(images, factor=factor, blur=b), px)
            tr.sampler.update(px, r.pixel_errors)
            out[f"{key} layer {m}"] = [float(v).hex() for v in r.per_view.ravel()] + [digest(px), digest(r.pixel_errors)]
    return out


def test_cameras_of_one_size_give_the_energies_of_before_padding_bit_for_bit(synth_seq, template):
    """Cameras of one size take the path they took before ``track.padding``: the same pixels
    drawn and the same energies and pixel errors, bit for bit, as the code before it (the
    baseline; to remake it, run ``equal_size_figures`` with that commit's ``track`` on the
    suite's synthetic sequence and the default template)."""
    seq = open_sequence(synth_seq[0])
    got = equal_size_figures(template, seq)
    want = json.loads(EQUAL_SIZE_BASELINE.read_text())["figures"]
    assert set(got) == set(want)
    assert {k: v for k, v in got.items() if v != want[k]} == {}


@pytest.mark.parametrize("name", ["mi", "silhouette"])
def test_a_limb_moved_across_a_padded_view_s_edge_scores_as_drawing_everything(mixed_seq, built, name):
    """The moved-faces path (``track.moved``) on the padded stack: the body half out of view 0's own
    image, its right arm swung through the padding, scores as with every face drawn (the padding
    left out of the changes, or of the rebuilt covered lists)."""
    seq = open_sequence(mixed_seq)
    template, _ = built
    tr = _tracker(seq, template, name, appearance="vertex")
    images = [seq.image(i, 1) for i in range(4)]
    level = tr.energy.level(images)
    edge = _across_the_right_edge(tr.energy, _true_pose(seq, template, 1))
    P = np.repeat(edge[None], 8, 0)
    P[:, DOF_INDEX["r_shoulder_rz"]] += np.linspace(-1.0, 1.0, 8)
    P[:, DOF_INDEX["r_elbow"]] += np.linspace(0.0, 0.9, 8)
    tr.energy.moved = False
    ref = tr.energy.full(P, level)
    tr.energy.moved = True
    got = tr.energy.full(P, level)
    assert np.allclose(got.per_view, ref.per_view, rtol=1e-12, atol=0) and ref.per_view.std(0).max() > 1e-4
    if name == "mi":                                  # the padded view's own energy moves with the arm
        assert ref.per_view[:, 0].std() > 1e-5
    else:                                             # the same covered lists: the same numbers
        assert np.array_equal(got.per_view, ref.per_view)
