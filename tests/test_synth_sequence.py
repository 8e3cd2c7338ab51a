import json
import os
import shutil

import cv2
import numpy as np
import pytest

from recon.errors import InputError
from recon.template import load
from track.sequence import open_sequence
from recon.fileio import folder_lock
from recon.images import read_image
from track.cli import main as track_main
from track.synth import SynthConfig, synthesize


def test_sequence_reads_back_with_aligned_ground_truth(synth_seq):
    root, cfg = synth_seq
    seq = open_sequence(root)
    assert seq.n_frames == cfg.frames and len(seq.cameras) == cfg.cameras
    assert seq.gt_joints.shape == (cfg.frames, 15, 3) and seq.gt_poses.shape == (cfg.frames, 25)
    subject = load(root / "gt" / "subject.npz")
    assert np.abs(subject.skeleton.joint_centres(seq.gt_poses) - seq.gt_joints).max() < 1e-3
    assert seq.frame(0).shape == (cfg.cameras, cfg.height, cfg.width, 3)
    assert seq.has_tpose() and seq.background(0).shape == (cfg.height, cfg.width, 3)


def test_ground_truth_joints_fall_inside_the_subject(synth_seq):
    root, cfg = synth_seq
    seq = open_sequence(root)
    inside = shifted_inside = total = 0
    for f in range(seq.n_frames):
        for c, cam in enumerate(seq.cameras):
            mask = cv2.imread(str(root / "gt" / "masks" / cam.name / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            assert mask.sum() > 2000  # the subject is in view
            mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)

            def hits(J):
                uv = np.rint(cam.project(J)).astype(int)
                ok = cam.in_image(uv)
                return mask[uv[ok, 1], uv[ok, 0]].sum(), ok.sum()

            h, n = hits(seq.gt_joints[f])
            assert n == 15 and h == 15, (f, cam.name, h)
            inside += h
            total += n
            # the test has teeth: joints moved 280 mm sideways mostly miss the body
            sh, _ = hits(seq.gt_joints[f] + np.array([200.0, 200.0, 0.0]))
            shifted_inside += sh
    assert inside == total
    assert shifted_inside < 0.5 * total


def test_subject_is_not_the_template(synth_seq, template):
    root, _ = synth_seq
    subject = load(root / "gt" / "subject.npz")
    a, b = subject.skeleton.bone_lengths(), template.skeleton.bone_lengths()
    assert subject.n_vertices > 2 * template.n_vertices
    assert a["l_thigh"] > 1.04 * b["l_thigh"] and a["r_upperarm"] > 1.04 * b["r_upperarm"]
    # dressed: several distinct colours, not one skin tone
    assert len(np.unique(subject.colors // 40, axis=0)) >= 5


def test_illumination_changes_and_cameras_differ(synth_seq):
    root, _ = synth_seq
    meta = json.loads((root / "meta.json").read_text())
    gains = np.array(meta["synthetic"]["gains"])
    assert gains.std(0).max() > 0.02


def _tiny(out, **kw):
    cfg = SynthConfig(frames=2, cameras=2, width=160, height=120, **kw)
    synthesize(cfg, out, progress=False)
    return out


def test_same_seed_same_images_and_resume(tmp_path):
    a = _tiny(tmp_path / "a", seed=3)
    b = _tiny(tmp_path / "b", seed=3)
    c = _tiny(tmp_path / "c", seed=4)
    files = sorted(p.relative_to(a) for p in (a / "images").rglob("*.jpg"))
    assert len(files) == 4
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes()
    assert any((a / f).read_bytes() != (c / f).read_bytes() for f in files)
    # resume: a run stopped before a frame was written finishes with the same bytes
    victim = a / files[-1]
    before = victim.read_bytes()
    victim.unlink()
    (a / "meta.json").unlink()
    _tiny(a, seed=3)
    assert victim.read_bytes() == before
    # other settings in the same folder are refused, not mixed in
    with pytest.raises(InputError, match="other settings"):
        _tiny(a, seed=5)


def _copy(synth_seq, tmp_path):
    root, _ = synth_seq
    dst = tmp_path / "seq"
    shutil.copytree(root, dst)
    return dst


def test_camera_with_no_images(synth_seq, tmp_path):
    s = _copy(synth_seq, tmp_path)
    shutil.rmtree(s / "images" / "cam2")
    with pytest.raises(InputError, match=r"cam2.*has no images"):
        open_sequence(s)


def test_camera_missing_a_frame(synth_seq, tmp_path):
    s = _copy(synth_seq, tmp_path)
    (s / "images" / "cam3" / "000002.jpg").unlink()
    with pytest.raises(InputError, match=r"cam3.*missing 1 of 4 frames \(first: 000002.jpg\)"):
        open_sequence(s)


def test_image_of_the_wrong_size(synth_seq, tmp_path):
    s = _copy(synth_seq, tmp_path)
    p = s / "images" / "cam1" / "000000.jpg"
    cv2.imwrite(str(p), np.zeros((100, 200, 3), np.uint8))
    with pytest.raises(InputError, match=r"000000\.jpg: image is 200x100 but the calibration .* says 656x490"):
        open_sequence(s)


def test_corrupt_image_and_missing_meta(synth_seq, tmp_path):
    s = _copy(synth_seq, tmp_path)
    (s / "images" / "cam1" / "000003.jpg").write_bytes(b"\xff\xd8garbage\xff\xd9")
    seq = open_sequence(s)
    with pytest.raises(InputError, match=r"000003\.jpg: image cannot be decoded"):
        seq.image("cam1", 3)
    half = (s / "images" / "cam2" / "000002.jpg").read_bytes()
    (s / "images" / "cam2" / "000002.jpg").write_bytes(half[:len(half) // 2])
    with pytest.raises(InputError, match=r"000002\.jpg: image file is truncated"):
        seq.image("cam2", 2)
    (s / "meta.json").unlink()        # a plain EasyMocap folder: read without it, frames counted
    plain = open_sequence(s, check_all_frames=False)
    assert plain.meta["inferred"] and plain.n_frames == seq.n_frames and plain.camera_names == seq.camera_names
    (s / "intri.yml").unlink()
    with pytest.raises(InputError, match="meta.json"):
        open_sequence(s)


def test_meta_with_nan_fps_or_duplicate_cameras_is_refused(synth_seq, tmp_path):
    s = _copy(synth_seq, tmp_path)
    meta = json.loads((s / "meta.json").read_text())
    (s / "meta.json").write_text(json.dumps({**meta, "fps": float("nan")}))
    with pytest.raises(InputError, match="fps"):
        open_sequence(s)
    (s / "meta.json").write_text(json.dumps({**meta, "cameras": meta["cameras"] + meta["cameras"][:1]}))
    with pytest.raises(InputError, match="more than once"):
        open_sequence(s)


def test_video_layout(synth_seq, tmp_path):
    """A camera given as videos/<cam>.mp4 instead of an image folder reads the same frames."""
    s = _copy(synth_seq, tmp_path)
    seq = open_sequence(s)
    (s / "videos").mkdir()
    frames = [seq.image("cam1", f) for f in range(seq.n_frames)]
    w = cv2.VideoWriter(str(s / "videos" / "cam1.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 60, (656, 490))
    for img in frames:
        w.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    w.release()
    shutil.rmtree(s / "images" / "cam1")
    seq2 = open_sequence(s)
    for f in (2, 0, 3):
        diff = np.abs(seq2.image("cam1", f).astype(int) - frames[f].astype(int)).mean()
        assert diff < 6.0  # lossy codec, same picture
    seq2.close()


def test_subject_is_rendered_in_its_colours(synth_seq):
    """The dressed subject shows up lit and coloured (a broken vertex-colour path renders it black)."""
    root, _ = synth_seq
    seq = open_sequence(root)
    img = seq.image("cam1", 0).astype(float)
    mask = cv2.imread(str(root / "gt" / "masks" / "cam1" / "000000.png"), cv2.IMREAD_GRAYSCALE) > 0
    px = img[mask]
    assert px.mean() > 70
    red = (px[:, 0] > 1.6 * px[:, 1]) & (px[:, 0] > 100)     # the shirt's red stripes
    blue = (px[:, 2] > 1.3 * px[:, 0]) & (px[:, 2] > 60)     # the trousers
    assert red.mean() > 0.05 and blue.mean() > 0.05


# --- the output folder: never remove or mix what synth did not make ----------------------
TINY = ["--frames", "1", "--cameras", "1", "--size", "64x48", "--quiet"]


def _micro(out, **kw):
    """A one-frame, one-camera 64x48 sequence (about a second)."""
    return synthesize(SynthConfig(frames=1, cameras=1, width=64, height=48, **kw), out, progress=False)


def _snapshot(root):
    """Every file under ``root`` with its bytes."""
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_overwrite_refuses_a_folder_with_foreign_files(tmp_path, capsys):
    seq = tmp_path / "seq"
    _micro(seq)
    (seq / "thesis.txt").write_bytes(b"three years of work")
    before = _snapshot(seq)
    assert track_main(["synth", "-o", str(seq), "--overwrite", "--seed", "1", *TINY]) == 2
    err = capsys.readouterr().err
    assert f"error: {seq}: holds files track synth did not write: thesis.txt" in err
    assert _snapshot(seq) == before
    assert sorted(os.listdir(tmp_path)) == ["seq"]
    # a folder of only synth-like names but no marker (another tool's capture) is not ours either
    other = tmp_path / "capture"
    (other / "images" / "cam1").mkdir(parents=True)
    (other / "images" / "cam1" / "000000.jpg").write_bytes(b"a real frame")
    (other / "meta.json").write_text("{}")
    assert track_main(["synth", "-o", str(other), "--overwrite", *TINY]) == 2
    assert "was not made by track synth" in capsys.readouterr().err
    assert (other / "images" / "cam1" / "000000.jpg").read_bytes() == b"a real frame"


def test_overwrite_with_a_bad_bvh_leaves_the_sequence(tmp_path, capsys):
    seq = tmp_path / "seq"
    _micro(seq)
    before = _snapshot(seq)
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{ nonsense\n")
    assert track_main(["synth", "-o", str(seq), "--overwrite", "--motion", str(bad), *TINY]) == 2
    assert "bad.bvh" in capsys.readouterr().err
    assert _snapshot(seq) == before
    assert sorted(os.listdir(tmp_path)) == ["bad.bvh", "seq"]


def test_overwrite_replaces_a_synth_folder_and_leaves_nothing_beside_it(tmp_path, capsys):
    seq = tmp_path / "seq"
    _micro(seq, seed=1)
    (seq / "overview.png").write_bytes(b"written by track overview")
    old = _snapshot(seq)
    assert track_main(["synth", "-o", str(seq), "--seed", "2", *TINY]) == 2  # other settings, no --overwrite
    assert "other settings" in capsys.readouterr().err and _snapshot(seq) == old
    assert track_main(["synth", "-o", str(seq), "--overwrite", "--seed", "2", *TINY]) == 0
    fresh = tmp_path / "fresh"
    _micro(fresh, seed=2)
    assert _snapshot(seq) == _snapshot(fresh) != old
    assert json.loads((seq / ".synth-config.json").read_text())["tool"] == "track synth"
    assert sorted(os.listdir(tmp_path)) == ["fresh", "seq"]  # no .seq.synth-new/-old, no lock file


def test_interrupted_overwrite_keeps_the_old_sequence_and_resumes(tmp_path, monkeypatch):
    import track.synth.sequence as synth

    seq = tmp_path / "seq"
    synthesize(SynthConfig(frames=2, cameras=1, width=64, height=48, seed=1), seq, progress=False)
    old = _snapshot(seq)
    cfg = SynthConfig(frames=2, cameras=1, width=64, height=48, seed=2)
    real = synth.write_image

    def dies_at_the_second_frame(path, *a, **kw):
        if path.name == "000001.jpg":
            raise KeyboardInterrupt
        real(path, *a, **kw)

    monkeypatch.setattr(synth, "write_image", dies_at_the_second_frame)
    with pytest.raises(KeyboardInterrupt):
        synthesize(cfg, seq, progress=False, overwrite=True)
    monkeypatch.undo()
    assert _snapshot(seq) == old
    partial = tmp_path / ".seq.synth-new"
    assert (partial / "images" / "cam1" / "000000.jpg").is_file() and not (partial / "meta.json").exists()
    figures = synthesize(cfg, seq, progress=False, overwrite=True)
    assert figures["frames_rendered"] == 1 and figures["resumed"]
    fresh = tmp_path / "fresh"
    synthesize(cfg, fresh, progress=False)
    assert _snapshot(seq) == _snapshot(fresh) != old
    assert sorted(os.listdir(tmp_path)) == ["fresh", "seq"]


def test_a_second_writer_is_refused(tmp_path, capsys):
    seq = tmp_path / "seq"
    with folder_lock(seq):
        assert track_main(["synth", "-o", str(seq), *TINY]) == 2
        assert "another process is writing" in capsys.readouterr().err
        assert not seq.exists()
        with pytest.raises(InputError, match="another process is writing"):
            with folder_lock(seq):
                pass
    assert not (tmp_path / ".seq.lock").exists()
    assert track_main(["synth", "-o", str(seq), *TINY]) == 0  # released
    assert (seq / "meta.json").is_file()


def test_output_path_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_bytes(b"mine")
    with pytest.raises(InputError, match="is not a folder"):
        _micro(f)
    assert track_main(["synth", "-o", str(f / "seq"), *TINY]) == 2
    assert f"{f}: exists and is not a folder" in capsys.readouterr().err
    assert f.read_bytes() == b"mine" and sorted(os.listdir(tmp_path)) == ["notes.txt"]


def test_complete_sequence_is_kept_and_old_state_files_count_as_ours(tmp_path):
    seq = tmp_path / "seq"
    _micro(seq)
    state = seq / ".synth-config.json"
    d = json.loads(state.read_text())
    del d["tool"]  # the format before the marker
    state.write_text(json.dumps(d))
    before = _snapshot(seq)
    assert _micro(seq)["frames_rendered"] == 0
    assert _snapshot(seq) == before
    state.write_text("{not json")
    with pytest.raises(InputError, match="not made by track synth"):
        _micro(seq)


# --- a harder, more varied benchmark: body presets, outfits, shadows, a changed background --------
from track.synth import BODIES, make_subject  # noqa: E402

# what docs/synth.md promises for each body preset: standing height range, mm
HEIGHTS = {"default": (1700, 1800), "short-slim": (1550, 1600), "tall": (1900, 1970),
           "heavy": (1650, 1720), "loose": (1700, 1800), "child": (1180, 1220), "hair": (1700, 1840)}


def test_default_settings_keep_their_digest_and_state():
    """The new settings at their defaults leave existing sequences valid: same digest as before."""
    assert SynthConfig().digest() == "982fa42e24625990"
    assert SynthConfig(frames=2, cameras=2, width=160, height=120).digest() == "104e7e154ef815d6"
    assert SynthConfig(body="default", outfit="default", shadow=False, background_change=False).digest() == \
        "982fa42e24625990"
    assert "body" not in SynthConfig().as_dict() and "shadow" not in SynthConfig().as_dict()
    others = {SynthConfig(body="tall").digest(), SynthConfig(outfit="wall").digest(),
              SynthConfig(shadow=True).digest(), SynthConfig(background_change=True).digest()}
    assert len(others) == 4 and "982fa42e24625990" not in others
    with pytest.raises(ValueError, match="unknown body 'giant'.*short-slim"):
        SynthConfig(body="giant").check()
    with pytest.raises(ValueError, match="unknown outfit"):
        SynthConfig(outfit="tuxedo").check()
    for bad, what in (({"fps": -30.0}, "fps"), ({"fps": float("nan")}, "fps"), ({"fov_deg": 180.0}, "fov"),
                      ({"radius": 0.0}, "radius"), ({"camera_height": -5.0}, "height"), ({"noise_sigma": -1.0}, "noise")):
        with pytest.raises(ValueError, match=what):
            SynthConfig(**bad).check()


def test_body_presets_have_their_heights_and_the_truth_is_the_rendered_body(tmp_path):
    assert set(HEIGHTS) == set(BODIES)
    heights = {}
    for body in BODIES:
        root = tmp_path / body
        _micro(root, body=body)
        subject = load(root / "gt" / "subject.npz")
        h = float(np.ptp(subject.vertices[:, 2]))
        lo, hi = HEIGHTS[body]
        assert lo <= h <= hi, (body, h)
        meta = json.loads((root / "meta.json").read_text())["synthetic"]
        assert abs(meta["height_mm"] - h) < 0.2
        assert meta["config"].get("body", "default") == body
        seq = open_sequence(root)  # joints.csv comes from this body's skeleton
        assert np.abs(subject.skeleton.joint_centres(seq.gt_poses) - seq.gt_joints).max() < 1e-3
        heights[body] = h
    assert len({round(h) for b, h in heights.items() if b not in ("loose", "hair")}) == 5
    assert heights["hair"] > heights["default"] + 10          # the hair stands on the head
    # heavy is broad, short-slim narrow: torso girth at the waist (x extent of the torso vertices)
    def waist(body):
        t = make_subject(0, body=body, subdivide=False)
        seg = np.argmax(t.weights, axis=1)
        z = t.vertices[:, 2]
        pz = t.skeleton.rest_joints[0, 2]
        near = (seg == 0) & (np.abs(z - (pz + 150)) < 30)
        return np.ptp(t.vertices[near, 0]) / np.ptp(t.vertices[:, 2])
    assert waist("heavy") > 1.25 * waist("default") > 1.25 * 0.95 * waist("short-slim")


def test_hair_adds_volume_behind_and_above_the_head_not_on_the_face():
    plain, hair = make_subject(0, subdivide=False), make_subject(0, body="hair", subdivide=False)
    d = hair.vertices - plain.vertices
    seg = np.argmax(plain.weights, axis=1)
    head = seg == [s.name for s in __import__("recon.skeleton", fromlist=["SEGMENTS"]).SEGMENTS].index("head")
    y = plain.vertices[:, 1]
    back = head & (y < y[head].min() + 40)        # the back of the head (the subject faces +y)
    face = head & (y > y[head].max() - 30)        # nose, lips, brows
    assert np.linalg.norm(d[back], axis=1).mean() > 25.0
    assert np.median(np.linalg.norm(d[face], axis=1)) < 2.0   # a hairline at the top of the forehead only
    assert np.array_equal(hair.skeleton.rest_joints, plain.skeleton.rest_joints)


def test_an_a_pose_capture_lowers_the_arms_and_records_the_pose(tmp_path):
    from track import posefile
    from track.synth import A_POSE_DEG

    assert SynthConfig(capture_pose="t").digest() == SynthConfig().digest()
    with pytest.raises(ValueError, match="capture pose"):
        SynthConfig(capture_pose="x").check()
    t_root, a_root = tmp_path / "t", tmp_path / "a"
    _micro(t_root)
    _micro(a_root, capture_pose="a")
    assert not (t_root / "gt" / "capture_pose.csv").exists()
    _, p = posefile.read_poses(a_root / "gt" / "capture_pose.csv")
    from recon.skeleton import DOF_INDEX

    assert np.degrees(p[0, DOF_INDEX["l_shoulder_ry"]]) == pytest.approx(A_POSE_DEG["l_shoulder_ry"])
    mt = read_image(t_root / "gt" / "tpose_masks" / "cam1.png") > 127
    ma = read_image(a_root / "gt" / "tpose_masks" / "cam1.png") > 127
    assert (mt != ma).sum() > 0.1 * mt.sum()      # the arms are elsewhere
    assert (read_image(t_root / "images" / "cam1" / "000000.jpg") == read_image(a_root / "images" / "cam1" / "000000.jpg")).all()


def test_loose_clothing_stands_off_the_body_and_leaves_the_skin():
    from track.synth.subject import _regions

    tight, loose = make_subject(0, subdivide=False), make_subject(0, body="loose", subdivide=False)
    assert np.array_equal(tight.skeleton.rest_joints, loose.skeleton.rest_joints)
    assert np.array_equal(tight.colors, loose.colors)
    g = _regions(tight)
    off = np.linalg.norm(loose.vertices - tight.vertices, axis=1)
    assert 14 <= off[g["shirt"]].mean() <= 30
    trousers = g["trousers"] & np.isin(g["names"], ["l_thigh", "r_thigh", "l_shin", "r_shin"])
    assert 12 <= off[trousers].mean() <= 35
    skin = ~(g["shirt"] | g["trousers"])
    assert np.median(off[skin]) < 1.0 and off[g["hair"]].max() < 1e-6
    # the trousers flare: more room at the hem than at the thigh
    hem = trousers & np.isin(g["names"], ["l_shin", "r_shin"]) & (tight.vertices[:, 2] < 200)
    thigh = trousers & np.isin(g["names"], ["l_thigh", "r_thigh"])
    assert off[hem].mean() > 1.3 * off[thigh].mean()


@pytest.mark.parametrize("outfit", ["default", "plain", "wall"])
def test_both_legs_are_dressed_alike(outfit):
    from track.synth.subject import _regions

    t = make_subject(0, outfit=outfit, subdivide=False)
    names = _regions(t)["names"]
    left = t.colors[np.isin(names, ["l_thigh", "l_shin"])].astype(float)
    right = t.colors[np.isin(names, ["r_thigh", "r_shin"])].astype(float)
    assert abs(len(left) - len(right)) <= 0.02 * len(left)
    assert np.abs(left.mean(0) - right.mean(0)).max() < 3.0
    assert np.abs(np.percentile(left, [10, 50, 90], axis=0) - np.percentile(right, [10, 50, 90], axis=0)).max() < 6


def test_new_outfits_are_flat(tmp_path):
    from track.synth.subject import _regions

    for outfit in ("plain", "wall"):
        t = make_subject(0, outfit=outfit, subdivide=False)
        g = _regions(t)
        shirt, trousers = t.colors[g["shirt"]].astype(float), t.colors[g["trousers"]].astype(float)
        assert shirt.std(0).max() < 3 and trousers.std(0).max() < 3   # flat: no checks, no stripes
        assert 10 < np.abs(shirt.mean(0) - trousers.mean(0)).sum() < 80  # low contrast, but two garments


def test_wall_outfit_renders_in_the_rooms_colours(tmp_path):
    """Rendered, the 'wall' shirt is close to the walls and its trousers to the floor; the others are not."""
    clean = dict(illumination_change=False, camera_gain=False, noise_sigma=0.0, jpeg_quality=0)
    for outfit in ("wall", "default", "plain"):
        root = _tiny(tmp_path / outfit, outfit=outfit, **clean)
        for cam in ("cam1", "cam2"):
            img, bg, mask = _frame_and_background(root, cam)
            rows = np.nonzero(mask.any(1))[0]
            top, tall = rows.min(), rows.max() - rows.min()
            y = np.arange(mask.shape[0])[:, None]
            torso = mask & (y > top + 0.25 * tall) & (y < top + 0.45 * tall)
            legs = mask & (y > top + 0.6 * tall) & (y < top + 0.9 * tall)
            wall = np.median(bg[: bg.shape[0] // 5].reshape(-1, 3), 0)     # the top of the view: walls
            floor = np.median(bg[-bg.shape[0] // 5:].reshape(-1, 3), 0)    # the bottom: floor
            d_shirt = np.abs(np.median(img[torso], 0) - wall).max()
            d_trousers = np.abs(np.median(img[legs], 0) - floor).max()
            if outfit == "wall":
                assert d_shirt < 20 and d_trousers < 20, (cam, d_shirt, d_trousers)
            else:
                assert max(d_shirt, d_trousers) > 40, (outfit, cam, d_shirt, d_trousers)


def _frame_and_background(root, cam, f=0):
    img = cv2.cvtColor(cv2.imread(str(root / "images" / cam / f"{f:06d}.png")), cv2.COLOR_BGR2RGB).astype(float)
    bg = cv2.cvtColor(cv2.imread(str(root / "background" / f"{cam}.png")), cv2.COLOR_BGR2RGB).astype(float)
    mask = cv2.imread(str(root / "gt" / "masks" / cam / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
    return img, bg, mask


def test_shadow_darkens_the_floor_by_the_feet_but_not_the_background_or_the_mask(tmp_path):
    clean = dict(illumination_change=False, noise_sigma=0.0, jpeg_quality=0)
    roots = {s: _tiny(tmp_path / f"shadow{s}", shadow=s, **clean) for s in (False, True)}
    darker = {}
    for s, root in roots.items():
        seq = open_sequence(root)
        darker[s] = []
        for c, cam in enumerate(seq.cameras):
            img, bg, mask = _frame_and_background(root, cam.name)
            uv = cam.project(seq.gt_joints[0][[11, 14]])  # the ankles
            yy, xx = np.mgrid[:cam.height, :cam.width]
            near = np.min([np.hypot(xx - u, yy - v) for u, v in uv], axis=0) < 0.25 * cam.height
            wide = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            d = (bg - img).sum(-1)
            darker[s].append(int((near & ~wide & (d > 15)).sum()))
    assert all(n == 0 for n in darker[False])   # no shadow: outside the subject, frame == background
    assert all(n >= 15 for n in darker[True]), darker
    # the background images are the empty room either way
    for cam in ("cam1", "cam2"):
        a = (roots[False] / "background" / f"{cam}.png").read_bytes()
        assert a == (roots[True] / "background" / f"{cam}.png").read_bytes()
        assert np.array_equal(_frame_and_background(roots[False], cam)[2], _frame_and_background(roots[True], cam)[2])


def test_background_change_shows_away_from_the_subject_in_every_camera(tmp_path):
    kw = dict(illumination_change=False, jpeg_quality=0)
    plain = _tiny(tmp_path / "same", **kw)
    changed = _tiny(tmp_path / "changed", background_change=True, **kw)
    for root, expect in ((plain, False), (changed, True)):
        for cam in ("cam1", "cam2"):
            img, bg, mask = _frame_and_background(root, cam)
            far = cv2.dilate(mask.astype(np.uint8), np.ones((15, 15), np.uint8)) == 0
            strong = far & (np.abs(img - bg).max(-1) > 40)  # noise (sigma 2) and gain drift stay far below
            assert (strong.sum() >= 15) == expect, (root.name, cam, strong.sum())
            assert strong.sum() == 0 or expect
    for cam in ("cam1", "cam2"):  # the masks are the subject's alone, props or not
        assert np.array_equal(_frame_and_background(plain, cam)[2], _frame_and_background(changed, cam)[2])
    meta = json.loads((changed / "meta.json").read_text())["synthetic"]
    drift = np.array(meta["gain_drift"])
    assert drift.shape == (2, 2, 3) and np.abs(drift - 1).max() <= 0.1 and np.abs(drift - 1).max() > 0.005
    assert len(meta["props"]) == 2


def test_cli_new_options(tmp_path, capsys):
    seq = tmp_path / "seq"
    args = ["synth", "-o", str(seq), "--body", "short-slim", "--outfit", "wall", "--shadow", "--background-change",
            *TINY]
    assert track_main(args) == 0
    cfg = json.loads((seq / "meta.json").read_text())["synthetic"]["config"]
    assert (cfg["body"], cfg["outfit"], cfg["shadow"], cfg["background_change"]) == ("short-slim", "wall", True, True)
    assert track_main(["synth", "-o", str(tmp_path / "x"), "--body", "giant", *TINY]) == 2
    assert "unknown body 'giant'" in capsys.readouterr().err and not (tmp_path / "x").exists()
