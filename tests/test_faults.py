"""The fault suite: kinds of bad input a user can hand either tool, one test each.

Every case copies a good workspace (a synthetic sequence, its template, a finished one-frame run),
breaks one thing the way a typo, a broken disk or another tool would, runs one command and asserts:
exit status 2, a message ``<tool>: error: <the file at fault>: ...`` on stderr that names that file, no
traceback, and nothing in the workspace created, changed or deleted (the snapshot of every file's
size, modification time and bytes is the same before and after).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

from recon.cli import main as recon_main
from track.cli import main as track_main


@pytest.fixture(scope="module")
def pristine(tmp_path_factory, synth_seq, built):
    """A good workspace: seq/ (4 frames, 4 cameras), subject.npz, run/ (one frame tracked)."""
    root = tmp_path_factory.mktemp("faults-pristine")
    shutil.copytree(synth_seq[0], root / "seq")
    shutil.copy(built[1], root / "subject.npz")
    (root / "quick.json").write_text(json.dumps({"refine_iterations": 0, "polish_iterations": 0}))
    assert track_main(["run", str(root / "seq"), "--template", str(root / "subject.npz"), "-o", str(root / "run"),
                       "--particles", "20", "--layers", "2", "--frames", "1", "--config", str(root / "quick.json"),
                       "--quiet"]) == 0
    return root


def snapshot(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, files in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root) + "/"] = None
        for f in files:
            p = os.path.join(dirpath, f)
            st = os.stat(p)
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns, hashlib.sha1(Path(p).read_bytes()).hexdigest())
    return out


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def edit_json(path: Path, **changes) -> None:
    d = json.loads(path.read_text())
    d.update(changes)
    path.write_text(json.dumps(d))


def first_image(ws: Path) -> Path:
    return sorted((ws / "seq" / "images" / "cam1").iterdir())[0]


# each case: (id, setup(ws) -> (tool, argv, the file the message must name, or for a bad option
# on the command line the setting's name))
def _seq(ws):
    return str(ws / "seq")


def _tpl(ws):
    return str(ws / "subject.npz")


def _run_args(ws, *extra, out="out"):
    return ("track", ["run", _seq(ws), "--template", _tpl(ws), "-o", str(ws / out), "--frames", "1", "--particles", "20",
                      "--layers", "2", "--quiet", *extra])


def _bad_config(ws, content, name="apf.json"):
    (ws / name).write_text(content)
    tool, argv = _run_args(ws, "--config", str(ws / name))
    return tool, argv, ws / name


def c_template_missing(ws):
    return "recon", ["info", str(ws / "nope.npz")], ws / "nope.npz"


def c_template_garbage(ws):
    (ws / "junk.npz").write_bytes(b"not a zip at all" * 10)
    return "recon", ["info", str(ws / "junk.npz")], ws / "junk.npz"


def c_template_other_npz(ws):
    import numpy as np

    np.savez(ws / "other.npz", a=np.zeros(3))
    return "recon", ["info", str(ws / "other.npz")], ws / "other.npz"


def c_template_truncated(ws):
    shutil.copy(ws / "subject.npz", ws / "half.npz")
    truncate(ws / "half.npz")
    return "recon", ["info", str(ws / "half.npz")], ws / "half.npz"


def c_export_missing_template(ws):
    return "recon", ["export", str(ws / "nope.npz"), "--ply", str(ws / "t.ply")], ws / "nope.npz"


def c_export_parent_is_a_file(ws):
    (ws / "afile").write_text("x")
    return "recon", ["export", _tpl(ws), "--ply", str(ws / "afile" / "t.ply")], ws / "afile"


def c_export_glb_parent_is_a_file(ws):
    (ws / "afile").write_text("x")
    return "recon", ["export", _tpl(ws), "--glb", str(ws / "afile" / "deeper" / "t.glb")], ws / "afile"


def c_export_onto_a_folder(ws):
    (ws / "adir.ply").mkdir()
    return "recon", ["export", _tpl(ws), "--ply", str(ws / "adir.ply")], ws / "adir.ply"


def c_calib_missing_source(ws):
    return "recon", ["calib", str(ws / "nothing"), "-o", str(ws / "calib")], ws / "nothing"


def c_calib_garbage_intri(ws):
    src = ws / "mycalib"
    src.mkdir()
    (src / "intri.yml").write_text("%YAML:1.0\n---\nthis: [is, not\n")
    shutil.copy(ws / "seq" / "extri.yml", src / "extri.yml")
    return "recon", ["calib", str(src), "-o", str(ws / "calib")], src / "intri.yml"


def c_calib_camera_without_extrinsics(ws):
    src = ws / "mycalib"
    src.mkdir()
    shutil.copy(ws / "seq" / "intri.yml", src / "intri.yml")
    text = (ws / "seq" / "extri.yml").read_text()
    (src / "extri.yml").write_text(text.replace("R_cam2", "R_camX").replace("T_cam2", "T_camX"))
    return "recon", ["calib", str(src), "-o", str(ws / "calib")], src / "extri.yml"


def c_build_missing_capture(ws):
    return "recon", ["build", str(ws / "nocapture"), "-o", str(ws / "t.npz")], ws / "nocapture"


def c_build_voxel_zero(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--voxel-mm", "0"], "voxel size"


def c_build_voxel_negative(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--voxel-mm", "-5"], "voxel size"


def c_build_texture_size_tiny(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--texture-size", "7"], "texture size"


def c_build_bake_offset_too_far(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--bake-offset-mm", "80"], "bake offset"


def c_build_bake_offset_nan(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--bake-offset-mm", "nan"], "bake offset"


def c_build_truncated_tpose_image(ws):
    img = sorted((ws / "seq" / "tpose").iterdir())[0]
    truncate(img)
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz")], img


def c_build_garbage_intri(ws):
    (ws / "seq" / "intri.yml").write_text("garbage: [\n")
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz")], ws / "seq" / "intri.yml"


def c_build_output_is_a_folder(ws):
    (ws / "t.npz").mkdir()
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz")], ws / "t.npz"


def c_build_output_parent_is_a_file(ws):
    (ws / "afile").write_text("x")
    return "recon", ["build", _seq(ws), "-o", str(ws / "afile" / "t.npz")], ws / "afile"


def c_build_frame_past_the_end(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--frame", "99"], ws / "seq"


def c_build_missing_background(ws):
    bg = sorted((ws / "seq" / "background").iterdir())[1]
    bg.unlink()
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz")], bg


def c_hull_voxel_zero(ws):
    return "recon", ["hull", _seq(ws), "-o", str(ws / "h"), "--voxel-mm", "0"], "voxel size"


def c_hull_min_views_zero(ws):
    return "recon", ["hull", _seq(ws), "-o", str(ws / "h"), "--min-views", "0"], "h"


def c_check_missing_template(ws):
    return "recon", ["check", str(ws / "nope.npz")], ws / "nope.npz"


def c_check_empty_baseline(ws):
    (ws / "base.json").write_text("{}")
    return "recon", ["check", _tpl(ws), "--baseline", str(ws / "base.json")], ws / "base.json"


def c_check_garbage_baseline(ws):
    (ws / "base.json").write_text("{not json")
    return "recon", ["check", _tpl(ws), "--baseline", str(ws / "base.json")], ws / "base.json"


def c_check_unrelated_baseline(ws):
    (ws / "base.json").write_text(json.dumps({"colour": "blue", "size": 3}))
    return "recon", ["check", _tpl(ws), "--baseline", str(ws / "base.json")], ws / "base.json"


def c_check_missing_reference(ws):
    return "recon", ["check", _tpl(ws), "--reference", str(ws / "ref.ply")], ws / "ref.ply"


def c_check_garbage_reference(ws):
    (ws / "ref.ply").write_bytes(b"ply\nformat nonsense\n")
    return "recon", ["check", _tpl(ws), "--reference", str(ws / "ref.ply")], ws / "ref.ply"


def c_info_missing_sequence(ws):
    return "track", ["info", str(ws / "noseq")], ws / "noseq"


def c_info_garbage_meta(ws):
    (ws / "seq" / "meta.json").write_text("{ broken")
    return "track", ["info", _seq(ws)], ws / "seq" / "meta.json"


def c_info_nan_fps(ws):
    text = (ws / "seq" / "meta.json").read_text().replace('"fps": 60.0', '"fps": NaN')
    (ws / "seq" / "meta.json").write_text(text)
    return "track", ["info", _seq(ws)], ws / "seq" / "meta.json"


def c_info_negative_fps(ws):
    edit_json(ws / "seq" / "meta.json", fps=-30)
    return "track", ["info", _seq(ws)], ws / "seq" / "meta.json"


def c_info_duplicate_cameras(ws):
    d = json.loads((ws / "seq" / "meta.json").read_text())
    edit_json(ws / "seq" / "meta.json", cameras=[d["cameras"][0]] * len(d["cameras"]))
    return "track", ["info", _seq(ws)], ws / "seq" / "meta.json"


def c_info_zero_byte_image(ws):
    img = first_image(ws)
    img.write_bytes(b"")
    return "track", ["info", _seq(ws)], img


def c_info_truncated_image(ws):
    img = first_image(ws)
    truncate(img)
    return "track", ["info", _seq(ws)], img


def c_info_image_of_another_size(ws):
    import cv2
    import numpy as np

    img = first_image(ws)
    cv2.imwrite(str(img), np.zeros((100, 120, 3), np.uint8))
    return "track", ["info", _seq(ws)], img


def c_info_three_distortion_values(ws):
    import re

    path = ws / "seq" / "intri.yml"
    text = path.read_text()
    # the first camera's dist matrix: 5 values -> 3
    m = re.search(r"(dist_cam1: !!opencv-matrix\s+rows: )(\d+)(\s+cols: )(\d+)(\s+dt: d\s+data: \[)([^\]]*)\]", text)
    assert m, "the test's calibration has no dist_cam1 matrix"
    vals = [v.strip() for v in m.group(6).split(",")][:3]
    rows, cols = (1, 3) if m.group(2) == "1" else (3, 1)
    new = f"{m.group(1)}{rows}{m.group(3)}{cols}{m.group(5)}{', '.join(vals)}]"
    path.write_text(text[:m.start()] + new + text[m.end():])
    return "track", ["info", _seq(ws)], path


def c_info_missing_camera_folder(ws):
    shutil.rmtree(ws / "seq" / "images" / "cam3")
    return "track", ["info", _seq(ws)], ws / "seq" / "images" / "cam3"


def c_run_missing_template(ws):
    tool, argv = _run_args(ws)
    argv[argv.index("--template") + 1] = str(ws / "nope.npz")
    return tool, argv, ws / "nope.npz"


def c_run_garbage_template(ws):
    (ws / "subject.npz").write_bytes(b"\x00" * 100)
    tool, argv = _run_args(ws)
    return tool, argv, ws / "subject.npz"


def c_run_zero_frames(ws):
    tool, argv = _run_args(ws)
    argv[argv.index("--frames") + 1] = "0"
    return tool, argv, ws / "seq"


def c_run_start_past_the_end(ws):
    tool, argv = _run_args(ws, "--start", "99")
    return tool, argv, ws / "seq"


def c_run_missing_config(ws):
    tool, argv = _run_args(ws, "--config", str(ws / "nope.json"))
    return tool, argv, ws / "nope.json"


def c_run_config_not_json(ws):
    return _bad_config(ws, "{particles: 10")


def c_run_config_a_list(ws):
    return _bad_config(ws, "[1, 2, 3]")


def c_run_config_string_for_number(ws):
    return _bad_config(ws, json.dumps({"alpha": "half"}))


def c_run_config_unknown_setting(ws):
    return _bad_config(ws, json.dumps({"partciles": 100}))


def c_run_config_alpha_out_of_range(ws):
    return _bad_config(ws, json.dumps({"alpha": 1.5}))


def c_run_config_bad_partition(ws):
    return _bad_config(ws, json.dumps({"partitions": "torso,wings"}))


def c_run_config_negative_refine(ws):
    return _bad_config(ws, json.dumps({"refine_iterations": -3}))


def c_run_unknown_camera(ws):
    tool, argv = _run_args(ws, "--cameras", "cam1,cam9")
    return tool, argv, ws / "seq"


def c_run_missing_init(ws):
    tool, argv = _run_args(ws, "--init", str(ws / "nope.csv"))
    return tool, argv, ws / "nope.csv"


def c_run_nan_init(ws):
    rows = (ws / "run" / "poses.csv").read_text().splitlines()
    head, first = rows[0], rows[1].split(",")
    first[3] = "nan"
    (ws / "init.csv").write_text(head + "\n" + ",".join(first) + "\n")
    tool, argv = _run_args(ws, "--init", str(ws / "init.csv"))
    return tool, argv, ws / "init.csv"


def c_run_garbage_init(ws):
    (ws / "init.csv").write_text("frame,a,b\n0,x,y\n")
    tool, argv = _run_args(ws, "--init", str(ws / "init.csv"))
    return tool, argv, ws / "init.csv"


def c_run_output_is_a_file(ws):
    (ws / "out").write_text("mine")
    tool, argv = _run_args(ws)
    return tool, argv, ws / "out"


def c_run_output_not_empty(ws):
    (ws / "out").mkdir()
    (ws / "out" / "notes.txt").write_text("mine")
    tool, argv = _run_args(ws)
    return tool, argv, ws / "out"


def c_run_one_particle(ws):
    tool, argv = _run_args(ws)
    argv[argv.index("--particles") + 1] = "1"
    return tool, argv, "particles"


def c_run_scale_zero(ws):
    tool, argv = _run_args(ws, "--scale", "0")
    return tool, argv, "scale"


def c_run_resume_other_settings(ws):
    tool, argv = _run_args(ws, "--resume", "--seed", "5", out="run")
    return tool, argv, ws / "run" / "run.json"


def c_run_resume_broken_run_json(ws):
    (ws / "run" / "run.json").write_text("{")
    tool, argv = _run_args(ws, "--resume", out="run")
    return tool, argv, ws / "run" / "run.json"


def c_eval_missing_run(ws):
    return "track", ["eval", str(ws / "norun"), "--gt", _seq(ws)], ws / "norun"


def c_eval_missing_sequence(ws):
    return "track", ["eval", str(ws / "run"), "--gt", str(ws / "noseq")], ws / "noseq"


def c_eval_broken_run_json(ws):
    (ws / "run" / "run.json").write_text("[]")
    return "track", ["eval", str(ws / "run"), "--gt", _seq(ws)], ws / "run" / "run.json"


def c_eval_no_ground_truth(ws):
    shutil.rmtree(ws / "seq" / "gt")
    return "track", ["eval", str(ws / "run"), "--gt", _seq(ws)], ws / "seq"


def c_eval_frame_not_tracked(ws):
    return "track", ["eval", str(ws / "run"), "--gt", _seq(ws), "--frames", "0,3"], ws / "run"


def c_export_run_missing(ws):
    return "track", ["export", str(ws / "norun"), "--bvh", str(ws / "m.bvh")], ws / "norun"


def c_export_run_onto_a_folder(ws):
    (ws / "m.trc").mkdir()
    return "track", ["export", str(ws / "run"), "--trc", str(ws / "m.trc")], ws / "m.trc"


def c_export_run_broken_record(ws):
    rec = sorted((ws / "run" / "frames").glob("*.json"))[0]
    rec.write_text("{")
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh")], rec


def c_overlay_missing_run(ws):
    return "track", ["overlay", str(ws / "norun")], ws / "norun"


def c_overview_missing_sequence(ws):
    return "track", ["overview", str(ws / "noseq")], ws / "noseq"


def c_synth_missing_motion(ws):
    return "track", ["synth", "-o", str(ws / "new"), "--motion", str(ws / "nope.bvh"), "--quiet"], ws / "nope.bvh"


def c_synth_garbage_motion(ws):
    (ws / "bad.bvh").write_text("HIERARCHY\nROOT x {\n")
    return "track", ["synth", "-o", str(ws / "new"), "--motion", str(ws / "bad.bvh"), "--quiet"], ws / "bad.bvh"


def c_synth_negative_fps(ws):
    return "track", ["synth", "-o", str(ws / "new"), "--fps", "-30", "--quiet"], "fps"


def c_synth_fov_180(ws):
    return "track", ["synth", "-o", str(ws / "new"), "--fov", "180", "--quiet"], "fov"


def c_synth_zero_frames(ws):
    return "track", ["synth", "-o", str(ws / "new"), "--frames", "0", "--quiet"], "frames"


def c_synth_overwrite_a_foreign_folder(ws):
    (ws / "mine").mkdir()
    (ws / "mine" / "thesis.tex").write_text("years of work")
    return "track", ["synth", "-o", str(ws / "mine"), "--overwrite", "--frames", "2", "--quiet"], ws / "mine"


def c_synth_output_is_a_file(ws):
    (ws / "new").write_text("x")
    return "track", ["synth", "-o", str(ws / "new"), "--frames", "2", "--quiet"], ws / "new"


def c_synth_bad_body(ws):
    return "track", ["synth", "-o", str(ws / "new"), "--body", "centaur", "--quiet"], "body"


def c_synth_overwrite_with_bad_motion_keeps_the_old(ws):
    (ws / "bad.bvh").write_text("not a bvh")
    return "track", ["synth", "-o", _seq(ws), "--overwrite", "--motion", str(ws / "bad.bvh"), "--quiet"], ws / "bad.bvh"


def c_import_missing_source(ws):
    return "track", ["import", str(ws / "nosrc"), "-o", str(ws / "imp")], ws / "nosrc"


def c_import_no_calibration(ws):
    src = ws / "src"
    shutil.copytree(ws / "seq" / "images", src / "images")
    return "track", ["import", str(src), "-o", str(ws / "imp"), "--quiet"], src


def c_import_into_a_non_empty_folder(ws):
    (ws / "imp").mkdir()
    (ws / "imp" / "keep.txt").write_text("mine")
    return "track", ["import", _seq(ws), "-o", str(ws / "imp"), "--quiet"], ws / "imp"


def c_import_bad_offsets(ws):
    return "track", ["import", _seq(ws), "-o", str(ws / "imp"), "--offsets", "cam1=x", "--quiet"], "--offsets"


def c_import_truncated_frame(ws):
    src = ws / "src"
    shutil.copytree(ws / "seq" / "images", src / "images")
    for f in ("intri.yml", "extri.yml"):
        shutil.copy(ws / "seq" / f, src / f)
    img = sorted((src / "images" / "cam2").iterdir())[1]
    truncate(img)
    return "track", ["import", str(src), "-o", str(ws / "imp"), "--quiet"], img


def c_retarget_missing_bvh(ws):
    return "track", ["retarget", str(ws / "nope.bvh"), "-o", str(ws / "r")], ws / "nope.bvh"


def c_retarget_garbage_bvh(ws):
    (ws / "bad.bvh").write_bytes(b"\xff\xfe garbage")
    return "track", ["retarget", str(ws / "bad.bvh"), "-o", str(ws / "r")], ws / "bad.bvh"


def c_run_template_is_a_folder(ws):
    (ws / "tdir.npz").mkdir()
    tool, argv = _run_args(ws)
    argv[argv.index("--template") + 1] = str(ws / "tdir.npz")
    return tool, argv, ws / "tdir.npz"


def c_run_missing_background(ws):
    bg = sorted((ws / "seq" / "background").iterdir())[2]
    bg.unlink()
    tool, argv = _run_args(ws)
    return tool, argv, bg


def c_run_no_camera_given(ws):
    tool, argv = _run_args(ws, "--cameras", ",")
    return tool, argv, ws / "seq"


def c_export_run_without_frames(ws):
    for rec in (ws / "run" / "frames").iterdir():
        rec.unlink()
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh")], ws / "run"


def c_synth_zero_size(ws):
    return "track", ["synth", "-o", str(ws / "new"), "--size", "0x0", "--quiet"], "size"


def c_build_output_not_npz(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.txt")], ws / "t.txt"


# --- found by a fault hunt (eighth session): outputs over inputs, hangs, silent wrong results ---
def c_export_bvh_over_the_runs_poses(ws):
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "run" / "poses.csv")], "poses.csv"


def c_export_glb_over_the_template(ws):
    return "track", ["export", str(ws / "run"), "--template", _tpl(ws), "--glb", _tpl(ws)], "subject.npz"


def c_recon_export_over_the_template(ws):
    return "recon", ["export", _tpl(ws), "--obj", _tpl(ws)], "subject.npz"


def c_check_report_over_the_template(ws):
    return "recon", ["check", _tpl(ws), "-o", _tpl(ws)], "subject.npz"


def c_overlay_video_over_a_run_file(ws):
    return "track", ["overlay", str(ws / "run"), "--video", str(ws / "run" / "poses.csv")], "poses.csv"


def _grey(path: Path) -> None:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    path.unlink()
    cv2.imwrite(str(path), img)


def c_info_last_image_of_another_size(ws):
    import cv2
    import numpy as np

    img = sorted((ws / "seq" / "images" / "cam2").iterdir())[-1]
    cv2.imwrite(str(img), np.zeros((100, 120, 3), np.uint8))
    return "track", ["info", _seq(ws)], img


def c_run_greyscale_background(ws):
    _grey(ws / "seq" / "background" / "cam3.png")
    tool, argv = _run_args(ws)
    return tool, argv, ws / "seq" / "background" / "cam3.png"


def c_info_greyscale_tpose(ws):
    _grey(ws / "seq" / "tpose" / "cam2.png")
    return "track", ["info", _seq(ws)], ws / "seq" / "tpose" / "cam2.png"


def c_build_greyscale_background(ws):
    _grey(ws / "seq" / "background" / "cam1.png")
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz")], "cam1.png"


def c_import_greyscale_background(ws):
    src = ws / "src"
    shutil.copytree(ws / "seq" / "images", src / "images")
    shutil.copytree(ws / "seq" / "background", src / "background")
    for f in ("intri.yml", "extri.yml"):
        shutil.copy(ws / "seq" / f, src / f)
    _grey(src / "background" / "cam4.png")
    return "track", ["import", str(src), "-o", str(ws / "imp"), "--quiet"], src / "background" / "cam4.png"


def c_run_more_frames_than_remain(ws):
    tool, argv = _run_args(ws, "--start", "2")
    argv[argv.index("--frames") + 1] = "5"
    return tool, argv, "seq"


def c_overlay_into_another_sequences_frames(ws):
    shutil.copytree(ws / "seq", ws / "other")
    return "track", ["overlay", str(ws / "run"), "--dest", str(ws / "other" / "images" / "cam1")], "cam1"


def _batch_manifest(ws, take='sequence = "seq"\nsubject = "s"'):
    path = ws / "batch.toml"
    path.write_text(f'[subjects.s]\ntemplate = "subject.npz"\n\n[[takes]]\n{take}\n')
    return path


def c_batch_missing_manifest(ws):
    return "track", ["batch", str(ws / "none.toml"), "-o", str(ws / "b")], "none.toml"


def c_batch_manifest_names_no_subject(ws):
    m = _batch_manifest(ws, 'sequence = "seq"\nsubject = "nobody"')
    return "track", ["batch", str(m), "-o", str(ws / "b")], m


def c_batch_manifest_missing_sequence(ws):
    m = _batch_manifest(ws, 'sequence = "noseq"\nsubject = "s"')
    return "track", ["batch", str(m), "-o", str(ws / "b")], "noseq"


def c_batch_frames_past_the_end(ws):
    m = _batch_manifest(ws, 'sequence = "seq"\nsubject = "s"\nframes = 99')
    return "track", ["batch", str(m), "-o", str(ws / "b")], m


def c_batch_overlap_not_below_chunk(ws):
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "b"), "--chunk", "4", "--overlap", "4"], "command line"


def c_batch_output_inside_its_sequence(ws):
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "seq" / "images" / "b")], "b"


def c_batch_into_a_folder_that_is_no_batch(ws):
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "run")], "run"


def _init_csv(ws, rows):
    lines = (ws / "run" / "poses.csv").read_text().splitlines()
    (ws / "init.csv").write_text("\n".join([lines[0]] + [",".join([f] + lines[1].split(",")[1:]) for f in rows]) + "\n")
    return ws / "init.csv"


def c_run_init_with_a_frame_twice(ws):
    tool, argv = _run_args(ws, "--init", str(_init_csv(ws, ["0", "0"])))
    return tool, argv, "init.csv"


def c_run_init_with_a_fractional_frame(ws):
    tool, argv = _run_args(ws, "--init", str(_init_csv(ws, ["0.5"])))
    return tool, argv, "init.csv"


def c_run_resume_with_a_stray_record(ws):
    rec = json.loads((ws / "run" / "frames" / "000000.json").read_text())
    rec["frame"] = 3
    (ws / "run" / "frames" / "000003.json").write_text(json.dumps(rec))
    argv = ["run", _seq(ws), "--template", _tpl(ws), "-o", str(ws / "run"), "--frames", "1", "--particles", "20",
            "--layers", "2", "--config", str(ws / "quick.json"), "--quiet", "--resume"]
    return "track", argv, "000003.json"


def c_export_run_with_a_stray_record(ws):
    rec = json.loads((ws / "run" / "frames" / "000000.json").read_text())
    rec["frame"] = 50
    (ws / "run" / "frames" / "000050.json").write_text(json.dumps(rec))
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh")], "000050.json"


def c_run_resume_without_run_json(ws):
    (ws / "run" / "run.json").unlink()
    argv = ["run", _seq(ws), "--template", _tpl(ws), "-o", str(ws / "run"), "--frames", "1", "--particles", "20",
            "--layers", "2", "--config", str(ws / "quick.json"), "--quiet", "--resume"]
    return "track", argv, "run"


def c_run_scale_too_small(ws):
    tool, argv = _run_args(ws, "--scale", "0.001")
    return tool, argv, "command line"


def c_run_config_sigma0_huge(ws):
    return _bad_config(ws, json.dumps({"sigma0": {"root_tx": 1e308}}))


def c_run_config_render_faces_tiny(ws):
    return _bad_config(ws, json.dumps({"render_faces": 10}))


def c_run_config_chunk_zero(ws):
    return _bad_config(ws, json.dumps({"chunk": 0}))


def _edit_K(ws, index, value):
    import re

    path = ws / "seq" / "intri.yml"
    text = path.read_text()
    m = re.search(r"(K_cam2: !!opencv-matrix\s+rows: 3\s+cols: 3\s+dt: d\s+data: \[)([^\]]*)\]", text)
    assert m, "the test's calibration has no K_cam2 matrix"
    vals = [v.strip() for v in m.group(2).split(",")]
    vals[index] = value
    path.write_text(text[:m.start()] + m.group(1) + ", ".join(vals) + "]" + text[m.end():])
    return path


def c_info_huge_vertical_focal_length(ws):
    return "track", ["info", _seq(ws)], _edit_K(ws, 4, "10000000.")


def c_info_principal_point_far_outside(ws):
    return "track", ["info", _seq(ws)], _edit_K(ws, 2, "1000000.")


def c_info_fps_of_no_camera(ws):
    edit_json(ws / "seq" / "meta.json", fps=1e-9)
    return "track", ["info", _seq(ws)], ws / "seq" / "meta.json"


def c_info_nan_in_ground_truth(ws):
    path = ws / "seq" / "gt" / "joints.csv"
    lines = path.read_text().splitlines()
    cells = lines[2].split(",")
    cells[5] = "nan"
    lines[2] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    return "track", ["info", _seq(ws)], path


def c_retarget_bvh_with_fewer_frames_said_than_held(ws):
    bvh = ws / "run" / "motion.bvh"
    text = bvh.read_text()                      # one frame said, two held
    (ws / "short.bvh").write_text(text + text.splitlines()[-1] + "\n")
    return "track", ["retarget", str(ws / "short.bvh"), "-o", str(ws / "r.bvh")], "short.bvh"


def c_retarget_bvh_frame_time_of_no_camera(ws):
    text = (ws / "run" / "motion.bvh").read_text()
    import re

    (ws / "fast.bvh").write_text(re.sub(r"Frame Time: \S+", "Frame Time: 1e-9", text))
    return "track", ["retarget", str(ws / "fast.bvh"), "-o", str(ws / "r.bvh")], "fast.bvh"


def c_export_template_two_formats_one_path(ws):
    return "recon", ["export", _tpl(ws), "--ply", str(ws / "same"), "--glb", str(ws / "same")], "same"


def c_export_template_ply_onto_the_obj_texture(ws):
    return "recon", ["export", _tpl(ws), "--obj", str(ws / "k.obj"), "--ply", str(ws / "k_texture.png")], "k_texture.png"


def c_export_run_two_formats_one_path(ws):
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "o"), "--trc", str(ws / "o")], "o"


def c_overlay_video_not_mp4(ws):
    return "track", ["overlay", str(ws / "run"), "--video", str(ws / "x.gif")], "x.gif"


def c_import_gap_in_frame_numbers(ws):
    src = ws / "src"
    shutil.copytree(ws / "seq" / "images", src / "images")
    for f in ("intri.yml", "extri.yml"):
        shutil.copy(ws / "seq" / f, src / f)
    sorted((src / "images" / "cam2").iterdir())[1].unlink()
    return "track", ["import", str(src), "-o", str(ws / "imp"), "--quiet"], "cam2"


def c_eval_into_a_users_folder(ws):
    (ws / "mine").mkdir()
    (ws / "mine" / "summary.json").write_text('{"my": "notes"}')
    return "track", ["eval", str(ws / "run"), "--gt", _seq(ws), "--dest", str(ws / "mine")], "mine"


def c_overlay_into_a_users_folder(ws):
    (ws / "mine").mkdir()
    (ws / "mine" / "quality.png").write_bytes(b"my picture")
    return "track", ["overlay", str(ws / "run"), "--dest", str(ws / "mine")], "mine"


def c_batch_garbage_template(ws):
    (ws / "subject.npz").write_bytes(b"not a template")
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "b")], "subject.npz"


def c_batch_subject_name_leaves_the_output(ws):
    path = ws / "batch.toml"
    path.write_text('[subjects."../../escaped"]\ncapture = "seq"\n\n[[takes]]\nsequence = "seq"\nsubject = "../../escaped"\n')
    return "track", ["batch", str(path), "-o", str(ws / "b")], path


def c_batch_threads_over_workers(ws):
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "b"), "--workers", "1", "--threads", "2"], "command line"


def c_batch_a_camera_twice(ws):
    m = _batch_manifest(ws, 'sequence = "seq"\nsubject = "s"\ncameras = ["cam1", "cam1"]')
    return "track", ["batch", str(m), "-o", str(ws / "b")], m


def c_batch_subjects_not_a_table(ws):
    path = ws / "batch.toml"
    path.write_text('subjects = "x"\n\n[[takes]]\nsequence = "seq"\nsubject = "s"\n')
    return "track", ["batch", str(path), "-o", str(ws / "b")], path


def c_batch_init_without_the_start_row(ws):
    m = _batch_manifest(ws, 'sequence = "seq"\nsubject = "s"\nstart = 2\ninit = "init.csv"')
    _init_csv(ws, ["0", "1"])
    return "track", ["batch", str(m), "-o", str(ws / "b")], "init.csv"


def _xcp(ws, edit=lambda s: s):
    import numpy as np
    from scipy.spatial.transform import Rotation

    from recon.calibration import read_any

    rows = []
    for c in read_any(ws / "seq"):
        q = " ".join(str(float(v)) for v in Rotation.from_matrix(np.asarray(c.R)).as_quat())
        rows.append(f'<Camera DEVICEID="{c.name}" SENSOR_SIZE="{c.width} {c.height}" PIXEL_ASPECT_RATIO="1">'
                    f'<KeyFrames><KeyFrame FOCAL_LENGTH="{float(c.K[0, 0])}" PRINCIPAL_POINT="{float(c.K[0, 2])} '
                    f'{float(c.K[1, 2])}" ORIENTATION="{q}" POSITION="{" ".join(str(float(v)) for v in c.centre)}"/>'
                    "</KeyFrames></Camera>")
    path = ws / "vicon.xcp"
    path.write_text(edit("<Cameras>" + "\n".join(rows) + "</Cameras>"))
    return path


def c_calib_xcp_camera_name_with_a_dot(ws):
    path = _xcp(ws, lambda s: s.replace('DEVICEID="cam2"', 'DEVICEID="cam.2"'))
    return "recon", ["calib", str(path), "-o", str(ws / "cal")], path


def c_calib_xcp_empty_focal_length(ws):
    import re

    path = _xcp(ws, lambda s: re.sub(r'FOCAL_LENGTH="[^"]*"', 'FOCAL_LENGTH=""', s, count=1))
    return "recon", ["calib", str(path), "-o", str(ws / "cal")], path


def c_calib_middlebury_focal_length_of_no_lens(ws):
    path = ws / "scene_par.txt"
    img = first_image(ws)
    shutil.copy(img, ws / "cam0.jpg")
    row = ["cam0.jpg"] + [str(v) for v in (0.05, 0, 80, 0, 0.05, 60, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 2)]
    path.write_text("1\n" + " ".join(row) + "\n")
    return "recon", ["calib", str(path), "-o", str(ws / "cal")], path


def _bad_ply(ws, vertices, faces):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
             "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(str(v) for v in p) for p in vertices] + [f"3 {a} {b} {c}" for a, b, c in faces]
    (ws / "hull.ply").write_text("\n".join(lines) + "\n")
    return ws / "hull.ply"


def c_check_hull_face_out_of_range(ws):
    path = _bad_ply(ws, [(0, 0, 0), (100, 0, 0), (0, 100, 0)], [(0, 1, 7)])
    return "recon", ["check", _tpl(ws), "--hull", str(path)], path


def c_check_hull_nan_vertex(ws):
    path = _bad_ply(ws, [(0, 0, 0), ("nan", 0, 0), (0, 100, 0)], [(0, 1, 2)])
    return "recon", ["check", _tpl(ws), "--hull", str(path)], path


def c_batch_ray_address_nobody_answers(ws):
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "b"), "--ray", "127.0.0.1:1"], "command line"


def c_batch_chunks_without_overlap(ws):
    m = _batch_manifest(ws)
    return "track", ["batch", str(m), "-o", str(ws / "b"), "--chunk", "2", "--overlap", "0"], "command line"


def c_batch_frame_given_with_a_template(ws):
    path = ws / "batch.toml"
    path.write_text('[subjects.s]\ntemplate = "subject.npz"\nframe = 1\n\n[[takes]]\nsequence = "seq"\nsubject = "s"\n')
    return "track", ["batch", str(path), "-o", str(ws / "b")], path


def c_batch_chunk_starts_on_a_broken_frame(ws):
    img = sorted((ws / "seq" / "images" / "cam2").iterdir())[1]
    truncate(img)
    m = _batch_manifest(ws, 'sequence = "seq"\nsubject = "s"\ninit = "init.csv"')
    _init_csv(ws, ["0", "1", "2", "3"])
    return "track", ["batch", str(m), "-o", str(ws / "b"), "--chunk", "2", "--overlap", "1"], img


def c_calib_onto_its_own_source(ws):
    return "recon", ["calib", _seq(ws), "-o", _seq(ws), "--up=-y"], "intri.yml"


def c_overview_onto_meta_json(ws):
    return "track", ["overview", _seq(ws), "-o", str(ws / "seq" / "meta.json")], "meta.json"


def c_overview_frame_negative(ws):
    return "track", ["overview", _seq(ws), "--frame", "-1"], "seq"


def c_meta_a_billion_frames(ws):
    edit_json(ws / "seq" / "meta.json", frames=10 ** 9)      # once hung, counting the missing frames
    return "track", ["info", _seq(ws)], "cam1"


def c_meta_fractional_frames(ws):
    edit_json(ws / "seq" / "meta.json", frames=2.7)
    return "track", ["info", _seq(ws)], "meta.json"


def c_extri_nan_translation(ws):
    p = ws / "seq" / "extri.yml"
    lines = p.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("T_"))
    j = next(k for k in range(i, len(lines)) if "data:" in lines[k])
    lines[j] = lines[j].replace("[", "[ .nan, ", 1)
    lines[j] = ", ".join(lines[j].split(", ")[:1] + lines[j].split(", ")[2:])
    p.write_text("\n".join(lines) + "\n")
    return "track", ["info", _seq(ws)], "extri.yml"


def c_intri_focal_length_absurd(ws):
    p = ws / "seq" / "intri.yml"
    lines = p.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("K_"))
    j = next(k for k in range(i, len(lines)) if "data:" in lines[k])
    head, vals = lines[j].split("[", 1)
    nums = vals.rstrip("] ").split(",")
    nums[0] = " 1.0e+12"
    lines[j] = head + "[" + ",".join(nums) + " ]"
    p.write_text("\n".join(lines) + "\n")
    return "track", ["info", _seq(ws)], "intri.yml"


def _edited_template(ws, **arrays):
    import numpy as np

    z = dict(np.load(ws / "subject.npz", allow_pickle=False))
    z.update(arrays)
    np.savez(ws / "edited.npz", **z)
    return str(ws / "edited.npz")


def c_template_nan_vertex(ws):
    import numpy as np

    v = np.load(ws / "subject.npz")["vertices"].copy()
    v[5, 1] = np.nan
    return "recon", ["info", _edited_template(ws, vertices=v)], "edited.npz"


def c_template_colours_out_of_range(ws):
    import numpy as np

    c = np.load(ws / "subject.npz")["colors"].astype(np.float64) * 1000.0
    return "recon", ["export", _edited_template(ws, colors=c), "--ply", str(ws / "t.ply")], "edited.npz"


def c_record_pose_nan(ws):
    rec = ws / "run" / "frames" / "000000.json"
    d = json.loads(rec.read_text())
    d["pose"][3] = float("nan")
    rec.write_text(json.dumps(d))
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh")], "000000.json"


def c_record_of_another_frame(ws):
    rec = ws / "run" / "frames" / "000000.json"
    edit_json(rec, frame=1)
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh")], "000000.json"


def c_record_short_pose(ws):
    rec = ws / "run" / "frames" / "000000.json"
    d = json.loads(rec.read_text())
    d["pose"] = d["pose"][:20]
    rec.write_text(json.dumps(d))
    return "track", ["eval", str(ws / "run"), "--gt", _seq(ws)], "000000.json"


def c_run_json_edited(ws):
    edit_json(ws / "run" / "run.json", cameras=["cam9"])
    return "track", ["overlay", str(ws / "run")], "run.json"


def c_eval_against_another_take(ws):
    shutil.copytree(ws / "seq", ws / "seq2")
    img = sorted((ws / "seq2" / "images" / "cam1").iterdir())[0]
    data = bytearray(img.read_bytes())
    data[len(data) // 2] ^= 0xFF                        # the same cameras and length, another first frame
    img.write_bytes(bytes(data))
    return "track", ["eval", str(ws / "run"), "--gt", str(ws / "seq2")], "seq2"


def c_resume_with_a_truncated_particle_file(ws):
    truncate(ws / "run" / "frames" / "000000.npz")
    argv = ["run", _seq(ws), "--template", _tpl(ws), "-o", str(ws / "run"), "--frames", "1", "--particles", "20",
            "--layers", "2", "--config", str(ws / "quick.json"), "--quiet", "--resume"]
    return "track", argv, "000000.npz"


def c_run_a_hundred_million_particles(ws):
    tool, argv = _run_args(ws, "--particles", "100000000")
    argv[argv.index("--particles") + 1] = "100000000"
    return tool, argv, "command line"


def c_run_scale_nan(ws):
    tool, argv = _run_args(ws, "--scale", "nan")
    return tool, argv, "command line"


def c_run_seed_negative(ws):
    tool, argv = _run_args(ws, "--seed", "-1")
    return tool, argv, "command line"


def c_run_a_camera_twice(ws):
    tool, argv = _run_args(ws, "--cameras", "cam1,cam1")
    return tool, argv, "seq"


def c_export_fps_nan(ws):
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh"), "--fps", "nan"], "run"


def c_export_fps_zero(ws):
    return "track", ["export", str(ws / "run"), "--bvh", str(ws / "m.bvh"), "--fps", "0"], "run"


def c_export_empty_file_name(ws):
    return "track", ["export", str(ws / "run"), "--bvh", ""], "run"


def _bvh_with(ws, edit):
    text = (ws / "run" / "motion.bvh").read_text()
    head, motion = text.split("MOTION", 1)
    (ws / "clip.bvh").write_text(head + "MOTION" + edit(motion))
    return str(ws / "clip.bvh")


def c_retarget_bvh_with_nan(ws):
    def nan_in_first_row(motion):
        lines = motion.splitlines()
        k = next(i for i, ln in enumerate(lines) if ln.strip() and ln.split()[0][0] in "-0123456789")
        vals = lines[k].split()
        vals[4] = "nan"
        lines[k] = " ".join(vals)
        return "\n".join(lines) + "\n"
    return "track", ["retarget", _bvh_with(ws, nan_in_first_row), "-o", str(ws / "r.bvh")], "clip.bvh"


def c_retarget_bvh_without_frames(ws):
    def no_frames(motion):
        lines = motion.splitlines()
        k = next(i for i, ln in enumerate(lines) if ln.startswith("Frames:"))
        return "\n".join(lines[:k] + ["Frames: 0"] + [ln for ln in lines[k + 1:] if ln.startswith("Frame Time")]) + "\n"
    return "track", ["retarget", _bvh_with(ws, no_frames), "-o", str(ws / "r.bvh")], "clip.bvh"


def c_build_photo_threshold_nan(ws):
    return "recon", ["build", _seq(ws), "-o", str(ws / "t.npz"), "--photo-threshold", "nan"], "t.npz"


def c_hull_threshold_out_of_range(ws):
    return "recon", ["hull", _seq(ws), "-o", str(ws / "h"), "--threshold", "5"], "h"


def c_meta_calibration_units_wrong(ws):
    edit_json(ws / "seq" / "meta.json", calibration_units="mm")      # the message says where to mend it
    return "track", ["info", _seq(ws)], "extri.yml"


def c_retarget_over_its_own_input(ws):          # (a second hunt)
    return "track", ["retarget", str(ws / "run" / "motion.bvh"), "-o", str(ws / "run" / "motion.bvh")], "motion.bvh"


def c_retarget_onto_a_run_file(ws):
    return "track", ["retarget", str(ws / "run" / "motion.bvh"), "-o", str(ws / "run" / "poses.csv")], "poses.csv"


def c_retarget_fps_zero(ws):
    return "track", ["retarget", str(ws / "run" / "motion.bvh"), "-o", str(ws / "r.bvh"), "--fps", "0"], "command line"


def c_retarget_start_past_the_end(ws):
    return "track", ["retarget", str(ws / "run" / "motion.bvh"), "-o", str(ws / "r.bvh"), "--start", "100"], "motion.bvh"


def c_eval_with_another_template(ws):
    import numpy as np

    z = dict(np.load(ws / "subject.npz", allow_pickle=False))
    z["vertices"] = z["vertices"] * 1.01
    np.savez(ws / "other.npz", **z)
    return "track", ["eval", str(ws / "run"), "--gt", _seq(ws), "--template", str(ws / "other.npz")], "other.npz"


def c_hull_more_views_than_cameras(ws):
    return "recon", ["hull", _seq(ws), "-o", str(ws / "h"), "--min-views", "99"], "seq"


CASES = {name[2:]: f for name, f in sorted(globals().items()) if name.startswith("c_") and callable(f)}


def test_the_suite_has_sixty_kinds_of_fault():
    assert len(CASES) >= 60, len(CASES)


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_fault_is_refused_naming_its_file_and_nothing_changes(case, pristine, tmp_path, capsys):
    ws = tmp_path / "ws"
    shutil.copytree(pristine, ws, symlinks=True)
    tool, argv, named = CASES[case](ws)
    before = snapshot(ws)
    capsys.readouterr()
    code = (recon_main if tool == "recon" else track_main)(argv)
    err = capsys.readouterr().err
    assert code == 2, (case, code, err[-2000:])
    assert "Traceback" not in err, err[-2000:]
    line = next((ln for ln in err.splitlines() if ln.startswith((f"{tool}: error: ", "error: "))), None)
    assert line is not None, err[-2000:]
    assert Path(named).name in line, (case, line)
    after = snapshot(ws)
    assert after == before, {k: (before.get(k), after.get(k)) for k in set(before) | set(after)
                             if before.get(k) != after.get(k)}


def test_a_frame_of_a_folder_that_is_not_a_sequence_is_refused_by_name(tmp_path):
    """``load_capture(..., frame=K)`` on a Middlebury folder (no sequence to take a frame from),
    with or without a choice of views: an InputError naming the folder (it was a NameError with
    views)."""
    import numpy as np

    from recon.capture import load_capture
    from recon.errors import InputError
    from recon.fileio import write_image

    mb = tmp_path / "mb"
    mb.mkdir()
    row = ["cam0.png"] + [str(v) for v in (500, 0, 160, 0, 500, 120, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 2)]
    (mb / "scene_par.txt").write_text("1\n" + " ".join(row) + "\n")
    img = np.zeros((240, 320, 3), np.uint8)
    img[60:180, 120:200] = 200                                     # a subject on black, as Middlebury's are
    write_image(mb / "cam0.png", img)
    assert len(load_capture(mb).cameras) == 1                      # a good capture without a frame
    for views in (None, ["cam0"]):
        with pytest.raises(InputError) as e:
            load_capture(mb, views=views, frame=0)
        assert "--frame needs a sequence folder" in str(e.value) and "mb" in str(e.value)


def test_a_moved_workspace_resumes(pristine, tmp_path, capsys):
    """The resume digest holds the inputs' contents, not where they lie: the sequence, template and
    run moved together to another folder resume (nothing tracked again), and the run's record
    of its settings still passes the tamper check."""
    ws = tmp_path / "moved"
    shutil.copytree(pristine, ws, symlinks=True)
    before = (ws / "run" / "frames" / "000000.json").read_bytes()
    argv = ["run", _seq(ws), "--template", _tpl(ws), "-o", str(ws / "run"), "--frames", "1", "--particles", "20",
            "--layers", "2", "--config", str(ws / "quick.json"), "--quiet", "--resume"]
    assert track_main(argv) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames_tracked"] == 0
    assert (ws / "run" / "frames" / "000000.json").read_bytes() == before
