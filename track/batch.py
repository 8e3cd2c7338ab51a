"""Many takes, and long takes in chunks, on Ray (``track batch MANIFEST.toml -o OUT``).

Every ``recon build`` of the manifest's subjects and every chunk of every take (``track.chunks``)
is a Ray task; a chunk's task waits for its subject's template. Without an address a local Ray
instance is started on this machine (``workers`` CPUs); with one (``"auto"`` or ``host:port``)
the batch joins that cluster, whose nodes must have this package installed and see the same
paths. Each task runs with ``threads`` CPU threads and takes as many of Ray's CPUs.

The output folder holds ``subjects/<name>/subject.npz`` (built templates), ``takes/<name>/`` (the
take's normal run outputs: a `track run` folder when the take is one chunk, else the stitched
records and outputs with ``seams.json``), ``takes/<name>/chunks/NNN/`` (each chunk's run: it starts from its first frame's silhouettes, or
from the take's ``init`` poses file when it has one) and
``summary.json``. Faults: a task whose worker dies is retried up to ``retries`` times and resumes
from its chunk's records (a finished frame is never tracked again); a task that fails on its
input is not retried; a batch run again into the same folder (same manifest and chunking) skips
whatever is finished. Nothing is written before the manifest and every input it names are checked.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from recon.errors import InputError
from recon.fileio import read_json, refuse_overwriting, write_text

from .chunks import plan_chunks, stitch
from .manifest import Manifest, Take

STATE = "batch.json"


def _build_task(capture: str, out: str, frame: int | None, threads: int) -> str:
    """Ray task: ``recon build`` of one subject, unless its template is there already; its path."""
    _threads(threads)
    if not Path(out).is_file():
        from recon.build import build

        build(capture, out, quiet=True, frame=frame)
    return out


def _track_task(template: str, take: dict, frames: tuple[int, int], init: str | None, out: str, threads: int) -> dict:
    """Ray task: ``track run`` of one chunk into ``out``, resumed from whatever records it has."""
    _threads(threads)
    from recon.template import load

    from .apf import APFConfig
    from .run import run
    from .sequence import open_sequence

    t0 = time.perf_counter()
    seq = open_sequence(take["sequence"])
    res = run(seq, load(template), out, config=APFConfig(**take["config"]), likelihood=take["likelihood"],
              seed=take["seed"], frames=range(*frames), cameras=take["cameras"], init=init, resume=True, progress=False,
              template_path=template)
    return {**res, "out": out, "frames": list(frames), "wall_s": round(time.perf_counter() - t0, 2), "pid": os.getpid()}


def _threads(n: int) -> None:
    import numba

    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))


def plan(manifest: Manifest, out: Path, chunk: int | None, overlap: int) -> dict:
    """What the batch will do, as plain data (also its resume state): subjects to build, and per
    take its settings and chunks (frame ranges, init, run folder)."""
    takes = {}
    for t in manifest.takes:
        ranges = plan_chunks(t.start, t.stop, chunk, overlap)
        folder = out / "takes" / t.name
        dirs = [folder] if len(ranges) == 1 else [folder / "chunks" / f"{k:03d}" for k in range(len(ranges))]
        takes[t.name] = {"take": _take_dict(t), "chunks": [
            {"frames": [r.start, r.stop], "init": t.init if k == 0 or _is_pose_file(t.init) else "auto", "out": str(d)}
            for k, (r, d) in enumerate(zip(ranges, dirs, strict=True))]}
    subjects = {s.name: {"template": str(s.template) if s.template else str(out / "subjects" / s.name / "subject.npz"),
                         "capture": str(s.capture) if s.capture else None, "frame": s.frame}
                for s in manifest.subjects.values()}
    return {"manifest": str(manifest.path), "manifest_sha1": hashlib.sha1(manifest.path.read_bytes()).hexdigest(),
            "chunk": chunk, "overlap": overlap, "subjects": subjects, "takes": takes}


def _is_pose_file(init: str | None) -> bool:
    return init is not None and init not in ("auto", "tpose")


def check_inputs(p: dict) -> None:
    """What a task would find wrong, found before any task runs: each given template loads; a
    subject built from a sequence's frame has that frame; a take's ``init`` poses file has a
    finite row for the first frame of every chunk (one row is taken for the first chunk's start,
    as ``track run --init`` does). InputError naming the file."""
    from recon.template import load

    from . import posefile
    from .sequence_meta import read_meta

    for name, sub in p["subjects"].items():
        if not sub["capture"]:
            load(sub["template"])
        elif sub["frame"] is not None and (Path(sub["capture"]) / "meta.json").is_file():
            n = read_meta(Path(sub["capture"]))[2]
            if sub["frame"] >= n:
                raise InputError(Path(sub["capture"]), f"subject {name!r} is to be built from frame {sub['frame']}, "
                                                       f"but the sequence has {n} frames")
    from recon.images import image_file_problem

    from .sequence import open_sequence

    for name, t in p["takes"].items():
        seq = open_sequence(t["take"]["sequence"], check_all_frames=False)
        for c in t["chunks"][1:]:       # a chunk starts from its first frame: that one cannot be skipped
            cams = [seq.camera(n) for n in (t["take"]["cameras"] or seq.camera_names)]
            for cam in cams:
                if cam.name not in seq._videos:
                    why = image_file_problem(seq.image_path(cam.name, c["frames"][0]), (cam.width, cam.height))
                    if why:
                        raise InputError(seq.image_path(cam.name, c["frames"][0]),
                                         f"{why}; take {name!r} starts a chunk at this frame (give another --chunk)")
        init = t["take"]["init"]
        if not _is_pose_file(init):
            continue
        frames, poses = posefile.read_poses(init)
        if len(poses) == 0:
            raise InputError(Path(init), "no poses")
        for k, c in enumerate(t["chunks"]):
            f = c["frames"][0]
            rows = np.flatnonzero(frames == f)
            if len(rows) and not np.all(np.isfinite(poses[rows[0]])):
                raise InputError(Path(init), f"its row for frame {f}, where take {name!r} starts a chunk, has no estimate")
            if not len(rows) and (k > 0 or len(poses) > 1):
                raise InputError(Path(init), f"has no row for frame {f}, where take {name!r} starts "
                                             f"{'a chunk' if len(t['chunks']) > 1 else 'tracking'}")


def _take_dict(t: Take) -> dict:
    return {"name": t.name, "sequence": str(t.sequence), "subject": t.subject, "start": t.start, "stop": t.stop,
            "seed": t.seed, "likelihood": t.likelihood, "init": t.init, "cameras": t.cameras, "config": asdict(t.config)}


def prepare(manifest: Manifest, out: Path, chunk: int | None, overlap: int) -> dict:
    """The plan, checked before anything is written: every input (``check_inputs``) and ``out``
    (``check_out``)."""
    p = plan(manifest, out, chunk, overlap)
    check_inputs(p)
    check_out(p, out)
    return p


def check_out(p: dict, out: Path) -> None:
    """InputError unless ``out`` can take the batch ``p``: empty, missing or a batch of the same plan
    (then it resumes), and in none of the plan's inputs."""
    inputs = [Path(p["manifest"])] + [Path(t["take"]["sequence"]) for t in p["takes"].values()]
    inputs += [Path(s["capture"]) for s in p["subjects"].values() if s["capture"]]
    inputs += [Path(s["template"]) for s in p["subjects"].values() if not s["capture"]]
    refuse_overwriting([out], inputs)
    if out.exists() and not out.is_dir():
        raise InputError(out, "is a file; give a folder")
    if out.is_dir() and any(out.iterdir()):
        state = out / STATE
        if not state.is_file():
            raise InputError(out, "output folder is not empty and holds no batch; give an empty or new folder")
        if read_json(state, what="batch state") != p:
            raise InputError(state, "the batch in this folder had another manifest, chunking or settings; "
                                    "give another folder")


def run_batch(manifest: Manifest, out: str | Path, *, address: str | None = None, workers: int | None = None,
              chunk: int | None = None, overlap: int = 10, retries: int = 2, threads: int = 1, say=None,
              prepared: dict | None = None) -> dict:
    """Run every build and chunk of ``manifest`` into ``out`` on Ray (see the module docstring);
    returns the summary (also ``out/summary.json``). ``say(line)`` hears the progress. ``prepared``:
    the plan ``prepare`` gave for these arguments (its inputs are then not checked again; ``out``
    is, as another batch may have written there since)."""
    import ray

    say = say or (lambda _: None)
    out = Path(out).resolve()
    if prepared is None:
        p = prepare(manifest, out, chunk, overlap)
    else:
        p = prepared
        check_out(p, out)
    t0 = time.perf_counter()
    env = {"env_vars": {"OMP_WAIT_POLICY": "PASSIVE", "OPENBLAS_NUM_THREADS": "1", "TQDM_DISABLE": "1"}}
    if address:
        ray.init(address=address, runtime_env=env, log_to_driver=False, configure_logging=False)
    else:
        ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False, runtime_env=env, log_to_driver=False,
                 configure_logging=False)
    out.mkdir(parents=True, exist_ok=True)          # Ray is up: the batch's state, to resume by
    write_text(out / STATE, json.dumps(p, indent=1))
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():   # Ray's own SIGTERM handler dumps its stacks:
        from recon.cli import _terminate                          # stop as Ctrl-C does, Ray shut down below

        signal.signal(signal.SIGTERM, _terminate)
    try:
        build = ray.remote(num_cpus=threads, max_retries=retries, retry_exceptions=False)(_build_task)
        track = ray.remote(num_cpus=threads, max_retries=retries, retry_exceptions=False)(_track_task)
        templates = {}
        for name, s in p["subjects"].items():
            if s["capture"]:
                Path(s["template"]).parent.mkdir(parents=True, exist_ok=True)
                templates[name] = build.remote(s["capture"], s["template"], s["frame"], threads)
            else:
                templates[name] = s["template"]
        pending = {}
        for name, t in p["takes"].items():
            for k, c in enumerate(t["chunks"]):
                ref = track.remote(templates[t["take"]["subject"]], t["take"], tuple(c["frames"]), c["init"], c["out"],
                                   threads)
                pending[ref] = (name, k)
        results, failures = _collect(ray, pending, p, say)
    finally:
        ray.shutdown()
    summary = summarise(p, results, failures, time.perf_counter() - t0)
    write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def _collect(ray, pending: dict, p: dict, say) -> tuple[dict, dict]:
    """Wait for every chunk; stitch each take once its chunks are in. Returns the chunk results
    ``{take: {k: result}}`` and the failures ``{take: message}``."""
    from recon.template import load

    from .sequence import open_sequence

    results: dict[str, dict] = {n: {} for n in p["takes"]}
    failures: dict[str, str] = {}
    total, done = len(pending), 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        name, k = pending.pop(ready[0])
        done += 1
        chunks = p["takes"][name]["chunks"]
        try:
            r = ray.get(ready[0])
        except Exception as e:      # the task's own error (an InputError), or its worker lost after every retry
            cause = getattr(e, "cause", None)
            if isinstance(cause, InputError):
                why = str(cause)
            else:
                c = cause if cause is not None else e
                why = f"{type(c).__name__}: {(str(c).splitlines() or [''])[0]}"
            failures[name] = f"chunk {k + 1}/{len(chunks)}: {why}"
            say(f"[{done}/{total}] {name} chunk {k + 1}/{len(chunks)} FAILED: error: {why}")
            continue
        results[name][k] = r
        say(f"[{done}/{total}] {name} chunk {k + 1}/{len(chunks)}: frames {r['frames'][0]}..{r['frames'][1] - 1}, "
            f"{r['frames_tracked']} tracked now, {r['wall_s']:.0f} s")
        if len(results[name]) == len(chunks) and len(chunks) > 1 and name not in failures:
            t = p["takes"][name]
            tpl = p["subjects"][t["take"]["subject"]]["template"]
            try:
                seams = stitch([Path(c["out"]) for c in chunks], Path(chunks[0]["out"]).parent.parent, load(tpl),
                               open_sequence(t["take"]["sequence"], check_all_frames=False).fps)
            except (InputError, OSError) as e:
                failures[name] = f"stitch: {e}"
                say(f"{name}: stitching FAILED: error: {e}")
                continue
            for s in seams:
                if s["disagree"]:
                    say(f"warning: {name}: the chunks meeting at frame {s['switch']} never agree within 50 mm "
                        f"(best {s.get('best_mm')} mm): one of them lost the body")
    return results, failures


def summarise(p: dict, results: dict, failures: dict, wall: float) -> dict:
    """Per take: frames, skipped frames, the mean joint error and search failures where the
    sequence has ground truth, the seams' agreement, tracking seconds; and the batch's wall time."""
    from .records import load_frames

    takes = {}
    for name, t in p["takes"].items():
        folder = Path(t["chunks"][0]["out"]) if len(t["chunks"]) == 1 else Path(t["chunks"][0]["out"]).parent.parent
        row = {"frames": t["take"]["stop"] - t["take"]["start"], "chunks": len(t["chunks"]), "out": str(folder)}
        if name in failures:
            row["failed"] = failures[name]
        else:
            recs = load_frames(folder)
            row["skipped"] = sum(bool(r.get("skipped")) for r in recs)
            errs = [r["diagnostics"]["mean_mm"]["estimate"] for r in recs if "mean_mm" in r.get("diagnostics", {})]
            if errs:
                row["mean_mm"] = round(float(np.mean(errs)), 2)
                row["search_failures"] = sum(bool(r["diagnostics"].get("search_failure")) for r in recs)
            if (folder / "seams.json").is_file():
                row["seams"] = [{"switch": s["switch"], "best_mm": s.get("best_mm"), "median_mm": s.get("median_mm")}
                                for s in read_json(folder / "seams.json", what="seams", expect=None)]
        row["seconds"] = round(sum(r["seconds"] for r in results.get(name, {}).values()), 1)
        takes[name] = row
    return {"takes": takes, "failed": sorted(failures), "wall_s": round(wall, 1)}
