"""Motion statistics behind the temporal model's P0 (track.temporal.DEFAULT_SIGMA0).

    .venv/bin/python benchmarks/motion_stats.py [clip.bvh ...]

Retargets CMU clips (default: 131_01-03 in ../shared/data/cmu-mocap) onto the generic skeleton at
60 fps and prints, per DOF, the standard deviation of the frame-to-frame change in each clip, the
largest of them, and the shipped sigma0 with its ratio to that largest (about 2: the margin).
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main(argv: list[str]) -> int:
    import numpy as np

    from recon.generic import default_template
    from recon.skeleton import DOF_NAMES
    from track.motion import retarget
    from track.temporal import DEFAULT_SIGMA0, motion_sigma, sigma_vector

    clips = [Path(p) for p in argv] or sorted((ROOT.parent / "shared" / "data" / "cmu-mocap").glob("131_0*.bvh"))
    if not clips:
        print("no clips: give BVH files or put the CMU clips in ../shared/data/cmu-mocap")
        return 2
    skel = default_template().skeleton
    per_clip = [motion_sigma([retarget(c, skel, fps=60.0)[0]]) for c in clips]
    worst = np.max(per_clip, axis=0)
    ship = sigma_vector(DEFAULT_SIGMA0)
    print("| DOF | " + " | ".join(c.stem for c in clips) + " | largest | sigma0 | sigma0 / largest |")
    print("|---|" + "---|" * (len(clips) + 3))
    for i, name in enumerate(DOF_NAMES):
        cells = " | ".join(f"{s[i]:.4f}" for s in per_clip)
        ratio = f"{ship[i] / worst[i]:.1f}" if worst[i] > 1e-4 else "floor"
        print(f"| {name} | {cells} | {worst[i]:.4f} | {ship[i]:.3f} | {ratio} |")
    print("units: mm for root_t*, radians otherwise; frame-to-frame at 60 fps")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
