"""`track batch` on Ray: throughput with 1 and 2 workers, and one long take tracked whole and in chunks.

    .venv/bin/python benchmarks/batch_scale.py throughput [--takes 4] [--frames 30] [--repeats 1] [--work DIR]
    .venv/bin/python benchmarks/batch_scale.py chunks [--frames 600] [--track-frames N] [--chunk 150] [--overlap 10] [--work DIR]

Both make their synthetic takes (4 cameras at --size, the procedural walk) and one template (`recon
build` from the first take's T-pose capture) once in --work, then time `track batch` runs of a
manifest into fresh folders; tracker settings --particles x --layers (small by default: the point
is the batch's overheads and parallelism, not the tracker's accuracy).

* throughput: the same takes with --workers 1 and --workers 2 (each run with its own local Ray
  instance, started and stopped inside the time); prints the wall times, frames per second and
  the ratio (median over --repeats), and checks the two runs' poses are byte-identical.
* chunks: one take tracked as one chunk (one task on both cores), then in chunks of --chunk
  frames overlapping by --overlap (each chunk after the first starting from its own first
  frame's silhouettes; 2 workers of one thread each); prints both mean joint errors, their
  ratio, the wall times, and each seam's agreement.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def make_takes(work: Path, n: int, frames: int, size: tuple[int, int]) -> tuple[list[Path], Path]:
    from recon.build import build
    from track.synth import SynthConfig, synthesize

    takes = []
    for k in range(n):
        d = work / f"take{k}"
        synthesize(SynthConfig(frames=frames, cameras=4, width=size[0], height=size[1], seed=10 + k), d, progress=False)
        takes.append(d)
    tpl = work / "template" / "subject.npz"
    if not tpl.is_file():
        build(takes[0], tpl, quiet=True)
    return takes, tpl


def manifest(work: Path, takes: list[Path], tpl: Path, particles: int, layers: int, name: str,
             frames: int | None = None) -> Path:
    lines = ["[settings]", f"particles = {particles}", f"layers = {layers}", *([f"frames = {frames}"] if frames else []),
             "", "[subjects.s]", f'template = "{tpl}"', ""]
    for t in takes:
        lines += ["[[takes]]", f'sequence = "{t}"', 'subject = "s"', ""]
    path = work / name
    path.write_text("\n".join(lines))
    return path


def timed_batch(m: Path, out: Path, **kw) -> tuple[float, dict]:
    from track.batch import run_batch
    from track.manifest import read_manifest

    if out.exists():
        shutil.rmtree(out)
    t0 = time.perf_counter()
    s = run_batch(read_manifest(m), out, **kw)
    return time.perf_counter() - t0, s


def throughput(a) -> None:
    import numpy as np

    work = Path(a.work)
    takes, tpl = make_takes(work, a.takes, a.frames, a.size)
    m = manifest(work, takes, tpl, a.particles, a.layers, "throughput.toml")
    rows = []
    for rep in range(a.repeats):
        t1, _ = timed_batch(m, work / "out-1", workers=1)
        t2, _ = timed_batch(m, work / "out-2", workers=2)
        same = all((work / "out-1" / "takes" / t.name / "poses.csv").read_bytes()
                   == (work / "out-2" / "takes" / t.name / "poses.csv").read_bytes() for t in takes)
        rows.append({"repeat": rep, "one_worker_s": round(t1, 1), "two_workers_s": round(t2, 1), "ratio": round(t1 / t2, 3),
                     "identical_poses": same})
        print(json.dumps(rows[-1]), flush=True)
    frames = a.takes * a.frames
    r = float(np.median([x["ratio"] for x in rows]))
    print(f"\n{a.takes} takes x {a.frames} frames, 4 cameras at {a.size[0]}x{a.size[1]}, {a.particles} x {a.layers}: "
          f"1 worker {np.median([x['one_worker_s'] for x in rows]):.1f} s ({frames / np.median([x['one_worker_s'] for x in rows]):.2f} frames/s), "
          f"2 workers {np.median([x['two_workers_s'] for x in rows]):.1f} s; throughput ratio {r:.2f} (median of {a.repeats})")


def chunks(a) -> None:
    work = Path(a.work)
    (take,), tpl = make_takes(work, 1, a.frames, a.size)
    m = manifest(work, [take], tpl, a.particles, a.layers, "chunks.toml", frames=a.track_frames)
    t_whole, whole = timed_batch(m, work / "out-whole", workers=2, threads=2)      # one task on both cores
    t_chunk, chunked = timed_batch(m, work / "out-chunked", workers=2, chunk=a.chunk, overlap=a.overlap)
    w, c = whole["takes"][take.name], chunked["takes"][take.name]
    print(json.dumps({"whole": w, "chunked": c}, indent=1))
    print(f"\n{a.track_frames or a.frames} frames of a {a.frames}-frame take, 4 cameras at {a.size[0]}x{a.size[1]}, {a.particles} x {a.layers}: whole take "
          f"{w['mean_mm']:.1f} mm in {t_whole:.0f} s (one task, 2 threads); in {c['chunks']} chunks of {a.chunk} (+{a.overlap}) "
          f"{c['mean_mm']:.1f} mm in {t_chunk:.0f} s (2 workers): ratio {c['mean_mm'] / w['mean_mm']:.3f}; seams "
          + ", ".join(f"frame {s['switch']}: best {s['best_mm']} mm, median {s['median_mm']} mm" for s in c.get("seams", [])))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("part", choices=["throughput", "chunks"])
    ap.add_argument("--takes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=None, help="frames a take (default 30 for throughput, 600 for chunks)")
    ap.add_argument("--size", type=lambda s: tuple(int(v) for v in s.split("x")), default=(320, 240))
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--layers", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--track-frames", type=int, default=None, help="chunks: track only the take's first N frames")
    ap.add_argument("--chunk", type=int, default=150)
    ap.add_argument("--overlap", type=int, default=10)
    ap.add_argument("--work", default=str(ROOT / "out" / "bench-batch"))
    a = ap.parse_args()
    a.frames = a.frames or (30 if a.part == "throughput" else 600)
    a.work = str(Path(a.work) / a.part)
    Path(a.work).mkdir(parents=True, exist_ok=True)
    (throughput if a.part == "throughput" else chunks)(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
