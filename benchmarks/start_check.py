"""The automatic start alone: how far from the truth `track run` starts a take without ground truth.

    .venv/bin/python benchmarks/start_check.py --sequence SEQ --template T [--truth SEQ_WITH_GT]
        [--frame 0] [--seeds 0 1 2] [--finalists 3] [--rounds 3] [--iou-margin 0.08]

For each seed, ``track.autostart.find_start_pose`` on frame --frame of SEQ with the tracker's
default energy (as `track run` calls it), then the mean joint-centre error (mm) of the pose it
returns against the ground truth of --truth (default SEQ itself: an imported own capture has none,
the sequence it was stripped from has), the worst joint, the final energy, the candidate it
picked, the finalists, and the seconds. ``--finalists 1 --rounds 1 --iou-margin 0.03`` is the
search before the fourteenth session (docs/tracking.md).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    from recon.template import load
    from track.apf import APFConfig, Tracker
    from track.likelihood import make_likelihood
    from track.run import auto_start
    from track.sequence import open_sequence

    ap = argparse.ArgumentParser()
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--template", required=True)
    ap.add_argument("--truth", help="a sequence with the same frames' ground truth (default --sequence)")
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--finalists", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--iou-margin", type=float, default=0.08)
    a = ap.parse_args()
    seq = open_sequence(Path(a.sequence))
    gt = open_sequence(Path(a.truth or a.sequence)).gt_joints
    if gt is None:
        raise SystemExit(f"{a.truth or a.sequence}: no ground truth to score the start against (give --truth)")
    template = load(a.template)
    cams = list(range(len(seq.cameras)))
    tracker = Tracker(template, seq.cameras, [seq.background(i) for i in cams], make_likelihood("mi"), APFConfig())
    errors = []
    for seed in a.seeds:      # the start as `track run` finds it, with the search settings given
        t0 = time.perf_counter()
        pose, rec = auto_start(tracker, seq, cams, template, a.frame, tpose=False, seed=seed, progress=False,
                               finalists=a.finalists, rounds=a.rounds, iou_margin=a.iou_margin)
        err = np.linalg.norm(template.skeleton.joint_centres(pose[None])[0] - gt[a.frame], axis=1)
        errors.append(float(err.mean()))
        print(json.dumps({"seed": seed, "mean_mm": round(float(err.mean()), 1), "worst_joint_mm": round(float(err.max()), 1),
                          "energy": rec.get("local_search", {}).get("energy"), "picked": rec["picked"],
                          "finalists": rec.get("finalists"), "seconds": round(time.perf_counter() - t0, 1)}), flush=True)
    print(f"first-frame error over seeds {a.seeds}: " + ", ".join(f"{e:.1f}" for e in errors)
          + f" mm (median {np.median(errors):.1f}, worst {max(errors):.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
