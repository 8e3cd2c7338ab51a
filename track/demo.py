"""The demo: everything that exists end to end, on an embedded default, with no arguments.

    python -m track.demo [--out demo-out]

Now: export the generic template (PLY, GLB), synthesise a short 4-camera sequence of
the procedural walk, read it back, and write an overview picture (every camera's first
frame with the ground-truth skeleton drawn over it).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m track.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="demo-out")
    p.add_argument("--frames", type=int, default=12)
    a = p.parse_args(argv)
    out = Path(a.out)

    from recon.fileio import write_image
    from recon.generic import default_template
    from recon.template import export_glb, export_ply

    from .overview import sequence_overview
    from .sequence import open_sequence
    from .synth import SynthConfig, synthesize

    t = default_template()
    export_ply(t, out / "generic_template.ply")
    export_glb(t, out / "generic_template.glb")
    print(f"generic template: {t.n_vertices} vertices, {len(t.faces)} faces -> {out}/generic_template.ply, .glb")

    t0 = time.perf_counter()
    figures = synthesize(SynthConfig(frames=a.frames, cameras=4), out / "synth-walk")
    print(f"synth: {a.frames} frames x 4 cameras in {time.perf_counter() - t0:.1f} s "
          f"({figures['s_per_frame']:.2f} s/frame rendering) -> {out}/synth-walk")

    seq = open_sequence(out / "synth-walk")
    pic = out / "overview.png"
    write_image(pic, sequence_overview(seq, 0))
    print(f"read back: {seq.n_frames} frames, cameras {seq.camera_names}, ground truth {seq.gt_joints.shape}")
    print(f"overview picture (ground-truth skeleton over every camera's first frame): {pic}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
