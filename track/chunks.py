"""Long takes in chunks: the frame ranges that independent runs track, and their records stitched
into one take's outputs.

A take's frames ``[start, stop)`` are cut into chunks of ``size`` frames; each chunk after the first
starts ``overlap`` frames early, from its own first frame (found from the silhouettes: it does not
wait for the previous chunk), so two chunks track the frames of each seam. At a seam the two runs'
joint centres are compared frame by frame (the agreement: mean joint distance, mm); the stitched
take follows the earlier chunk up to the frame where the two agree best and the later one from
there, so each switch happens where the two estimates are closest.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recon.fileio import write_text
from recon.template import Template

from .outputs import write_outputs
from .records import frames_dir, load_frames, write_record

DISAGREE_MM = 50.0   # a seam whose two runs are never closer than this: one of them has lost the body


def plan_chunks(start: int, stop: int, size: int | None, overlap: int) -> list[range]:
    """The frame ranges of the chunks of ``[start, stop)``: one range when ``size`` is None or
    covers it; else chunk ``k`` is ``[start + k size - overlap, start + (k + 1) size)`` (no overlap
    before the first, the last cut at ``stop``). A last chunk that would add no more new frames
    than the overlap is merged into the one before it."""
    if size is None or stop - start <= size:
        return [range(start, stop)]
    if size < 1 or not 0 <= overlap < size:
        raise ValueError(f"chunk size must be >= 1 and the overlap in [0, size), got {size} and {overlap}")
    ends = list(range(start + size, stop, size)) + [stop]
    if len(ends) > 1 and ends[-1] - ends[-2] <= overlap:
        ends.pop(-2)
    begins = [start] + [e - overlap for e in ends[:-1]]
    return [range(b, e) for b, e in zip(begins, ends, strict=True)]


def seam(a: list[dict], b: list[dict]) -> dict:
    """The seam between two chunks' records over their common frames (``a`` the earlier chunk's,
    ``b`` the later's; skipped frames left out): per frame the mean joint distance (mm), the
    frame where the later chunk takes over (the closest one), and whether the two never come
    within ``DISAGREE_MM``."""
    fa = {r["frame"]: r for r in a if not r.get("skipped")}
    fb = {r["frame"]: r for r in b if not r.get("skipped")}
    common = sorted(set(fa) & set(fb))
    if not common:
        first_b = min((r["frame"] for r in b), default=None)
        return {"frames": [], "agreement_mm": [], "switch": first_b, "disagree": True}
    d = [float(np.linalg.norm(np.array(fa[f]["joints"]) - np.array(fb[f]["joints"]), axis=1).mean()) for f in common]
    k = int(np.argmin(d))
    return {"frames": common, "agreement_mm": [round(v, 2) for v in d], "switch": common[k],
            "best_mm": round(d[k], 2), "median_mm": round(float(np.median(d)), 2), "disagree": bool(d[k] > DISAGREE_MM)}


def stitch(chunk_dirs: list[Path], out: Path, template: Template, fps: float) -> list[dict]:
    """The chunks' records (``chunk_dirs``, in order) stitched into ``out``'s frames/ and normal
    outputs (poses.csv, joints.csv, poses.json, diagnostics.json, motion.bvh); returns the seams
    (``seam``), also written to ``out/seams.json``. Records are written only where they differ
    from what ``out`` holds, so a stitch run again changes nothing."""
    runs = [load_frames(d) for d in chunk_dirs]
    seams = [seam(runs[k - 1], runs[k]) for k in range(1, len(runs))]
    chosen: dict[int, dict] = {}
    for k, recs in enumerate(runs):
        lo = seams[k - 1]["switch"] if k > 0 else None
        hi = seams[k]["switch"] if k < len(seams) else None
        for r in recs:
            if (lo is None or r["frame"] >= lo) and (hi is None or r["frame"] < hi):
                chosen[r["frame"]] = {**r, "chunk": k}
    for k in range(1, len(runs)):          # a frame one chunk skipped and its neighbour tracked: the tracked one
        near = {r["frame"]: {**r, "chunk": j} for j in (k - 1, k) for r in runs[j] if not r.get("skipped")}
        for f, r in chosen.items():
            if r.get("skipped") and f in near:
                chosen[f] = near[f]
    frames_dir(out).mkdir(parents=True, exist_ok=True)
    have = {r["frame"]: r for r in load_frames(out)}
    for f in sorted(chosen):
        if have.get(f) != chosen[f]:
            write_record(out, chosen[f])
    write_outputs(out, template, fps)
    write_text(out / "seams.json", json.dumps(seams, indent=1))
    return seams
