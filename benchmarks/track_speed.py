"""Stage-two speed: seconds a frame of the tracker, the fast path against the whole-image baseline.

    .venv/bin/python benchmarks/track_speed.py [--sequence SEQ --template T.npz] [--frames 8]
        [--particles 200] [--layers 10] [--seeds 0 1 2] [--work DIR]

Without ``--sequence`` a 4-camera 656x490 synthetic walk is made in --work (once) and its template
built by ``recon build``. Each variant tracks the same frames from the first frame's ground-truth
pose, for every seed, in this process:

* ``images+blur`` — the previous tracker: every particle's views rendered as whole images,
  composited, blurred in the early layers (``resolution="blur"``, ``track.energy`` images path),
  no local refinement;
* ``sampled+pyramid`` — the default: only the sampled pixels rasterised, early layers on coarser
  area-averaged levels (``resolution="pyramid"``), then the local refinement (``track.refine``).

``--variant NAME=JSON`` adds others (e.g. ``'norefine={"refine_iterations": 0}'``).

``--old-commit COMMIT ...`` (default bb5c728, the tracker before the search redesign; none with
an empty list) also times each commit's own ``track run`` on the same sequence, template, frames
and seeds (from the ground-truth start), in a git worktree under --work (made once), one
subprocess per seed, from its per-frame ``seconds``, and its mean joint error; the speed-ups are
then against each of them as well (``speedup_vs_<commit>``, the median over seeds of the ratio of
medians; the machine's speed drifts, so the in-process variants take turns frame by frame and the
old commits run between the seeds).

Printed: median seconds a frame per variant (over frames and seeds), its ratio to the baseline
timed in the same run, microseconds per particle per layer per camera, the median seconds per
stage (skinning, projection, rasterising or rendering, blurring, likelihood, sampling, resampling,
levels), and the mean joint error (mm) as a check that speed was not bought with accuracy.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# the environment as the user gave it, before recon sets its thread defaults: the old commits run
# as they would have run
USER_ENV = dict(os.environ)
sys.path.insert(0, str(ROOT))
VARIANTS = {"images+blur": {"resolution": "blur", "refine_iterations": 0},
            "sampled+pyramid": {"resolution": "pyramid"}}


def make_sequence(work: Path):
    from recon.build import build
    from track.synth import SynthConfig, synthesize

    seq = work / "seq"
    synthesize(SynthConfig(frames=12, cameras=4, seed=0), seq, progress=True)
    tpl = work / "template" / "subject.npz"
    if not tpl.is_file():
        build(seq, tpl, quiet=True)
    return seq, tpl


def old_commit_seed(commit: str, work: Path, seq_path: Path, tpl_path: Path, frames: list[int], seed: int,
                    gt_joints: np.ndarray, particles: int, layers: int) -> tuple[list[float], list[float]]:
    """Per-frame seconds and joint errors (mm) of ``commit``'s own ``track run`` for one seed (a
    git worktree in ``work``, made once; a finished run is read back, not repeated)."""
    tree = work / f"old-{commit}"
    if not (tree / "track" / "cli.py").is_file():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit], check=True,
                       stdout=subprocess.DEVNULL)
    import hashlib

    which = hashlib.sha1(f"{seq_path.resolve()}|{tpl_path.resolve()}".encode()).hexdigest()[:8]   # per sequence and template
    out = work / f"old-{commit}-{which}-run-seed{seed}-{len(frames)}f-{particles}x{layers}"
    if not (out / "frames" / f"{frames[-1]:06d}.json").is_file():
        cmd = [sys.executable, "-m", "track.cli", "run", str(seq_path.resolve()), "--template", str(tpl_path.resolve()),
               "-o", str(out), "--frames", str(len(frames)), "--seed", str(seed), "--particles", str(particles),
               "--layers", str(layers), "--quiet"] + (["--resume"] if out.exists() else [])
        subprocess.run(cmd, check=True, cwd=tree, env=dict(USER_ENV, PYTHONPATH=str(tree)))
    recs = [json.loads((out / "frames" / f"{f:06d}.json").read_text()) for f in frames]
    return ([r["seconds"] for r in recs],
            [float(np.linalg.norm(np.array(r["joints"]) - gt_joints[r["frame"]], axis=1).mean()) for r in recs])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sequence")
    ap.add_argument("--template")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--work", default="/tmp/track-speed")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON",
                    help="another variant: APF settings over the defaults, e.g. 'fine={\"blur_first\": 0}'")
    ap.add_argument("--old-commit", nargs="*", default=["bb5c728"], help="also time these commits' track run")
    ap.add_argument("--only", nargs="+", help="run only these variants (the baseline is still needed for ratios)")
    a = ap.parse_args()
    variants = dict(VARIANTS)
    for v in a.variant:
        name, _, js = v.partition("=")
        variants[name] = json.loads(js)
    if a.only:
        variants = {k: v for k, v in variants.items() if k in a.only}

    from recon.template import load
    from track.apf import APFConfig, Tracker
    from track.gl import ensure_gl_platform
    from track.likelihood import make_likelihood
    from track.run import ground_truth_poses
    from track.sequence import open_sequence

    ensure_gl_platform()
    if a.sequence:
        seq_path, tpl_path = Path(a.sequence), Path(a.template)
    else:
        seq_path, tpl_path = make_sequence(Path(a.work))
    seq, template = open_sequence(seq_path), load(tpl_path)
    frames = list(range(min(a.frames, seq.n_frames)))
    gt = ground_truth_poses(seq, template, frames)
    bgs = np.stack([seq.background(i) for i in range(len(seq.cameras))])
    images = {f: np.stack([seq.image(i, f) for i in range(len(seq.cameras))]) for f in frames}
    C = len(seq.cameras)
    trackers = {}
    for name, over in variants.items():
        trackers[name] = Tracker(template, seq.cameras, bgs, make_likelihood("mi"),
                                 APFConfig(particles=a.particles, layers=a.layers, **over))
        trackers[name].track_frame(images[frames[0]], gt[frames[0]], np.random.default_rng(99))   # compile, warm caches
    names = list(variants) + [f"commit {c}" for c in a.old_commit]
    secs = {n: {} for n in names}
    errs = {n: [] for n in names}
    stages = {n: [] for n in variants}
    # this machine's speed drifts by tens of per cent over minutes: the variants take turns frame
    # by frame, the old commits seed by seed, and ratios are taken per seed before the median
    for seed in a.seeds:
        state = {n: (gt[frames[0]], None, None) for n in variants}     # pose, particles, root velocity
        for n in variants:
            secs[n][seed] = []
        for f in frames:
            for n, tracker in trackers.items():
                pose, prev, vel = state[n]
                t0 = time.perf_counter()
                r = tracker.track_frame(images[f], pose, np.random.default_rng([seed, f]), previous=prev, velocity=vel)
                secs[n][seed].append(time.perf_counter() - t0)
                stages[n].append(r.stages)
                state[n] = (r.pose, r.particles, None if f == frames[0] else r.pose - pose)   # as track run does
                J = template.skeleton.joint_centres(r.pose[None])[0]
                errs[n].append(float(np.linalg.norm(J - seq.gt_joints[f], axis=1).mean()))
        for commit in a.old_commit:
            n = f"commit {commit}"
            secs[n][seed], e = old_commit_seed(commit, Path(a.work), seq_path, tpl_path, frames, seed, seq.gt_joints,
                                               a.particles, a.layers)
            errs[n] += e
        for n in names:
            print(f"{n} seed {seed}: {np.median(secs[n][seed]):.2f} s/frame, {np.mean(errs[n][-len(frames):]):.1f} mm",
                  flush=True)
    results = {}
    for n in names:
        med = float(np.median([t for s in secs[n].values() for t in s]))
        results[n] = {"s_per_frame": med, "s_per_frame_by_seed": [round(float(np.median(secs[n][s])), 3) for s in a.seeds],
                      "mean_mm": float(np.mean(errs[n])),
                      "us_per_particle_layer_camera": 1e6 * med / (a.particles * a.layers * C)}
        if n in stages:
            keys = sorted({k for st in stages[n] for k in st})
            results[n]["stages"] = {k: round(float(np.median([st.get(k, 0.0) for st in stages[n]])), 3) for k in keys}

    def ratios(base: str) -> None:
        for n, r in results.items():
            r[f"speedup_vs_{base.split()[-1]}"] = round(float(np.median(
                [np.median(secs[base][s]) / np.median(secs[n][s]) for s in a.seeds])), 2)

    if "images+blur" in results:
        ratios("images+blur")
    for commit in a.old_commit:
        ratios(f"commit {commit}")
    print(json.dumps({"sequence": str(seq_path), "frames": len(frames), "seeds": a.seeds, "particles": a.particles,
                      "layers": a.layers, "cameras": C, "variants": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
