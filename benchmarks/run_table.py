"""One table row per finished `track run` folder, from its frame records alone (nothing is tracked).

    .venv/bin/python benchmarks/run_table.py RUN [RUN ...] [--frames N]

For each run folder (as `track run` or `benchmarks/track_compare.py` writes them; its sequence is
the one its run.json names, which must have ground truth): the likelihood, the settings that differ
from today's defaults (and those that did not exist yet when it ran), the seed, the frames scored (the first --frames when given), the mean joint
error (mm), the worst frame, the left and right wrists' mean errors, search failures (frames whose
estimate scores above the ground-truth pose on the full image), left/right swap frames and the
median seconds a frame, as a Markdown table. It is how the tables of docs/tracking.md are read off
the runs they name.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def row(run: Path, frames: int | None) -> dict:
    """The figures of one run folder."""
    import numpy as np

    from recon.skeleton import JOINTS
    from track.apf import APFConfig
    from track.records import load_frames
    from track.sequence import open_sequence
    from track_compare import swapped_frames

    settings = json.loads((run / "run.json").read_text())
    seq = open_sequence(settings["sequence"], check_all_frames=False)
    if seq.gt_joints is None:
        raise SystemExit(f"error: {run}: its sequence {settings['sequence']} has no ground truth")
    recs = [r for r in load_frames(run) if not r.get("skipped") and (frames is None or r["frame"] < frames)]
    if not recs:
        raise SystemExit(f"error: {run}: no tracked frame to score")
    J = np.array([r["joints"] for r in recs])
    gt = seq.gt_joints[[r["frame"] for r in recs]]
    err = np.linalg.norm(J - gt, axis=2)
    per_frame = err.mean(1)
    default = asdict(APFConfig())
    config = settings.get("config", {})
    changed = {k: v for k, v in config.items() if k in default and default[k] != v}
    unknown = [k for k in default if k not in config]              # settings added since that run
    if unknown:
        changed["not yet settings then"] = ", ".join(unknown)
    fail = sum(bool(r.get("diagnostics", {}).get("search_failure")) for r in recs)
    lw, rw = JOINTS.index("l_wrist"), JOINTS.index("r_wrist")
    return {"run": f"{Path(settings['sequence']).parent.name}/{run.name}", "likelihood": settings.get("likelihood", "mi"), "changed": changed,
            "seed": settings.get("seed"), "frames": len(recs), "mean_mm": float(per_frame.mean()),
            "worst_mm": float(per_frame.max()), "wrists_mm": (float(err[:, lw].mean()), float(err[:, rw].mean())),
            "failures": fail, "swaps": swapped_frames(J, gt),
            "s_per_frame": float(np.median([r["seconds"] for r in recs]))}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--frames", type=int, default=None, help="score only the first N frames")
    a = ap.parse_args()
    print("| run | likelihood | settings other than today's defaults | seed | frames | mean joint error (mm) | "
          "worst frame | wrists L / R | search failures | L/R swaps | median s/frame |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in a.runs:
        r = row(run, a.frames)
        print(f"| {r['run']} | {r['likelihood']} | {json.dumps(r['changed']) if r['changed'] else '-'} | {r['seed']} | "
              f"{r['frames']} | {r['mean_mm']:.1f} | {r['worst_mm']:.1f} | {r['wrists_mm'][0]:.0f} / {r['wrists_mm'][1]:.0f} | "
              f"{r['failures']} ({100 * r['failures'] / r['frames']:.1f} %) | {r['swaps']} | {r['s_per_frame']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
