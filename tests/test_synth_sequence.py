import json
import shutil

import cv2
import numpy as np
import pytest

from recon.errors import InputError
from recon.template import load
from track.sequence import open_sequence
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
    with pytest.raises(InputError, match="other content or settings"):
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
    (s / "images" / "cam1" / "000003.jpg").write_bytes(b"\xff\xd8garbage")
    seq = open_sequence(s)
    with pytest.raises(InputError, match=r"000003\.jpg: image cannot be decoded"):
        seq.image("cam1", 3)
    (s / "meta.json").unlink()
    with pytest.raises(InputError, match="meta.json"):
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
