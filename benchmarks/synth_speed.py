"""Synthetic benchmark speed: seconds per frame of `track synth` at the default settings.

    .venv/bin/python benchmarks/synth_speed.py [--frames 30] [--cameras 4] [--motion walk|BVH]

Prints the median time per frame (render 4 views + masks + JPEG writes), the mean, the total
wall time including set-up (subject, room, retargeting), and the peak resident memory.
There is no baseline to compare against here; the figures are absolute, on this machine.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from track.synth import SynthConfig, synthesize  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--cameras", type=int, default=4)
    p.add_argument("--motion", default="walk")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        fig = synthesize(SynthConfig(frames=a.frames, cameras=a.cameras, motion=a.motion), Path(tmp) / "seq",
                         progress=False)
        total = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({
        "frames": a.frames, "cameras": a.cameras, "size": "656x490", "motion": a.motion,
        "median_s_per_frame": round(fig["median_s_per_frame"], 3),
        "mean_s_per_frame": round(fig["s_per_frame"], 3),
        "total_s_with_setup": round(total, 1), "peak_rss_mb": round(peak_mb),
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
