"""The demo: everything end to end on an embedded default, with no arguments.

    python -m track.demo [--out demo-out] [--frames 10]

1. ``track synth``: a short 4-camera synthetic capture of the procedural walk (656x490), with its
   T-pose capture and exact ground truth, and an overview picture;
2. ``recon build``: the subject's template from the T-pose capture (voxel colouring, registration
   of the generic template, colour baking), checked against the true mesh;
3. ``track run``: the MI likelihood with gradual sampling in the annealed particle filter (fewer
   particles and layers than the default 200 x 10, so that it finishes in a couple of minutes);
4. ``track eval``: the joint error in mm, an error plot and overlay pictures.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    """Run the demo (synth, build, run, eval; see the module docstring) into ``--out`` and write demo-summary.json
    there; returns 0."""
    p = argparse.ArgumentParser(prog="python -m track.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="demo-out")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--layers", type=int, default=6)
    a = p.parse_args(argv)
    out = Path(a.out)
    t_all = time.perf_counter()

    from recon import quality
    from recon.build import build
    from recon.errors import InputError
    from recon.fileio import write_image
    from recon.template import load

    from .apf import APFConfig
    from .evaluate import evaluate
    from .overview import sequence_overview
    from .run import run
    from .sequence import open_sequence
    from .synth import SynthConfig, synthesize

    print("[1/4] track synth: 4 cameras, procedural walk", flush=True)
    seq_dir = out / "synth-walk"
    synthesize(SynthConfig(frames=a.frames, cameras=4), seq_dir)
    seq = open_sequence(seq_dir)
    write_image(out / "overview.png", sequence_overview(seq, 0))
    print(f"      {seq.n_frames} frames x {len(seq.cameras)} cameras -> {seq_dir}; overview: {out / 'overview.png'}")

    print("[2/4] recon build: template from the T-pose capture", flush=True)
    tpl = out / "template" / "subject.npz"
    if not tpl.is_file():
        build(seq_dir, tpl, quiet=True)
    t = load(tpl)
    import numpy as np
    import trimesh

    ref = trimesh.load(seq_dir / "gt" / "subject_tpose.ply", process=False)
    V = t.posed_vertices(np.array(t.meta["capture_pose"]))[0]
    d = quality.surface_distance(V, t.faces, ref.vertices, ref.faces, samples=20000)
    print(f"      template: {t.n_vertices} vertices, {d['surface_mean_mm']:.1f} mm mean surface distance to the "
          f"true mesh; contact sheet: {out / 'template' / 'subject_contact.png'}")

    print(f"[3/4] track run: MI + gradual sampling, {a.particles} particles x {a.layers} layers", flush=True)
    run_dir = out / "track"
    kw = dict(config=APFConfig(particles=a.particles, layers=a.layers), likelihood="mi", seed=0, resume=True,
              template_path=str(tpl.resolve()))
    try:
        run(seq, t, run_dir, **kw)
    except InputError as e:
        if "other settings" not in str(e):
            raise
        # a run of an older version of the demo: kept aside (renamed, not deleted), tracked afresh
        k = 1
        while (out / f"track.previous-{k}").exists():
            k += 1
        run_dir.rename(out / f"track.previous-{k}")
        print(f"      an earlier demo's run used other settings: moved to {out / f'track.previous-{k}'}")
        run(seq, t, run_dir, **kw)

    print("[4/4] track eval", flush=True)
    s = evaluate(run_dir, seq, template=t)
    print(f"\nmean joint error {s['mean_mm']:.1f} +- {s['std_mm']:.1f} mm over {s['frames']} frames "
          f"(worst {s['max_frame_mm']:.1f} mm, {s['median_s_per_frame']:.1f} s per frame)")
    print(f"pictures: {s['pictures']}/errors.png and overlay_*.png; poses: {run_dir}/poses.csv, motion.bvh")
    print(f"demo finished in {time.perf_counter() - t_all:.0f} s")
    (out / "demo-summary.json").write_text(json.dumps({"template_surface_mm": d["surface_mean_mm"], **s}, indent=1))
    return 0


def _main() -> int:
    from recon.errors import InputError

    try:
        return main()
    except InputError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(_main())
