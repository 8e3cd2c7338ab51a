"""Stage-two benchmark: the tracker on several bodies, motions and imperfect scenes, and the paper's ablation.

    .venv/bin/python benchmarks/track_compare.py [--cases default:131_01 heavy:walk ...]
        [--variants mi-gs sil-gs mi-full sil-full] [--frames 150] [--track-frames N] [--full-frames N]
        [--seeds 0 1 2] [--particles 200] [--layers 10] [--config apf.json] [--work DIR]

A case is ``BODY:MOTION[:SCENE]``: BODY a `track synth --body` preset, MOTION a CMU clip name in
../shared/data/cmu-mocap (``131_01``) or ``walk`` (procedural), SCENE ``plain`` (default) or
``hard`` (the subject's shadow on the floor, an object in the live room that the background
images lack, camera gain drift, clothing close to the wall colours). Each case's sequence (4
cameras at 656x490, illumination change on) is made once in --work, its template built by
`recon build` from the sequence's own T-pose capture (not the true mesh), and tracked by each
variant and seed. Printed per run and as one table: mean joint error (mm), worst frame, search
failures (frames whose estimate has a higher full-image energy than the ground-truth pose: the
search, not the likelihood, lost it), left/right swaps (a frame whose mirrored limbs would fit
the truth better), median seconds per frame. Medians over seeds; everything resumes.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
CLIPS = ROOT.parent / "shared" / "data" / "cmu-mocap"
VARIANTS = {"mi-gs": ("mi", True), "sil-gs": ("silhouette", True), "mi-full": ("mi", False), "sil-full": ("silhouette", False),
            "misil-gs": ("mi+silhouette", True)}


def make_case(case: str, frames: int, work: Path):
    """(sequence folder, template path) of a case, made once."""
    from recon.build import build
    from track.synth import SynthConfig, synthesize
    from track.synth.config import SCENES

    body, motion, *rest = case.split(":")
    scene = rest[0] if rest else "plain"
    if scene not in SCENES:
        raise SystemExit(f"scene must be one of {', '.join(SCENES)}, got {scene!r}")
    clip = "walk" if motion == "walk" else str(CLIPS / f"{motion}.bvh")
    extra = {"body": body} if body != "default" else {}
    extra.update(SCENES[scene])
    folder = work / case.replace(":", "-")
    synthesize(SynthConfig(frames=frames, cameras=4, motion=clip, seed=0, **extra), folder / "seq", progress=True)
    tpl = folder / "template" / "subject.npz"
    if not tpl.is_file():
        build(folder / "seq", tpl, quiet=True)
    return folder, tpl


def swapped_frames(joints, gt) -> int:
    """Frames where swapping the left and right limbs' joints would bring the estimate closer."""
    import numpy as np

    from recon.skeleton import JOINTS

    pairs = [(JOINTS.index(f"l_{j}"), JOINTS.index(f"r_{j}")) for j in ("elbow", "wrist", "knee", "ankle")]
    n = 0
    for J, G in zip(joints, gt, strict=True):
        for l, r in pairs:
            now = np.linalg.norm(J[l] - G[l]) + np.linalg.norm(J[r] - G[r])
            mirrored = np.linalg.norm(J[l] - G[r]) + np.linalg.norm(J[r] - G[l])
            if mirrored < 0.5 * now and now > 150:
                n += 1
                break
    return n


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="+", default=["default:131_01"], help="BODY:MOTION[:SCENE] (see the docstring)")
    ap.add_argument("--variants", nargs="+", default=["mi-gs", "sil-gs"], choices=sorted(VARIANTS))
    ap.add_argument("--frames", type=int, default=150, help="length of each synthetic sequence")
    ap.add_argument("--track-frames", type=int, default=None, help="frames tracked with gradual sampling (default all)")
    ap.add_argument("--full-frames", type=int, default=20, help="frames for the full-image variants")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--config", help="JSON of APFConfig settings for every run (an ablation)")
    ap.add_argument("--tag", default="", help="name suffix of the run folders (for ablations)")
    ap.add_argument("--work", default=str(ROOT / "out" / "bench-track"))
    a = ap.parse_args()
    import numpy as np

    from recon.template import load
    from track.apf import APFConfig
    from track.records import load_frames
    from track.run import run
    from track.sequence import open_sequence

    over = json.loads(Path(a.config).read_text()) if a.config else {}
    work = Path(a.work)
    rows = []
    for case in a.cases:
        folder, tpl = make_case(case, a.frames, work)
        seq, template = open_sequence(folder / "seq"), load(tpl)
        for variant in a.variants:
            like, gradual = VARIANTS[variant]
            n = (a.track_frames or a.frames) if gradual else a.full_frames
            cfg = APFConfig(**{**over, "particles": a.particles, "layers": a.layers, "gradual": gradual})
            runs = []
            for seed in a.seeds:
                out = folder / f"{variant}{a.tag}-{a.particles}x{a.layers}-{n}-seed{seed}"
                t0 = time.perf_counter()
                run(seq, template, out, config=cfg, likelihood=like, seed=seed, frames=range(n), resume=True,
                    progress=True, template_path=str(tpl))
                recs = [r for r in load_frames(out) if not r.get("skipped")]
                err = np.array([r["diagnostics"]["mean_mm"]["estimate"] for r in recs])
                joints = np.array([r["joints"] for r in recs])
                gt = seq.gt_joints[[r["frame"] for r in recs]]
                runs.append({"seed": seed, "mean_mm": float(err.mean()), "max_frame_mm": float(err.max()),
                             "search_failures": int(sum(r["diagnostics"]["search_failure"] for r in recs)),
                             "swaps": swapped_frames(joints, gt), "frames": len(recs),
                             "s": float(np.median([r["seconds"] for r in recs])), "wall_s": time.perf_counter() - t0})
                print(json.dumps({"case": case, "variant": variant, **runs[-1]}), flush=True)
            rows.append({"case": case, "variant": variant, "frames": n, "per_seed": [round(r["mean_mm"], 1) for r in runs],
                         "median_mm": round(float(np.median([r["mean_mm"] for r in runs])), 1),
                         "max_frame_mm": round(float(np.max([r["max_frame_mm"] for r in runs])), 1),
                         "failures_pct": round(100.0 * sum(r["search_failures"] for r in runs) /
                                               max(sum(r["frames"] for r in runs), 1), 1),
                         "swaps": sum(r["swaps"] for r in runs),
                         "s_per_frame": round(float(np.median([r["s"] for r in runs])), 2)})
    print("\n| case | variant | frames | mean joint error per seed (mm) | median over seeds | worst frame | "
          "search failures | L/R swap frames | median s/frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['variant']} | {r['frames']} | {', '.join(map(str, r['per_seed']))} | {r['median_mm']} | "
              f"{r['max_frame_mm']} | {r['failures_pct']} % | {r['swaps']} | {r['s_per_frame']} |")
    print(f"\n{a.particles} particles x {a.layers} layers, 4 cameras at 656x490, settings {over or 'default'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
