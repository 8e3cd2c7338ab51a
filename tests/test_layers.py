"""Which module may import which: an executable statement of the layer rules.

* ``recon`` never imports ``track``;
* the tracker (the modules in TRACKER) never imports the synthetic benchmark (``track.synth``),
  nor the demo;
* no import cycles between modules.
"""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import house  # noqa: E402  (scripts/house.py: the graph the docs are generated from)

TRACKER = {"track.annealing", "track.apf", "track.clock", "track.energy", "track.evaluate", "track.levels",
           "track.likelihood", "track.mi", "track.outputs", "track.records", "track.refine", "track.render",
           "track.run", "track.sampling", "track.temporal", "track.views"}
BENCHMARK = {"track.synth", "track.demo"}


def _imports() -> dict[str, set[str]]:
    """module -> the project modules it imports (at any depth of the file: lazy imports count)."""
    return house.import_graph()


def _in(module: str, packages) -> bool:
    """Whether ``module`` is one of ``packages`` or inside one of them."""
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_recon_never_imports_track():
    bad = {m: sorted(d for d in deps if d.startswith("track")) for m, deps in _imports().items()
           if m.startswith("recon")}
    assert not {m: d for m, d in bad.items() if d}


def _reach(g: dict[str, set[str]], start: str) -> set[str]:
    """Every module ``start`` imports, directly or through others."""
    seen, todo = set(), [start]
    while todo:
        for d in g.get(todo.pop(), ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_the_tracker_does_not_import_the_benchmark():
    """Not even through another module: a tracker module's whole import closure is benchmark-free."""
    g = _imports()
    assert TRACKER <= set(g), sorted(TRACKER - set(g))
    bad = {m: sorted(d for d in _reach(g, m) if _in(d, BENCHMARK)) for m in TRACKER}
    assert not {m: d for m, d in bad.items() if d}
    assert _reach({"a": {"b"}, "b": {"track.synth.scene"}}, "a") == {"b", "track.synth.scene"}


def test_no_import_cycles():
    assert not house.find_cycle(_imports()), " -> ".join(house.find_cycle(_imports()))


def test_the_cycle_finder_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert house.find_cycle(g) == ["a", "b", "c", "a"] and house.find_cycle({"a": {"b"}, "b": set()}) == []


def test_no_module_is_over_300_lines():
    lines, _, _ = house.sizes()
    assert {m: n for m, n in lines.items() if n > house.MAX_MODULE_LINES} == {}


def test_no_class_over_80_lines_and_no_function_over_98():
    _, classes, functions = house.sizes()
    assert {c: n for c, n in classes.items() if n > house.MAX_CLASS_LINES} == {}
    assert {f: n for f, n in functions.items() if n > house.MAX_FUNCTION_LINES} == {}
    assert functions["track.apf.Tracker.track_frame"] > 10        # methods are counted too


def test_every_public_function_and_class_has_a_docstring():
    assert house.undocumented() == []


def test_every_zip_says_whether_its_lists_must_be_equal():
    assert house.loose_zips() == []


def test_the_architecture_doc_is_generated_from_this_code():
    assert house.DOC.read_text() == house.render(), "docs/architecture.md is stale: run scripts/house.py"
