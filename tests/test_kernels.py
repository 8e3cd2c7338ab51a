"""The numba kernels are compiled once per machine, not once per run: their disk cache hits.

A kernel that the cache cannot hold (a closure calling a closure, a dynamic global) recompiles in
every process: 6-11 s at the start of every `track run`. The probe tracks one small frame in a
fresh process and sums the seconds numba spends compiling (its ``numba:compile`` events,
outermost only); the second process must spend under a second.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PROBE = r"""
import json, sys, time
from numba.core import event

class Compiles(event.Listener):
    depth, t0, seconds, names = 0, 0.0, 0.0, set()
    def on_start(self, ev):
        if self.depth == 0:
            self.t0 = time.perf_counter()
        self.depth += 1
    def on_end(self, ev):
        self.depth -= 1
        if self.depth == 0:
            self.seconds += time.perf_counter() - self.t0
            self.names.add(getattr(ev.data.get("dispatcher"), "__qualname__", "?"))

listener = Compiles()
event.register("numba:compile", listener)
from recon.generic import default_template
if sys.argv[3] == "run":      # one small frame tracked: every kernel a run uses
    from track.apf import APFConfig
    from track.run import run
    from track.sequence import open_sequence

    run(open_sequence(sys.argv[1]), default_template(), sys.argv[2], seed=0, frames=range(1), progress=False,
        config=APFConfig(particles=12, layers=2, refine_iterations=1))
else:                         # the whole-image rasteriser alone
    from recon.camera import look_at
    from recon.raster import rasterize

    t = default_template()
    rasterize(look_at("c", (0.0, -3000.0, 900.0), (0.0, 0.0, 900.0), width=64, height=48, fov_deg=60.0),
              t.vertices, t.faces)
print(json.dumps({"compile_s": listener.seconds, "compiled": sorted(listener.names)}))
"""


def _probe(seq: Path, out: Path, env: dict, what: str = "run") -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, str(seq), str(out), what], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_second_process_does_not_recompile_the_kernels(synth_seq, tmp_path):
    root, _ = synth_seq
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("NUMBA_DISABLE_JIT", None)
    _probe(root, tmp_path / "a", env)                 # fills the cache if this machine's is empty
    second = _probe(root, tmp_path / "b", env)
    assert second["compile_s"] < 1.0, second


def test_the_probe_sees_a_compilation(synth_seq, tmp_path):
    """With an empty cache folder the probe's listener must report compiling (so the bound above
    can fail): here for the rasteriser alone (the whole run's kernels take 45 s to compile), and
    the same process again with that cache reports none."""
    root, _ = synth_seq
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("NUMBA_DISABLE_JIT", None)
    first = _probe(root, tmp_path / "a", env, "raster")
    assert first["compile_s"] > 1.0 and any("raster" in n for n in first["compiled"]), first
    again = _probe(root, tmp_path / "b", env, "raster")
    assert again["compile_s"] < 0.5 * first["compile_s"], (first, again)
