"""The moved-faces path (`track.moved`) against drawing every face, on one batch of each kind.

    .venv/bin/python benchmarks/moved_speed.py --sequence SEQ --template T.npz [--frame 1] [--repeats 5]

At the frame's ground-truth pose (the template fitted to the true joints), the tracker's energy
(default settings, MI) scores a limb's grid (the left arm's 225 configurations, the rest held) and
a search step (every DOF one step up and down: 50 poses, the refinement's first step) on the full
image, each with `moved_faces` on and off in turns, BLAS on one thread as in the tracker. Prints
the median seconds of each, their ratio, the stage split and the largest relative difference of
the energies (rounding only).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    import numpy as np
    from threadpoolctl import threadpool_limits

    from recon.register import limb_grids
    from recon.template import load
    from track.apf import APFConfig, Tracker
    from track.likelihood import make_likelihood
    from track.motion import fit_poses
    from track.sequence import open_sequence
    from track.temporal import reflect

    ap = argparse.ArgumentParser()
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--template", required=True)
    ap.add_argument("--frame", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    seq, template = open_sequence(a.sequence), load(a.template)
    cfg = APFConfig()
    tr = Tracker(template, seq.cameras, [seq.background(i) for i in range(len(seq.cameras))], make_likelihood("mi"), cfg)
    level = tr.energy.level([seq.image(i, a.frame) for i in range(len(seq.cameras))])
    pose = fit_poses(template.skeleton, seq.gt_joints[a.frame:a.frame + 1])[0][0]
    cols, grid = next(iter(limb_grids().items()))
    trial = np.repeat(pose[None], len(grid), 0)
    trial[:, list(cols)] = grid
    step = np.diag(cfg.refine_steps())
    batches = {"limb grid": reflect(trial), "search step": reflect(np.concatenate([pose + step, pose - step]))}
    out = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for name, poses in batches.items():
            times, energies, stages = {True: [], False: []}, {}, {}
            for moved in (True, False):                        # compile and warm up
                tr.energy.moved = moved
                tr.energy.full(poses, level)
            for _ in range(a.repeats):
                for moved in (True, False):
                    tr.energy.moved = moved
                    tr.energy.clock.take()
                    t0 = time.perf_counter()
                    energies[moved] = tr.energy.full(poses, level).per_view
                    times[moved].append(time.perf_counter() - t0)
                    stages[moved] = tr.energy.clock.take()
            diff = float(np.max(np.abs(energies[True] - energies[False]) / np.abs(energies[False])))
            out[name] = {"poses": len(poses), "every_face_s": round(float(np.median(times[False])), 4),
                         "moved_faces_s": round(float(np.median(times[True])), 4),
                         "ratio": round(float(np.median(times[False]) / np.median(times[True])), 2),
                         "stages_every_face": stages[False], "stages_moved": stages[True], "max_rel_diff": diff}
            print(json.dumps({name: out[name]}), flush=True)
    for name, r in out.items():
        print(f"{name} ({r['poses']} poses): every face {r['every_face_s']:.3f} s, moved faces {r['moved_faces_s']:.3f} s, "
              f"{r['ratio']:.2f}x; energies equal to {r['max_rel_diff']:.1e} (relative)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
