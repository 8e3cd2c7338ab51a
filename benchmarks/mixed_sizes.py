"""Cameras of different sizes (``track.padding``): does a camera at half the resolution track as well?

    .venv/bin/python benchmarks/mixed_sizes.py [--work DIR] [--seeds 0-7] [--frames 2]
        [--particles 24] [--layers 4] [--refine 4] [--autostart]

Makes the test suite's synthetic take (``track synth --frames 4 --cameras 4 --seed 7``) and its
template (``recon build``) in ``--work`` (reused when there), a copy with camera 1's frames,
background and T-pose at half size (``tests/test_mixed_sizes.halve_camera``), and prints, per
seed, the mean joint error of the same short ``track run`` (no polish) on both, their difference,
and the mean over the seeds; then the full-image energy at the truth and 50 mm off, and view 1's
energy at the truth with the texture at the mip level of all the cameras against its own
(``track.views.surface_texture``). ``--autostart``: also the automatic start (``track run --init
auto``) on both, with its error and time (about a minute each). About 6 minutes in all here
(measured: 9.20 and 9.24 mm over seeds 0-7, the differences -3.0 to +5.9 mm; automatic starts
4.22 and 4.34 mm from the truth).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def _seeds(spec: str) -> list[int]:
    a, _, b = spec.partition("-")
    return list(range(int(a), int(b) + 1)) if b else [int(s) for s in spec.split(",")]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", help="folder for the take, its copy and the runs (default: a temporary one)")
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--particles", type=int, default=24)
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--refine", type=int, default=4)
    ap.add_argument("--autostart", action="store_true")
    a = ap.parse_args()
    import numpy as np

    from recon.build import build
    from recon.skeleton import DOF_INDEX
    from recon.template import load
    from test_mixed_sizes import halve_camera
    from track.apf import APFConfig, Tracker
    from track.likelihood import make_likelihood
    from track.motion import fit_poses
    from track.records import load_frames
    from track.run import auto_start, run
    from track.sequence import open_sequence
    from track.synth import SynthConfig, synthesize

    work = Path(a.work or tempfile.mkdtemp(prefix="mixed-sizes-"))
    one, mixed, tpath = work / "seq", work / "mixed", work / "subject.npz"
    if not (one / "meta.json").is_file():
        synthesize(SynthConfig(frames=4, cameras=4, seed=7), one, progress=False)
    if not tpath.is_file():
        build(one, tpath, quiet=True)
    if not mixed.is_dir():
        halve_camera(one, mixed)
    template = load(tpath)
    seqs = {"one size": open_sequence(one), "camera 1 at half size": open_sequence(mixed)}
    cfg = APFConfig(particles=a.particles, layers=a.layers, refine_iterations=a.refine, polish_iterations=0)
    print(f"track run, {a.particles} particles x {a.layers} layers, {a.refine} refinement iterations, no polish, "
          f"frames 0-{a.frames - 1}: mean joint error (mm)")
    rows = []
    for seed in _seeds(a.seeds):
        row = []
        for name, seq in seqs.items():
            out = work / "runs" / f"{name.replace(' ', '_')}_{seed}"
            shutil.rmtree(out, ignore_errors=True)
            run(seq, template, out, config=cfg, frames=range(a.frames), seed=seed, progress=False)
            row.append(np.mean([r["diagnostics"]["mean_mm"]["estimate"] for r in load_frames(out)]))
        rows.append(row)
        print(f"  seed {seed}: one size {row[0]:.1f}, camera 1 at half size {row[1]:.1f}, difference {row[1] - row[0]:+.1f}",
              flush=True)
    r = np.array(rows)
    print(f"  mean: {r[:, 0].mean():.2f} and {r[:, 1].mean():.2f}; differences {np.min(r[:, 1] - r[:, 0]):+.1f} to "
          f"{np.max(r[:, 1] - r[:, 0]):+.1f} (mean {np.mean(r[:, 1] - r[:, 0]):+.2f})")
    pose = fit_poses(template.skeleton, seqs["one size"].gt_joints[:1])[0][0]
    P = np.repeat(pose[None], 4, 0)
    P[1, DOF_INDEX["root_tx"]] += 50.0
    P[2, DOF_INDEX["root_ty"]] += 50.0
    P[3, DOF_INDEX["r_elbow"]] += 0.8
    for name, seq in seqs.items():
        tr = Tracker(template, seq.cameras, [seq.background(i) for i in range(4)], make_likelihood("mi"), cfg)
        E = tr.energy.full(P, tr.energy.level([seq.image(i, 0) for i in range(4)]))
        print(f"full-image energy, {name}: truth {E.energies[0]:.4f}, rises (x +50 mm, y +50 mm, r_elbow +0.8) "
              + ", ".join(f"{v:.4f}" for v in E.energies[1:] - E.energies[0]))
    seq = seqs["camera 1 at half size"]
    alone = Tracker(template, seq.cameras[:1], [seq.background(0)], make_likelihood("mi"), cfg)
    E1 = alone.energy.full(P[:1], alone.energy.level([seq.image(0, 0)])).energies[0]
    print(f"view 1 (half size) at the truth: {E.per_view[0, 0]:.4f} with the texture at the level of all the cameras "
          f"(mip {tr.energy.views.mip}), {E1:.4f} at its own (mip {alone.energy.views.mip})")
    if a.autostart:
        for name, seq in seqs.items():
            tr = Tracker(template, seq.cameras, [seq.background(i) for i in range(4)], make_likelihood("mi"), APFConfig())
            t0 = time.perf_counter()
            start, rec = auto_start(tr, seq, list(range(4)), template, 0, tpose=False, seed=0, progress=False)
            J = template.skeleton.joint_centres(np.stack([start, pose]))
            print(f"automatic start, {name}: {np.linalg.norm(J[0] - J[1], axis=1).mean():.2f} mm from the truth, IoU "
                  f"{rec['iou']}, {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
