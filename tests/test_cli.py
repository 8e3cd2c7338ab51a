import json
import subprocess
import sys

import numpy as np
import pytest

from recon.cli import main as recon_main
from track.cli import main as track_main

from conftest import shared


def test_console_scripts_have_help():
    for mod in ("recon.cli", "track.cli"):
        r = subprocess.run([sys.executable, "-m", mod, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage" in r.stdout


def test_recon_export_and_info(tmp_path, capsys):
    assert recon_main(["export", "default", "--ply", str(tmp_path / "t.ply"), "--glb", str(tmp_path / "t.glb")]) == 0
    assert (tmp_path / "t.ply").stat().st_size > 10000 and (tmp_path / "t.glb").stat().st_size > 10000
    capsys.readouterr()
    assert recon_main(["info", "default"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["watertight"] and 6000 <= info["faces"] <= 10000
    assert recon_main(["dofs"]) == 0
    assert capsys.readouterr().out.count("| rad |") == 22


def test_recon_calib_converts_middlebury(tmp_path, capsys):
    par = shared("middlebury", "templeSparseRing", "templeSR_par.txt")
    assert recon_main(["calib", str(par), "-o", str(tmp_path)]) == 0
    from recon.calibration import read_easymocap, read_middlebury

    a = read_middlebury(par)
    b = read_easymocap(tmp_path / "intri.yml", tmp_path / "extri.yml")
    assert len(a) == len(b) == 16
    assert max(np.abs(x.P - y.P).max() for x, y in zip(a, b)) < 1e-6


def test_bad_input_gives_clear_error_and_exit_code(tmp_path, capsys):
    (tmp_path / "nothing").mkdir()
    assert track_main(["info", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "meta.json" in err and "error" in err
    assert recon_main(["info", str(tmp_path / "absent.npz")]) == 2
    assert "absent.npz: template file is missing" in capsys.readouterr().err
    assert track_main(["synth", "-o", str(tmp_path / "s"), "--motion", str(tmp_path / "no.bvh")]) == 2
    assert "no.bvh" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()  # nothing half-written


def test_track_overview_and_info(synth_seq, tmp_path, capsys):
    root, cfg = synth_seq
    out = tmp_path / "ov.png"
    assert track_main(["overview", str(root), "-o", str(out)]) == 0
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (2 * cfg.height, 2 * cfg.width, 3)
    assert track_main(["info", str(root)]) == 0
    info = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert info["frames"] == cfg.frames and info["ground_truth"]["joints"]


def test_track_retarget_writes_bvh(tmp_path, capsys):
    clip = shared("cmu-mocap", "131_02.bvh")
    assert track_main(["retarget", str(clip), "-o", str(tmp_path / "m.bvh"), "--fps", "30", "--frames", "10",
                       "--start", "2", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["frames"] == 10 and res["rms_mm_mean"] < 15
    from track.bvh_poses import read_poses
    from track.posefile import read_poses as read_csv

    p, _, fps = read_poses(tmp_path / "m.bvh")
    f, q = read_csv(tmp_path / "m.poses.csv")
    assert np.abs(p - q).max() < 1e-6 and fps == pytest.approx(30, rel=1e-3)


def test_sigterm_stops_a_command_like_ctrl_c(tmp_path):
    """SIGTERM ends a command with the interrupted message and exit 130 (not a silent kill), and
    the numba threading layer is chosen without the TBB warning."""
    import signal
    import time

    script = (
        "import argparse, sys, time\n"
        "from recon.cli import run\n"
        "p = argparse.ArgumentParser()\n"
        "def slow(a):\n"
        "    print('started', flush=True)\n"
        "    time.sleep(60)\n"
        "p.set_defaults(func=slow)\n"
        "sys.exit(run([], p, 'track'))\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err


def test_track_info_names_empty_and_truncated_frames(synth_seq, tmp_path, capsys):
    import shutil

    root, _ = synth_seq
    seq = tmp_path / "seq"
    shutil.copytree(root, seq)
    assert track_main(["info", str(seq)]) == 0
    assert json.loads(capsys.readouterr().out)["bad_images"] == 0
    jpg = seq / "images" / "cam1" / "000001.jpg"
    jpg.write_bytes(jpg.read_bytes()[:3000])
    (seq / "images" / "cam3" / "000002.jpg").write_bytes(b"")
    assert track_main(["info", str(seq)]) == 2
    cap = capsys.readouterr()
    assert json.loads(cap.out)["bad_images"] == 2
    assert "000001.jpg: image file is truncated" in cap.err and "000002.jpg: image file is empty" in cap.err


def test_recon_hull_through_the_command_line(synth_seq, tmp_path, capsys):
    """`recon hull` with its defaults (every view must see a voxel) and with --min-views 3: a hull
    that holds the true body (volume above the true mesh's, below 2.5 times it), fits every view's
    silhouette, and is no smaller when fewer views need to see a voxel (here all four see the
    body, so it is the same hull)."""
    from recon.template import load

    root, _ = synth_seq
    true_volume = load(root / "gt" / "subject.npz").to_trimesh().volume           # mm^3
    reports = {}
    for name, extra in (("all", []), ("three", ["--min-views", "3"])):
        out = tmp_path / name
        assert recon_main(["hull", str(root), "-o", str(out), "--quiet"] + extra) == 0, capsys.readouterr().err
        reports[name] = json.loads((out / "hull.json").read_text())
        assert (out / "hull.ply").stat().st_size > 0 and (out / "voxels.ply").stat().st_size > 0
    assert true_volume < reports["all"]["volume_mm3"] < 2.5 * true_volume, (true_volume, reports["all"]["volume_mm3"])
    assert min(reports["all"]["silhouette_iou"].values()) > 0.9
    assert reports["three"]["volume_mm3"] >= reports["all"]["volume_mm3"]


def test_the_progress_convention(capsys):
    """``teller`` prints one prefixed line per message to stderr, nothing when quiet; ``counter``
    drives one bar to the total it is given and closes it."""
    from recon.progress import counter, teller

    teller("track import")("cam1: 4 frames")
    teller(quiet=True)("not shown")
    with counter("retarget", unit="frame") as progress:
        for k in range(1, 6):
            progress(k, 5)
    err = capsys.readouterr().err
    assert err.splitlines()[0] == "track import: cam1: 4 frames" and "not shown" not in err
    assert "retarget" in err and "5/5" in err
    with counter("quiet", quiet=True) as progress:
        progress(1, 2)
    assert capsys.readouterr().err == ""
