"""The demo (`make demo`) end to end with tiny settings: it must finish and say what it measured."""
import json
from pathlib import Path

import pytest


@pytest.mark.slow
def test_the_demo_runs_end_to_end(tmp_path, capsys):
    from track.demo import main

    out = tmp_path / "demo"
    assert main(["--out", str(out), "--frames", "2", "--particles", "30", "--layers", "3"]) == 0
    s = json.loads((out / "demo-summary.json").read_text())
    assert s["frames"] == 2 and s["template_surface_mm"] <= 15.0     # the template fits the true mesh
    assert s["mean_mm"] < 60.0                                       # tracked from the true first pose
    for p in ("overview.png", "template/subject.npz", "template/subject_contact.png", "track/poses.csv",
              "track/motion.bvh"):
        assert (out / p).is_file(), p
    assert (Path(s["pictures"]) / "errors.png").is_file()
    printed = capsys.readouterr().out
    assert "[4/4] track eval" in printed and "mean joint error" in printed
