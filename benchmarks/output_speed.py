"""Output work per frame on a long take: appended rows against rewriting every output.

    .venv/bin/python benchmarks/output_speed.py [--frames 10000] [--work DIR]

Writes ``--frames`` frame records as `track run` does (a pose, joint centres and ten layers of
diagnostics each, random poses of the default template, one frame in 500 skipped) into a run
folder, and times per frame: the frame's record (``track.records.write_record``), the rows
appended to poses.csv and joints.csv (``track.outputs.append_outputs``, what the run does now), and,
for comparison, one rewrite of every output from the records (``track.outputs.write_outputs``, what it
did every 30 s before, timed at 1,000-frame intervals). Printed: median and 95th-percentile
milliseconds a frame of the appends, the record writes, and the rewrite's seconds at each size
(a 7 s frame at 10,000 frames rewriting every 30 s would spend that / 4 per frame).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--work", default="/tmp/output-speed")
    a = ap.parse_args()
    from recon.generic import default_template
    from track.records import write_record
    from track.outputs import append_outputs, write_outputs

    out = Path(a.work) / "run"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    t = default_template()
    rng = np.random.default_rng(0)
    rest = t.skeleton.rest_pose()
    append_ms, record_ms, rewrite = [], [], []
    for f in range(a.frames):
        pose = rest + rng.normal(0, 0.05, rest.shape)
        rec = {"frame": f, "pose": pose.tolist(), "joints": t.skeleton.joint_centres(pose[None])[0].tolist(),
               "layers": [{"layer": m + 1, "energy_min": 0.8, "energy_mean": 0.9, "lambda": 20.0, "survival": 0.5,
                           "pixels_per_view": 2000.0, "seconds": 0.4} for m in range(10)],
               "seconds": 7.0, "silhouette_iou": [0.9] * 4}
        if f % 500 == 499:
            rec = {"frame": f, "skipped": "image file is truncated", "pose": pose.tolist()}
        t0 = time.perf_counter()
        write_record(out, rec)
        t1 = time.perf_counter()
        append_outputs(out, t, rec)
        t2 = time.perf_counter()
        record_ms.append(1e3 * (t1 - t0))
        append_ms.append(1e3 * (t2 - t1))
        if (f + 1) % 1000 == 0:
            t3 = time.perf_counter()
            write_outputs(out, t, 60.0)
            rewrite.append((f + 1, time.perf_counter() - t3))
            print(f"{f + 1} frames: append {np.median(append_ms[-1000:]):.3f} ms a frame (median of the last 1000), "
                  f"rewrite of every output {rewrite[-1][1]:.2f} s", flush=True)
    print(f"\nappended rows: median {np.median(append_ms):.3f} ms, 95th percentile {np.percentile(append_ms, 95):.3f} ms a frame "
          f"over {a.frames} frames; the record itself {np.median(record_ms):.3f} ms")
    n, s = rewrite[-1]
    print(f"rewriting every output at {n} frames: {s:.2f} s (every 30 s of 7 s frames: {1e3 * s / (30 / 7):.0f} ms a frame)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
