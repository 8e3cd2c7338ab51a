import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

ROOT = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("GSMOCAP_SHARED_DATA", ROOT.parent / "shared" / "data"))


def shared(*parts) -> Path:
    """A path under ../shared/data, or skip the test with the reason."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs the shared data set: {p} is absent")
    return p


@pytest.fixture(scope="session")
def template():
    from recon.generic import default_template

    return default_template()


@pytest.fixture(scope="session")
def skeleton(template):
    return template.skeleton


@pytest.fixture(scope="session")
def synth_seq(tmp_path_factory):
    """A small synthetic sequence at full HumanEva-II size: 4 cameras, 4 frames of the walk."""
    from track.synth import SynthConfig, synthesize

    out = tmp_path_factory.mktemp("synth") / "seq"
    cfg = SynthConfig(frames=4, cameras=4, seed=7)
    synthesize(cfg, out, progress=False)
    return out, cfg


@pytest.fixture(scope="session")
def built(synth_seq, tmp_path_factory):
    """The template recon build makes from the synthetic sequence's T-pose capture, and its path."""
    from recon.build import build
    from recon.template import load

    root, _ = synth_seq
    out = tmp_path_factory.mktemp("tmpl") / "subject.npz"
    build(root, out, quiet=True)
    return load(out), out


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
