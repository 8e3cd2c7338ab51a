"""``track batch``'s command: its options checked, then the manifest run on Ray (``track.batch``)."""
from __future__ import annotations

import json
from pathlib import Path


def cmd_batch(a) -> int:
    """``track batch``: every build and take of a manifest on Ray; prints the summary as JSON and returns 1 when a
    take failed, else 0."""
    from recon.errors import InputError
    from recon.progress import teller

    from .manifest import read_manifest

    for name, v, low in (("--workers", a.workers, 1), ("--chunk", a.chunk, 1), ("--overlap", a.overlap, 0),
                         ("--retries", a.retries, 0), ("--threads", a.threads, 1)):
        if v is not None and v < low:
            raise InputError("command line", f"{name} must be at least {low}, got {v}")
    import os

    cpus = a.workers or os.cpu_count() or 1
    if not a.ray and a.threads > cpus:
        raise InputError("command line", f"--threads {a.threads} is more than the {cpus} CPUs the local Ray instance has "
                                         "(--workers): no task could start")
    if a.chunk is not None and a.overlap < 1:
        raise InputError("command line", "--overlap must be at least 1 frame with --chunk: the seams are chosen where "
                                         "two chunks agree on the frames they share")
    if a.chunk is not None and a.overlap >= a.chunk:
        raise InputError("command line", f"--overlap ({a.overlap}) must be smaller than --chunk ({a.chunk})")
    manifest = read_manifest(a.manifest)
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise InputError("command line", "track batch needs Ray: pip install 'ray>=2.9' (or the project's [batch] extra)")
    if a.ray and a.ray != "auto":
        import socket

        host, _, port = a.ray.split("://", 1)[-1].rpartition(":")     # HOST:PORT or ray://HOST:PORT
        try:
            socket.create_connection((host or "127.0.0.1", int(port)), timeout=5).close()
        except (ValueError, OSError) as e:
            raise InputError("command line", f"--ray {a.ray}: no Ray cluster answers there ({e}); give HOST:PORT of a "
                                             "running head node, 'auto', or leave --ray out for a local instance") from None
    from recon.fileio import folder_lock

    from .batch import prepare, run_batch

    prepared = prepare(manifest, Path(a.out).resolve(), a.chunk, a.overlap)   # every check before the lock file is made
    with folder_lock(a.out):
        summary = run_batch(manifest, a.out, address=a.ray, workers=a.workers, chunk=a.chunk, overlap=a.overlap,
                            retries=a.retries, threads=a.threads, say=teller("track batch", quiet=a.quiet),
                            prepared=prepared)
    print(json.dumps(summary, indent=1))
    return 1 if summary["failed"] else 0
