"""Stage-two benchmark: the paper's comparison on a synthetic sequence.

    .venv/bin/python benchmarks/track_compare.py [--frames 150] [--track-frames N] [--full-frames N]
        [--particles 200] [--layers 10] [--work DIR]

Makes (or reuses, in --work) a `track synth` sequence — 4 cameras at 656x490, illumination change
on, the CMU walk 131_01 — builds its template with `recon build` from the sequence's T-pose
capture (not the true mesh), and tracks it four ways with the same seed:

    MI + gradual sampling | MI, full images | silhouette + gradual sampling | silhouette, full images

printing one table: mean +- std joint error (mm), worst frame, median seconds per frame, and the
speed-up of gradual sampling over full-image evaluation on the frames both ran. Full-image runs
are slow on a CPU (~2 min a frame at 200 x 10), so ``--full-frames`` can limit them to the first
frames; the table says how many frames each row covers.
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
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=150, help="length of the synthetic sequence")
    ap.add_argument("--track-frames", type=int, default=None, help="frames tracked with gradual sampling (default all)")
    ap.add_argument("--full-frames", type=int, default=None, help="frames for the full-image runs (default as many; 0 skips them)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="runs per variant (the tracker is stochastic)")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--work", default=str(ROOT / "out" / "bench-track"))
    ap.add_argument("--clip", default=str(ROOT.parent / "shared" / "data" / "cmu-mocap" / "131_01.bvh"))
    a = ap.parse_args()
    import numpy as np

    from recon.build import build
    from recon.template import load
    from track.apf import APFConfig
    from track.evaluate import evaluate
    from track.run import run
    from track.sequence import open_sequence
    from track.synth import SynthConfig, synthesize

    work = Path(a.work)
    seq_dir = work / "seq"
    motion = a.clip if Path(a.clip).is_file() else "walk"
    synthesize(SynthConfig(frames=a.frames, cameras=4, motion=motion, seed=0), seq_dir, progress=True)
    tpl = work / "template" / "subject.npz"
    if not tpl.is_file():
        build(seq_dir, tpl, quiet=True)
    seq = open_sequence(seq_dir)
    template = load(tpl)
    track_frames = a.track_frames or a.frames
    full_frames = track_frames if a.full_frames is None else a.full_frames
    rows = []
    for like, gradual in (("mi", True), ("mi", False), ("silhouette", True), ("silhouette", False)):
        n = track_frames if gradual else full_frames
        if n <= 0:
            continue
        name = f"{like}-{'gs' if gradual else 'full'}"
        cfg = APFConfig(particles=a.particles, layers=a.layers, gradual=gradual)
        runs = []
        for seed in a.seeds:
            out = work / f"{name}-{a.particles}x{a.layers}-{n}-seed{seed}"
            t0 = time.perf_counter()
            run(seq, template, out, config=cfg, likelihood=like, seed=seed, frames=range(n), resume=True,
                progress=True, template_path=str(tpl))
            s = evaluate(out, seq, template=template, frames=[])
            per_frame = [r for r in json.loads((out / "diagnostics.json").read_text()) if r.get("seconds")]
            runs.append({"seed": seed, "mean_mm": s["mean_mm"], "std_mm": s["std_mm"], "max_frame_mm": s["max_frame_mm"],
                         "s": float(np.median([r["seconds"] for r in per_frame])), "wall_s": time.perf_counter() - t0})
            print(json.dumps({"variant": name, **runs[-1]}), flush=True)
        rows.append({"variant": name, "frames": n, "seeds": len(runs),
                     "mean_mm": round(float(np.mean([r["mean_mm"] for r in runs])), 1),
                     "seed_spread_mm": round(float(np.std([r["mean_mm"] for r in runs])), 1),
                     "std_mm": round(float(np.mean([r["std_mm"] for r in runs])), 1),
                     "max_frame_mm": round(float(np.max([r["max_frame_mm"] for r in runs])), 1),
                     "median_s_per_frame": round(float(np.median([r["s"] for r in runs])), 2)})
    by = {r["variant"]: r for r in rows}
    for like in ("mi", "silhouette"):
        if f"{like}-gs" in by and f"{like}-full" in by:
            gs, full = by[f"{like}-gs"], by[f"{like}-full"]
            print(f"{like}: gradual sampling is {full['median_s_per_frame'] / gs['median_s_per_frame']:.1f}x faster per "
                  f"frame than full images (medians)")
    print("\n| variant | frames | seeds | mean +- std (mm), averaged over seeds | spread of the mean over seeds | worst frame (mm) | median s/frame |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['variant']} | {r['frames']} | {r['seeds']} | {r['mean_mm']} +- {r['std_mm']} | {r['seed_spread_mm']} | "
              f"{r['max_frame_mm']} | {r['median_s_per_frame']} |")
    print(f"\n{a.particles} particles x {a.layers} layers, 4 cameras at 656x490 (working scale 0.5), motion: {Path(motion).name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
