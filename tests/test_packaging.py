"""An installed copy works away from the source tree: the assets are package data, one version."""
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_the_wheel_carries_the_assets_and_runs_outside_the_checkout(tmp_path):
    pytest.importorskip("wheel", reason="building a wheel needs the 'wheel' package (pip install -e '.[test]')")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-build-isolation", "--no-deps", "-q", "-w",
                        str(tmp_path / "whl"), str(ROOT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = (tmp_path / "whl").glob("gsmocap-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    assert "recon/assets/generic_template.npz" in names and "recon/assets/makehuman_body.npz" in names
    assert any(n.endswith(".dist-info/LICENSE") for n in names)
    sources = {q.relative_to(ROOT).as_posix() for pkg in ("recon", "track") for q in (ROOT / pkg).rglob("*.py")}
    assert sources <= set(names), sorted(sources - set(names))   # every module, subpackages too
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(tmp_path / "site"),
                        str(whl)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    run = lambda *a: subprocess.run([sys.executable, "-m", *a], capture_output=True, text=True, cwd=tmp_path, env=env)
    r = run("recon.cli", "info", "default")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["vertices"] == 4002
    r = run("track.cli", "--version")
    import recon

    assert r.stdout.strip() == f"track {recon.__version__}"
    where = subprocess.run([sys.executable, "-c", "import recon.generic as g; print(g.ASSETS)"],
                           capture_output=True, text=True, cwd=tmp_path, env=env)
    assert str(tmp_path / "site") in where.stdout       # the installed copy's assets, not the checkout's
