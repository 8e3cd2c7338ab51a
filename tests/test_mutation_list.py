"""The mutation check (benchmarks/mutation_check.py) stays runnable: every deliberate bug's source
snippet still occurs in its file as often as the harness expects (a refactor that moves one
would otherwise leave that mutation silently impossible to apply)."""
import sys

from conftest import ROOT


def test_every_mutation_snippet_still_applies():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import mutation_check
    finally:
        sys.path.pop(0)
    stale = {m[0]: (ROOT / m[1]).read_text().count(m[2]) for m in mutation_check.MUTATIONS
             if (ROOT / m[1]).read_text().count(m[2]) != m[4]}
    assert stale == {}, stale
    assert len(mutation_check.MUTATIONS) >= 68
