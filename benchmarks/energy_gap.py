"""Does a likelihood see what the tracker got wrong? Full-image energies of a run's estimates
against the ground-truth poses, under several likelihoods.

    .venv/bin/python benchmarks/energy_gap.py RUN --sequence SEQ --template subject.npz
        [--frames 60,90,120] [--likelihoods mi silhouette mi+silhouette]

For each frame: the estimate's mean joint error (and its worst joint), and per likelihood the
energy (every pixel at the working level, no blur) of the estimate and of the true pose (the
template's pose fitted to the true joints), the relative gap, and the views where the truth
scores worse. A likelihood whose gap is a fraction of a per cent on a frame with a joint 300 mm
off cannot steer any search to the truth. ``--limbs``: also the energy of the estimate with one
limb's DOFs set to the truth's, per limb: lower than the estimate's, the search (not the
likelihood) left that limb where it is, whatever the whole poses' energies say. ``--failures``:
the run's search-failure frames (its estimate's energy above the truth's); ``--frames all`` every
tracked frame; ``--truth-pull`` the true pose fitted with another pull towards the last frame's
(what the joint centres leave free, a straight arm's twist, then differs: the spread of the
failure count with the fit). Printed last: in how many frames the estimate's energy is above the
truth's. ``--polish N``: also
N more iterations of the tracker's polish (the compass search on the full-image energy, first
step half the refinement's) from the estimate, and how many frames it takes below the truth.

The true pose is fitted to the true joints in order from frame 0, as `track run` fits it, so
its energies are the run's.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", help="a track run folder whose sequence has ground truth")
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--template", required=True)
    ap.add_argument("--frames", help="comma-separated, or all (default: the five worst frames of the run)")
    ap.add_argument("--likelihoods", nargs="+", default=["mi", "silhouette", "mi+silhouette"])
    ap.add_argument("--limbs", action="store_true", help="also the estimate with each limb set to the truth's")
    ap.add_argument("--failures", action="store_true", help="the run's search-failure frames")
    ap.add_argument("--truth-pull", type=float, default=None,
                    help="fit the true pose with this pull to the last frame's (mm a radian; track run's is 30)")
    ap.add_argument("--polish", type=int, default=0, help="also this many more polish iterations from the estimate")
    a = ap.parse_args()
    import numpy as np

    from recon.errors import InputError
    from recon.skeleton import DOF_GROUPS, DOF_INDEX, JOINTS
    from recon.template import load
    from track.apf import APFConfig
    from track.energy import ParticleEnergy
    from track.likelihood import make_likelihood
    from track.records import load_frames
    from track.refine import pattern_search
    from track.run import ground_truth_poses
    from track.sequence import open_sequence

    try:
        seq, template = open_sequence(a.sequence), load(a.template)
        recs = {r["frame"]: r for r in load_frames(a.run) if not r.get("skipped")}
    except InputError as e:
        print(f"energy_gap: error: {e}", file=sys.stderr)
        return 2
    if not recs:
        print(f"energy_gap: error: {a.run}: holds no tracked frame (not a track run folder?)", file=sys.stderr)
        return 2
    gt_joints = seq.gt_joints
    if gt_joints is None:
        print(f"energy_gap: error: {a.sequence}: has no ground truth (gt/joints.csv)", file=sys.stderr)
        return 2
    if a.frames == "all":
        frames = sorted(recs)
    elif a.frames:
        try:
            frames = [int(f) for f in a.frames.split(",")]
        except ValueError:
            print(f"energy_gap: error: --frames must be comma-separated frame numbers, got {a.frames!r}", file=sys.stderr)
            return 2
        missing = [f for f in frames if f not in recs]
        if missing:
            print(f"energy_gap: error: {a.run}: frames {missing} were not tracked there", file=sys.stderr)
            return 2
    elif a.failures:
        frames = sorted(f for f, r in recs.items() if r.get("diagnostics", {}).get("search_failure"))
        print(f"{a.run}: {len(frames)} search failures in {len(recs)} frames: {frames}")
    else:
        err = {f: float(np.linalg.norm(template.skeleton.joint_centres(np.array(r["pose"])[None])[0] - gt_joints[f],
                                       axis=1).mean()) for f, r in recs.items()}
        frames = sorted(sorted(err, key=err.get)[-5:])
    pull = {} if a.truth_pull is None else {"smooth_mm_per_rad": a.truth_pull}
    truth = ground_truth_poses(seq, template, range(max(frames) + 1), **pull) if frames else {}
    cfg = APFConfig()
    step = 0.5 * cfg.refine_steps()                                    # the polish's first step
    above, below, truth_mm = {n: 0 for n in a.likelihoods}, {n: 0 for n in a.likelihoods}, []
    bgs = np.stack([seq.background(i) for i in range(len(seq.cameras))])
    energies = {n: ParticleEnergy(template, seq.cameras, bgs, make_likelihood(n)) for n in a.likelihoods}
    for f in frames:
        est = np.array(recs[f]["pose"])
        J = np.linalg.norm(template.skeleton.joint_centres(est[None])[0] - gt_joints[f], axis=1)
        truth_mm.append(np.linalg.norm(template.skeleton.joint_centres(truth[f][None])[0] - gt_joints[f], axis=1).mean())
        line = [f"frame {f}: {J.mean():.1f} mm (worst {JOINTS[int(J.argmax())]} {J.max():.0f} mm)"]
        images = seq.frame(f)
        limbs = ("larm", "rarm", "lleg", "rleg") if a.limbs else ()
        poses = [est, truth[f]]
        for limb in limbs:
            cols = [DOF_INDEX[d] for d in DOF_GROUPS[limb]]
            poses.append(est.copy())
            poses[-1][cols] = truth[f][cols]
        for name, en in energies.items():
            level = en.level(images)
            r = en.full(np.stack(poses), level)
            above[name] += r.energies[0] > r.energies[1]
            worse = [seq.camera_names[c] for c in range(r.per_view.shape[1]) if r.per_view[1, c] > r.per_view[0, c]]
            line.append(f"{name}: estimate {r.energies[0]:.4f}, truth {r.energies[1]:.4f} "
                        f"({100 * (r.energies[0] / r.energies[1] - 1):+.1f} %){', truth worse in ' + ' '.join(worse) if worse else ''}")
            line += [f"true {limb} {r.energies[2 + k] - r.energies[0]:+.4f}" for k, limb in enumerate(limbs)]
            if a.polish:
                ref = pattern_search(lambda P, en=en, level=level: en.full(P, level).energies, est, step, a.polish)
                below[name] += ref.energy < r.energies[1]
                line.append(f"{a.polish} more polish iterations: {ref.energy:.4f} ({ref.energy - r.energies[1]:+.4f} "
                            f"from the truth's)")
        print(" | ".join(line), flush=True)
    print("; ".join(f"{n}: the estimate above the truth in {above[n]} of {len(frames)} frames" for n in a.likelihoods)
          + (f" (the truth's joints {np.mean(truth_mm):.2f} mm from the true ones, mean)" if frames else ""))
    if a.polish:
        print("; ".join(f"{n}: {below[n]} of {len(frames)} frames below the truth's energy after {a.polish} more "
                        f"polish iterations" for n in a.likelihoods))
    return 0


if __name__ == "__main__":
    sys.exit(main())
