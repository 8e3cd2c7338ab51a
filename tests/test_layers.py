"""Which module may import which: an executable statement of the layer rules.

* ``recon`` never imports ``track``;
* the tracker (the modules in TRACKER) never imports the synthetic benchmark (``track.synth``),
  nor the demo;
* no import cycles between modules.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRACKER = {"track.annealing", "track.apf", "track.clock", "track.energy", "track.evaluate", "track.levels",
           "track.likelihood", "track.mi", "track.outputs", "track.records", "track.refine", "track.render",
           "track.run", "track.sampling", "track.temporal", "track.views"}
BENCHMARK = {"track.synth", "track.demo"}


def _module(path: Path) -> str:
    """recon/x.py -> recon.x; track/synth/__init__.py -> track.synth."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """module -> the project modules it imports (at any depth of the file: lazy imports count)."""
    graph = {}
    for pkg in ("recon", "track"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            mod = _module(path)
            package = mod if path.stem == "__init__" else mod.rpartition(".")[0]
            deps = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom):
                    if node.level:                      # relative: from .x import y / from .. import y
                        base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                        base = f"{base}.{node.module}" if node.module else base
                        names = [base] if node.module else [f"{base}.{a.name}" for a in node.names]
                    else:
                        names = [node.module or ""]
                    deps.update(n for n in names if n.split(".")[0] in ("recon", "track"))
                elif isinstance(node, ast.Import):
                    deps.update(a.name for a in node.names if a.name.split(".")[0] in ("recon", "track"))
            graph[mod] = {d for d in deps if d != mod}
    return graph


def _in(module: str, packages) -> bool:
    """Whether ``module`` is one of ``packages`` or inside one of them."""
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_recon_never_imports_track():
    bad = {m: sorted(d for d in deps if d.startswith("track")) for m, deps in _imports().items()
           if m.startswith("recon")}
    assert not {m: d for m, d in bad.items() if d}


def test_the_tracker_does_not_import_the_benchmark():
    g = _imports()
    bad = {m: sorted(d for d in g[m] if _in(d, BENCHMARK)) for m in TRACKER if m in g}
    assert not {m: d for m, d in bad.items() if d}
    assert TRACKER <= set(g), sorted(TRACKER - set(g))


def test_no_import_cycles():
    g = _imports()
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(m, stack):
        state[m] = 1
        for d in sorted(g.get(m, ())):
            if d not in g:
                continue
            if state.get(d) == 1:
                cycle.extend(stack[stack.index(d):] + [d] if d in stack else [m, d])
                return True
            if state.get(d) is None and visit(d, stack + [d]):
                return True
        state[m] = 2
        return False

    for m in sorted(g):
        if state.get(m) is None and visit(m, [m]):
            break
    assert not cycle, " -> ".join(cycle)
