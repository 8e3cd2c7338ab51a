"""A user's own capture: calibration as other tools write it, `track import`, a plain EasyMocap
folder, and a run that finds its own first pose (no ground truth)."""
import json
import shutil

import cv2
import numpy as np
import pytest

from recon.calibration import read_any, read_easymocap, read_toml
from recon.errors import InputError
from track.cli import main as track_main
from track.importer import STAGING_MARK, plan_import, write_import
from track.media import temporal_background
from track.sequence import open_sequence
from track.user_capture import easymocap_text, strip_sequence


@pytest.fixture(scope="module")
def stripped(synth_seq, tmp_path_factory):
    """The synthetic sequence as a user has it: EasyMocap files without image sizes, frames,
    background and T-pose images; no meta.json, no ground truth."""
    root, _ = synth_seq
    return strip_sequence(root, tmp_path_factory.mktemp("user") / "capture", dist_key="D")


def _project_cv(cam, X):
    rvec = cv2.Rodrigues(cam.R)[0]
    uv, _ = cv2.projectPoints(np.asarray(X, np.float64), rvec, np.asarray(cam.t, np.float64), cam.K, cam.dist)
    return uv.reshape(-1, 2)


POINTS = np.array([[0.0, 0.0, 900.0], [300.0, -200.0, 1500.0], [-250.0, 150.0, 100.0]])


def test_easymocap_as_it_writes_itself_sizes_from_the_images_and_projections_as_opencv(synth_seq, stripped):
    seq = open_sequence(synth_seq[0])
    with pytest.raises(InputError, match="no image size"):
        read_easymocap(stripped / "intri.yml", stripped / "extri.yml")          # nothing to read the size from
    cams = read_any(stripped)                                                   # sizes from images/<cam>/
    assert [c.name for c in cams] == seq.camera_names
    for a, b in zip(cams, seq.cameras, strict=True):
        assert (a.width, a.height) == (b.width, b.height)
        assert np.allclose(a.project(POINTS), _project_cv(b, POINTS), atol=1e-6)


def test_integer_names_d_key_and_implausible_units(synth_seq, tmp_path):
    seq = open_sequence(synth_seq[0])
    cams = [c.__class__(str(i + 1), c.K, c.R, c.t, c.width, c.height, np.r_[0.01, -0.002, 0, 0, 0])
            for i, c in enumerate(seq.cameras)]
    intri, extri = easymocap_text(cams, dist_key="D")
    (tmp_path / "intri.yml").write_text(intri.replace('- "', "- ").replace('"\n', "\n"))    # names unquoted: ints
    (tmp_path / "extri.yml").write_text(extri.replace('- "', "- ").replace('"\n', "\n"))
    got = read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml", image_size=(656, 490))
    assert [c.name for c in got] == ["1", "2", "3", "4"]
    assert np.allclose(got[0].dist[:2], [0.01, -0.002])                                      # D_ read, not zeros
    assert np.allclose(got[1].project(POINTS), _project_cv(cams[1], POINTS), atol=1e-6)
    # T written in mm but read as metres: cameras kilometres apart, refused with the units to give
    (tmp_path / "extri.yml").write_text(easymocap_text([c.__class__(c.name, c.K, c.R, c.t * 1000, c.width, c.height)
                                                        for c in cams])[1])
    with pytest.raises(InputError, match="give --units mm"):
        read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml", image_size=(656, 490))
    assert read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml", units="mm", image_size=(656, 490))


def _toml_table(key, c, *, rotation, extra=""):
    return "\n".join([f"[{key}]", f'name = "{c.name}"', f"size = [{c.width}, {c.height}]",
                      f"matrix = {np.asarray(c.K).tolist()}", f"distortions = {np.asarray(c.dist)[:5].tolist()}",
                      f"rotation = {rotation}", f"translation = {(np.asarray(c.t) / 1000).tolist()}", extra, ""])


def test_toml_rotation_matrices_fisheye_and_mm(synth_seq, tmp_path):
    cams = open_sequence(synth_seq[0]).cameras
    # Caliscope writes 3x3 rotations
    text = "".join(_toml_table(f"cam_{i}", c, rotation=np.asarray(c.R).tolist()) for i, c in enumerate(cams))
    (tmp_path / "config.toml").write_text(text)
    got = read_toml(tmp_path / "config.toml")
    for a, b in zip(got, cams, strict=True):
        assert np.allclose(a.project(POINTS), _project_cv(b, POINTS), atol=1e-6)
    (tmp_path / "fish.toml").write_text(_toml_table("cam_0", cams[0], rotation=cv2.Rodrigues(cams[0].R)[0].ravel().tolist(),
                                                    extra="fisheye = true"))
    with pytest.raises(InputError, match="fish.toml: .*fisheye"):
        read_toml(tmp_path / "fish.toml")
    # translations in mm read as metres are refused, and read right with units="mm"
    mm = "".join(_toml_table(f"cam_{i}", c.__class__(c.name, c.K, c.R, c.t * 1000, c.width, c.height, c.dist),
                             rotation=np.asarray(c.R).tolist()) for i, c in enumerate(cams))
    (tmp_path / "mm.toml").write_text(mm)
    with pytest.raises(InputError, match="--units mm"):
        read_toml(tmp_path / "mm.toml")
    assert np.allclose(read_toml(tmp_path / "mm.toml", units="mm")[0].centre, cams[0].centre, atol=1e-6)


def test_a_plain_easymocap_folder_is_a_sequence(stripped, synth_seq):
    seq = open_sequence(stripped)                     # no meta.json
    ref = open_sequence(synth_seq[0])
    assert seq.n_frames == ref.n_frames and seq.camera_names == ref.camera_names
    assert np.array_equal(seq.frame(2), ref.frame(2))
    assert seq.gt_joints is None


def test_import_writes_the_sequence_and_refuses_without_touching(stripped, synth_seq, tmp_path):
    out = tmp_path / "seq"
    summary = write_import(plan_import(stripped, fps=60), out)
    seq, ref = open_sequence(out), open_sequence(synth_seq[0])
    assert seq.fps == 60 and seq.n_frames == ref.n_frames and summary["frames"] == ref.n_frames
    assert all(np.array_equal(seq.frame(k), ref.frame(k)) for k in range(ref.n_frames))
    assert np.array_equal(seq.background(0), ref.background(0)) and seq.has_tpose()
    for a, b in zip(seq.cameras, ref.cameras, strict=True):
        assert np.allclose(a.project(POINTS), b.project(POINTS), atol=1e-6)
    # an existing output is never written into; a failed import leaves nothing
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not an empty folder"):
        write_import(plan_import(stripped), keep)
    assert (keep / "notes.txt").read_text() == "mine"
    theirs = tmp_path / ".other.import-tmp"                # a folder in the staging place that is not ours
    theirs.mkdir()
    (theirs / "a.txt").write_text("theirs")
    with pytest.raises(InputError, match="import-tmp: is in the way"):
        write_import(plan_import(stripped), tmp_path / "other")
    assert (theirs / "a.txt").read_text() == "theirs" and not (tmp_path / "other").exists()
    assert not (out / STAGING_MARK).exists()             # the published sequence carries no staging mark
    broken = tmp_path / "broken"
    shutil.copytree(stripped, broken)
    (broken / "images" / "cam2" / "000001.jpg").write_bytes(b"\xff\xd8" + b"\0" * 100)   # truncated JPEG
    with pytest.raises(InputError, match="000001.jpg: image file is truncated"):
        plan_import(broken)
    shutil.rmtree(broken / "images" / "cam3")
    assert track_main(["import", str(broken), "-o", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "never").exists() and not list(tmp_path.glob(".never*"))


def test_import_from_videos_with_offsets_and_a_background_from_the_take(synth_seq, tmp_path):
    root, _ = synth_seq
    src = strip_sequence(root, tmp_path / "cap", videos=True, background=False)
    out = tmp_path / "seq"
    summary = write_import(plan_import(src, offsets="cam2=1"), out)
    seq, ref = open_sequence(out), open_sequence(root)
    # three frames of a slow walk: the median keeps the subject, and the import says so
    assert any("stand still too long" in n for n in summary["notes"])
    assert seq.n_frames == ref.n_frames - 1 and seq.fps == ref.fps        # fps from the videos
    # MJPEG is lossy: frame k of cam2 is the source's k + 1, of cam1 its k
    d = lambda a, b: float(np.abs(a.astype(float) - b).mean())
    a = seq.image("cam2", 0)
    assert d(a, ref.image("cam2", 1)) < 3.0 and d(a, ref.image("cam2", 1)) < 0.7 * d(a, ref.image("cam2", 0))
    assert d(seq.image("cam1", 1), ref.image("cam1", 1)) < 0.7 * d(seq.image("cam1", 1), ref.image("cam1", 0))
    bg = seq.background("cam1")
    assert bg.shape == ref.background("cam1").shape


def test_temporal_background_rejects_a_moving_subject(rng):
    scene = rng.integers(40, 200, (30, 40, 3)).astype(np.uint8)
    frames = np.repeat(scene[None], 9, axis=0).astype(np.int16)
    for k in range(9):          # a bright block crossing the view, covering each pixel in 2 of 9 frames
        frames[k, 5:25, 4 * k:4 * k + 8] = 250
    frames = np.clip(frames + rng.normal(0, 2, frames.shape), 0, 255).astype(np.uint8)
    bg = temporal_background(list(frames))
    assert np.abs(bg.astype(float) - scene).max() < 12 and np.abs(bg.astype(float) - scene).mean() < 2.5
    from track.media import median_background_problem

    assert median_background_problem(list(frames), bg) is None                  # the subject moved: fine
    still = np.repeat(frames[4:5], 9, axis=0)                                     # the subject never moves
    still[[0, 8]] = frames[[0, 8]]
    assert "stand still" in median_background_problem(list(still), temporal_background(list(still)))


def test_a_run_without_ground_truth_finds_its_own_first_pose(stripped, built, synth_seq, tmp_path):
    """Stripped capture -> import -> run with no ground truth and no --init: the start is found from
    the silhouettes (<= 30 mm from the truth), and the run scores close to one started from the truth."""
    template, tpath = built
    seq_dir = tmp_path / "seq"
    write_import(plan_import(stripped), seq_dir)
    ref = open_sequence(synth_seq[0])
    args = ["run", str(seq_dir), "--template", str(tpath), "--frames", "2", "--particles", "60", "--layers", "4",
            "--quiet"]
    assert track_main(args + ["-o", str(tmp_path / "auto")]) == 0
    start = json.loads((tmp_path / "auto" / "start.json").read_text())
    J0 = template.skeleton.joint_centres(np.array(start["pose"])[None])[0]
    first = np.linalg.norm(J0 - ref.gt_joints[0], axis=1).mean()
    assert first < 30.0, first
    fin = start["finalists"]           # the best few candidates finished; the lowest energy won, then improved
    assert 1 <= len(fin) <= 3 and start["local_search"]["energy"] <= min(f["energy"] for f in fin)
    rec = json.loads((tmp_path / "auto" / "frames" / "000001.json").read_text())
    auto_err = np.linalg.norm(np.array(rec["joints"]) - ref.gt_joints[1], axis=1).mean()
    assert min(rec["silhouette_iou"]) > 0.8            # the quality signal without ground truth
    assert auto_err < 30.0, auto_err
    # resumed, it reads its start back instead of searching again
    assert track_main(args + ["-o", str(tmp_path / "auto"), "--resume"]) == 0
    # outputs users open elsewhere: BVH in metres, TRC joint centres (Y-up, metres)
    run = tmp_path / "auto"
    assert track_main(["export", str(run), "--bvh", str(tmp_path / "m.bvh"), "--bvh-units", "m",
                       "--trc", str(tmp_path / "j.trc")]) == 0
    from track import bvh

    p_mm, _ = bvh.read(run / "motion.bvh").global_positions(1.0)
    p_m, _ = bvh.read(tmp_path / "m.bvh").global_positions(1000.0)
    assert np.abs(p_mm - p_m).max() < 0.01
    lines = (tmp_path / "j.trc").read_text().splitlines()
    assert lines[2].split("\t")[2:5] == ["2", "15", "m"] and lines[3].split("\t")[2] == "pelvis"
    rows = np.array([[float(v) for v in l.split("\t")] for l in lines[5:] if l.strip()])
    joints = np.array(json.loads((run / "frames" / "000001.json").read_text())["joints"])
    assert np.allclose(rows[1, 2:].reshape(15, 3) * 1000, joints @ bvh.WORLD_TO_BVH.T, atol=0.01)
    # pictures without ground truth: overlays, the silhouette-IoU plot, a video
    assert track_main(["overlay", str(run), "--frames", "1", "--video", str(tmp_path / "o.mp4")]) == 0
    shot = cv2.imread(str(run / "overlay" / "overlay_000001.png"))
    assert shot is not None and shot.shape[0] > 400 and (run / "overlay" / "quality.png").is_file()
    cap = cv2.VideoCapture(str(tmp_path / "o.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    cap.release()
    assert track_main(["overlay", str(run), "--frames", "3"]) == 2        # frame 3 was not tracked


def test_a_capture_from_a_frame_of_the_take(synth_seq, tmp_path):
    from recon.capture import load_capture

    root, _ = synth_seq
    ref = open_sequence(root)
    cap = load_capture(root, frame=2)
    assert all(np.array_equal(a, b) for a, b in zip(cap.images, ref.frame(2), strict=True))
    assert all(m.mean() > 0.005 for m in cap.masks)             # the subject found against the background
    with pytest.raises(InputError, match="no frame 99"):
        load_capture(root, frame=99)
    src = strip_sequence(root, tmp_path / "v", videos=True)
    write_import(plan_import(src, offsets="cam3=1"), tmp_path / "seq")
    vid = load_capture(tmp_path / "seq", frame=1)                 # from the videos, with the offset
    d = lambda a, b: float(np.abs(a.astype(float) - b).mean())
    assert d(vid.images[2], ref.image("cam3", 2)) < 0.7 * d(vid.images[2], ref.image("cam3", 1))


def _glb(path):
    import struct

    data = path.read_bytes()
    n_js = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + n_js])
    binary = data[20 + n_js + 8:]

    def accessor(i):
        a = doc["accessors"][i]
        v = doc["bufferViews"][a["bufferView"]]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a["type"]]
        dtype = {5126: np.float32, 5121: np.uint8, 5125: np.uint32}[a["componentType"]]
        raw = np.frombuffer(binary, dtype, a["count"] * width, v.get("byteOffset", 0))
        return raw.reshape(a["count"], width)
    return doc, accessor


def test_the_animated_gltf_moves_the_skeleton_through_the_poses(built, tmp_path):
    """Read back by a glTF reader written from the specification: each node's global transform at
    frame k (the animation's TRS down the node tree) is the skeleton's segment transform of pose k."""
    from scipy.spatial.transform import Rotation

    from recon.export import _TO_GLTF, export_glb

    template, _ = built
    rng = np.random.default_rng(3)
    poses = template.skeleton.rest_pose()[None] + rng.normal(0, 0.3, (4, 25)) * (np.arange(25) >= 3)
    poses[:, :3] += rng.normal(0, 200, (4, 3))
    export_glb(template, tmp_path / "m.glb", poses=poses, fps=25.0)
    doc, acc = _glb(tmp_path / "m.glb")
    (anim,) = doc["animations"]
    times = acc(anim["samplers"][0]["input"]).ravel()
    assert np.allclose(times, np.arange(4) / 25.0)
    trs = {}
    for ch in anim["channels"]:
        trs[(ch["target"]["node"], ch["target"]["path"])] = acc(anim["samplers"][ch["sampler"]]["output"])
    nodes = doc["nodes"]
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    G_ref = template.skeleton.segment_transforms(poses)                    # (F, 10, 4, 4) world, mm
    C = np.eye(4)
    C[:3, :3] = _TO_GLTF * 1e3
    for k in range(4):
        glob = {}
        for i in range(10):
            M = np.eye(4)
            M[:3, :3] = Rotation.from_quat(trs[(i, "rotation")][k]).as_matrix()
            M[:3, 3] = trs[(i, "translation")][k] if (i, "translation") in trs else nodes[i]["translation"]
            glob[i] = (glob[parent[i]] if i in parent else np.eye(4)) @ M
            want = C @ G_ref[k, i] @ C.T
            want[:3, 3] *= 1e-3                                           # glTF in metres
            assert np.allclose(glob[i], want, atol=1e-5), (k, i)
    import trimesh

    scene = trimesh.load(tmp_path / "m.glb")                         # a general reader takes it too
    (mesh,) = scene.geometry.values()
    assert mesh.faces.shape == template.faces.shape


@pytest.mark.parametrize("up", ["y", "-y", "x", "-x", "-z"])
def test_a_world_that_is_not_z_up_is_turned(synth_seq, tmp_path, up):
    from dataclasses import replace

    from recon.calibration import _UP, reorient, write_easymocap
    from recon.cli import main as recon_main

    cams = open_sequence(synth_seq[0]).cameras
    Q = _UP[up]
    assert np.allclose(Q @ {"y": [0, 1, 0], "-y": [0, -1, 0], "x": [1, 0, 0], "-x": [-1, 0, 0], "-z": [0, 0, -1]}[up],
                       [0, 0, 1]) and np.isclose(np.linalg.det(Q), 1)
    other = [replace(c, R=np.asarray(c.R) @ Q) for c in cams]          # the same rig in a world whose up is `up`
    X = POINTS @ Q                                                     # the points in that world (rows: Q^T x)
    assert np.allclose(other[0].project(X), cams[0].project(POINTS))
    back = reorient(other, up)
    assert all(np.allclose(a.R, b.R) and np.allclose(a.project(POINTS), b.project(POINTS)) for a, b in zip(back, cams))
    write_easymocap(other, tmp_path / "src")
    assert recon_main(["calib", str(tmp_path / "src"), "-o", str(tmp_path / "out"), f"--up={up}"]) == 0
    got = read_any(tmp_path / "out")
    assert np.allclose(got[1].project(POINTS), cams[1].project(POINTS), atol=1e-6)


def test_paths_that_are_not_utf8_work_or_are_refused_without_a_crash(synth_seq, tmp_path):
    """OpenCV's own file opening crashes on such a path: the calibration and images go through
    Python instead. Run in a child process so that a crash fails the test instead of the suite."""
    import os
    import subprocess
    import sys

    bad = os.fsencode(tmp_path) + b"/caf\xe9"            # Latin-1 bytes, not UTF-8
    code = f"""
import os, numpy as np
from recon.calibration import read_easymocap, write_easymocap
from recon.fileio import write_image
from recon.images import read_image
from track.sequence import open_sequence
d = os.fsdecode({bad!r})
os.makedirs(d)
cams = open_sequence({str(synth_seq[0])!r}).cameras
write_easymocap(cams, d)
back = read_easymocap(os.path.join(d, "intri.yml"), os.path.join(d, "extri.yml"))
assert [c.name for c in back] == [c.name for c in cams] and np.allclose(back[0].R, cams[0].R)
img = (np.arange(48 * 64 * 3) % 251).astype(np.uint8).reshape(48, 64, 3)
write_image(os.path.join(d, "a.png"), img)
assert np.array_equal(read_image(os.path.join(d, "a.png")), img)
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", (r.returncode, r.stderr[-1500:])
