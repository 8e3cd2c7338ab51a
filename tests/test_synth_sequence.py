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
    import track.synth as synth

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
