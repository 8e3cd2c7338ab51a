"""A user's own capture end to end, against the same sequence tracked from ground truth.

    .venv/bin/python benchmarks/own_capture.py [--cases heavy:131_03 tall:131_01 ...] [--frames 60]
        [--track-frames 20] [--seeds 0 1] [--particles 200] [--layers 10] [--median-background]
        [--work DIR]

For each case (as in ``benchmarks/track_compare.py``: ``BODY:MOTION[:SCENE]``, made once in
--work), the sequence is stripped to what a user of another tool has (``track.user_capture``:
frames in EasyMocap's layout, EasyMocap's own ``intri.yml``/``extri.yml`` without image sizes,
background and T-pose images; no meta.json, no ground truth; ``--median-background`` leaves the
backgrounds out too, so that import makes them from the take), then goes through
``track import``, ``recon build`` and ``track run`` with no other step: the run finds its first
pose itself. The same template then tracks the original sequence from the ground-truth start.
Printed per case and seed: the automatic start's joint error (mm) and seconds, both runs' mean
joint errors over the tracked frames, and their ratio (target <= 1.10); medians over seeds.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def mean_error(run_dir: Path, gt_joints: np.ndarray) -> float:
    from track.records import load_frames

    recs = [r for r in load_frames(run_dir) if not r.get("skipped")]
    return float(np.mean([np.linalg.norm(np.array(r["joints"]) - gt_joints[r["frame"]], axis=1).mean() for r in recs]))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="+", default=["heavy:131_03", "tall:131_01", "short-slim:131_02"])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--track-frames", type=int, default=20)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--median-background", action="store_true")
    ap.add_argument("--work", default="/tmp/own-capture")
    a = ap.parse_args()

    from recon.build import build
    from recon.template import load
    from track.cli import main as track_main
    from track.importer import plan_import, write_import
    from track.sequence import open_sequence
    from track.user_capture import strip_sequence
    from track_compare import make_case

    work = Path(a.work)
    rows = []
    for case in a.cases:
        seq_dir = make_case(case, a.frames, work)[0] / "seq"
        folder = work / (case.replace(":", "-") + ("-median" if a.median_background else ""))
        gt = open_sequence(seq_dir).gt_joints
        cap, imp, tpl = folder / "capture", folder / "imported", folder / "template" / "subject.npz"
        if not cap.exists():
            strip_sequence(seq_dir, cap, background=not a.median_background)
        if not imp.exists():
            t0 = time.perf_counter()
            write_import(plan_import(cap), imp)
            print(f"{case}: imported in {time.perf_counter() - t0:.1f} s", flush=True)
        if not tpl.is_file():
            build(imp, tpl, quiet=True)
        template = load(tpl)
        for seed in a.seeds:
            common = ["--template", str(tpl), "--frames", str(a.track_frames), "--particles", str(a.particles),
                      "--layers", str(a.layers), "--seed", str(seed), "--quiet"]
            auto, truth = folder / f"auto-seed{seed}", folder / f"from-gt-seed{seed}"
            t0 = time.perf_counter()
            for run, src in ((auto, imp), (truth, seq_dir)):
                args = ["run", str(src), "-o", str(run), *common] + (["--resume"] if run.exists() else [])
                if track_main(args) != 0:
                    raise SystemExit(f"track run failed for {run}")
            start = json.loads((auto / "start.json").read_text())
            J0 = template.skeleton.joint_centres(np.array(start["pose"])[None])[0]
            row = {"case": case, "seed": seed, "start_mm": float(np.linalg.norm(J0 - gt[0], axis=1).mean()),
                   "auto_mm": mean_error(auto, gt), "from_gt_mm": mean_error(truth, gt),
                   "seconds": round(time.perf_counter() - t0, 1)}
            row["ratio"] = row["auto_mm"] / row["from_gt_mm"]
            rows.append(row)
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    print("\n| case | automatic start (mm) | from the own capture (mm) | from ground truth (mm) | ratio |")
    print("|---|---|---|---|---|")
    for case in a.cases:
        r = [x for x in rows if x["case"] == case]
        med = lambda k: float(np.median([x[k] for x in r]))
        per = lambda k: ", ".join(f"{x[k]:.1f}" for x in r)
        print(f"| {case} | {per('start_mm')} | {per('auto_mm')} (median {med('auto_mm'):.1f}) | "
              f"{per('from_gt_mm')} (median {med('from_gt_mm'):.1f}) | {med('auto_mm') / med('from_gt_mm'):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
