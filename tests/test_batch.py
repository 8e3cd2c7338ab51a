"""`track batch`: the manifest, chunk planning and stitching, and the Ray batch against serial runs
(with a worker killed mid-take)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from recon.errors import InputError
from track.chunks import plan_chunks, seam, stitch

from conftest import ROOT

TINY = {"particles": 60, "layers": 3}


def test_chunks_cover_the_take_with_their_overlaps():
    assert plan_chunks(0, 100, None, 10) == [range(0, 100)]
    assert plan_chunks(0, 100, 100, 10) == [range(0, 100)]
    assert plan_chunks(5, 105, 40, 10) == [range(5, 45), range(35, 85), range(75, 105)]
    # a last piece no longer than the overlap goes to the chunk before it
    assert plan_chunks(0, 85, 40, 10) == [range(0, 40), range(30, 85)]
    with pytest.raises(ValueError):
        plan_chunks(0, 100, 10, 10)


def _records(frames, offset_mm):
    from recon.generic import default_template

    t = default_template()
    pose = t.skeleton.rest_pose()
    out = []
    for f in frames:
        p = pose.copy()
        p[0] += offset_mm(f)             # the root's x: every joint moves with it
        out.append({"frame": f, "pose": p.tolist(), "joints": t.skeleton.joint_centres(p[None])[0].tolist()})
    return out


def test_a_seam_switches_where_the_chunks_agree_best_and_the_stitch_follows_it(tmp_path):
    from recon.generic import default_template
    from track import posefile
    from track.records import write_record

    a = _records(range(0, 10), lambda f: 0.0)
    b = _records(range(6, 16), lambda f: {6: 30.0, 7: 5.0, 8: 12.0, 9: 20.0}.get(f, 1000.0))
    s = seam(a, b)
    assert s["frames"] == [6, 7, 8, 9] and s["switch"] == 7
    assert s["agreement_mm"] == pytest.approx([30.0, 5.0, 12.0, 20.0], abs=0.01) and not s["disagree"]
    far = seam(a, _records(range(6, 16), lambda f: 80.0))
    assert far["disagree"] and far["best_mm"] == pytest.approx(80.0, abs=0.01)
    dirs = [tmp_path / "c0", tmp_path / "c1"]
    for d, recs in zip(dirs, (a, b)):
        for r in recs:
            write_record(d, r)
    seams = stitch(dirs, tmp_path / "take", default_template(), 30.0)
    assert seams[0]["switch"] == 7
    frames, poses = posefile.read_poses(tmp_path / "take" / "poses.csv")
    assert list(frames) == list(range(16))
    x = poses[:, 0]
    assert np.allclose(x[:7], 0.0) and np.isclose(x[7], 5.0) and np.allclose(x[10:], 1000.0)
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "take" / "frames").iterdir()}
    stitch(dirs, tmp_path / "take", default_template(), 30.0)        # again: no record rewritten
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "take" / "frames").iterdir()} == before
    # a frame the chosen chunk skipped and the other tracked comes from the other
    write_record(dirs[1], {"frame": 8, "skipped": "unreadable", "pose": b[2]["pose"]})
    stitch(dirs, tmp_path / "take2", default_template(), 30.0)
    frames, poses = posefile.read_poses(tmp_path / "take2" / "poses.csv")
    assert np.isclose(poses[8, 0], 0.0)


@pytest.fixture(scope="module")
def batch_ws(tmp_path_factory, built):
    """A 16-frame three-camera sequence, the built template and a tracker config for tiny runs."""
    from track.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("batch")
    synthesize(SynthConfig(frames=16, cameras=3, width=160, height=120, seed=5), root / "seq", progress=False)
    (root / "quick.json").write_text(json.dumps({"refine_iterations": 0, "polish_iterations": 0}))
    return root, Path(built[1])


def _manifest(ws: Path, template: Path, takes: list[dict], name="m.toml") -> Path:
    lines = ["[settings]", *(f"{k} = {v}" for k, v in TINY.items()), 'config = "quick.json"', "",
             "[subjects.s]", f'template = "{template}"', ""]
    for t in takes:
        lines += ["[[takes]]", 'sequence = "seq"', 'subject = "s"', *(f"{k} = {json.dumps(v)}" for k, v in t.items()), ""]
    path = ws / name
    path.write_text("\n".join(lines))
    return path


def test_a_manifest_is_checked_before_anything_runs(batch_ws, tmp_path):
    from track.manifest import read_manifest

    ws, tpl = batch_ws
    m = read_manifest(_manifest(ws, tpl, [{"name": "a"}, {"name": "b", "seed": 2, "frames": 5, "start": 3}]))
    assert [(t.name, t.start, t.stop, t.seed, t.config.particles) for t in m.takes] == [("a", 0, 16, 0, 60),
                                                                                        ("b", 3, 8, 2, 60)]
    bad = [([{"name": "a"}, {"name": "a"}], "more than once"), ([{"frames": 40}], "not all in"),
           ([{"colour": 1}], "unknown key"), ([{"likelihood": "edges"}], "likelihood"), ([{"seed": -1}], "seed")]
    for takes, why in bad:
        with pytest.raises(InputError, match=why) as e:
            read_manifest(_manifest(ws, tpl, takes, name="bad.toml"))
        assert "bad.toml" in str(e.value)
    (ws / "nosub.toml").write_text('[[takes]]\nsequence = "seq"\nsubject = "nobody"\n')
    with pytest.raises(InputError, match="nobody"):
        read_manifest(ws / "nosub.toml")


def _descends_from(pid: int, ancestor: int) -> bool:
    while pid > 1:
        if pid == ancestor:
            return True
        try:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            return False
    return False


def _kill_a_worker_once(take_dir: Path, batch: subprocess.Popen, done: threading.Event, killed: list) -> None:
    """When the take has 2 frames, SIGKILL a Ray worker of this batch running a chunk (its process
    title is ``ray::_track_task``; the workers descend from the batch's process, so another Ray on
    the machine is left alone)."""
    while not done.is_set():
        if (take_dir / "frames" / "000001.json").is_file():
            for pid in os.listdir("/proc"):
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                except (OSError, ValueError):
                    continue
                if cmd.startswith(b"ray::_track_task") and _descends_from(int(pid), batch.pid):
                    os.kill(int(pid), signal.SIGKILL)
                    killed.append(int(pid))
                    return
        time.sleep(0.05)


def test_the_batch_equals_serial_runs_and_survives_a_killed_worker(batch_ws, tmp_path):
    """Two takes on a local Ray instance of 2 CPUs, one worker killed mid-take: the batch still
    finishes, and each take's outputs are byte for byte those of `track run` with the same
    settings; run again, nothing is tracked again."""
    from track.cli import main as track_main

    ws, tpl = batch_ws
    manifest = _manifest(ws, tpl, [{"name": "a"}, {"name": "b", "seed": 1}], name="eq.toml")
    out = tmp_path / "out"
    done, killed = threading.Event(), []
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    batch = subprocess.Popen([sys.executable, "-m", "track.cli", "batch", str(manifest), "-o", str(out), "--workers", "2",
                              "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    watcher = threading.Thread(target=_kill_a_worker_once, args=(out / "takes" / "a", batch, done, killed), daemon=True)
    watcher.start()
    stdout, stderr = batch.communicate(timeout=600)
    done.set()
    proc = subprocess.CompletedProcess(batch.args, batch.returncode, stdout, stderr)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert killed, "the batch finished before a worker could be killed (make the takes longer)"
    summary = json.loads((out / "summary.json").read_text())
    assert proc.stdout.strip().endswith("}"), proc.stdout[-2000:]
    assert summary["failed"] == [] and all(t["skipped"] == 0 and t["frames"] == 16 for t in summary["takes"].values())
    for name, seed in (("a", 0), ("b", 1)):
        serial = tmp_path / f"serial-{name}"
        assert track_main(["run", str(ws / "seq"), "--template", str(tpl), "-o", str(serial), "--particles", "60",
                           "--layers", "3", "--config", str(ws / "quick.json"), "--seed", str(seed), "--quiet"]) == 0
        for f in ("poses.csv", "joints.csv", "motion.bvh", "poses.json"):
            assert (serial / f).read_bytes() == (out / "takes" / name / f).read_bytes(), (name, f)
    again = subprocess.run([sys.executable, "-m", "track.cli", "batch", str(manifest), "-o", str(out), "--workers", "2"],
                           capture_output=True, text=True, env=env, timeout=600)
    assert again.returncode == 0 and "0 tracked now" in again.stderr and " 1 tracked now" not in again.stderr, again.stderr


def test_a_chunked_take_is_stitched_from_runs_that_start_from_the_poses_file(batch_ws, tmp_path):
    """One take in chunks of 8 with 3 frames of overlap, each chunk started from the take's poses
    file (the ground truth here): the stitched take has every frame once, the seam's agreement is
    reported, and each frame's pose is one of its chunks' own."""
    from track import posefile
    from track.batch import run_batch
    from track.manifest import read_manifest
    from track.motion import fit_poses
    from track.records import load_frames
    from track.sequence import open_sequence
    from recon.template import load

    ws, tpl = batch_ws
    seq = open_sequence(ws / "seq")
    poses, _ = fit_poses(load(tpl).skeleton, seq.gt_joints)
    posefile.write_poses(ws / "gt_poses.csv", list(range(seq.n_frames)), poses)
    m = read_manifest(_manifest(ws, tpl, [{"name": "long", "init": "gt_poses.csv"}], name="chunks.toml"))
    s = run_batch(m, tmp_path / "out", workers=2, chunk=8, overlap=3)
    take = s["takes"]["long"]
    assert take["chunks"] == 2 and take["frames"] == 16 and take["skipped"] == 0
    (sm,) = take["seams"]
    assert 5 <= sm["switch"] <= 7 and sm["best_mm"] is not None and sm["best_mm"] < 50.0
    recs = {r["frame"]: r for r in load_frames(tmp_path / "out" / "takes" / "long")}
    assert sorted(recs) == list(range(16))
    chunks = [{r["frame"]: r for r in load_frames(tmp_path / "out" / "takes" / "long" / "chunks" / f"{k:03d}")}
              for k in (0, 1)]
    assert sorted(chunks[0]) == list(range(8)) and sorted(chunks[1]) == list(range(5, 16))
    for f, r in recs.items():
        own = chunks[0] if f < sm["switch"] else chunks[1]
        assert r["pose"] == own[f]["pose"], f
    assert take["mean_mm"] < 60.0
