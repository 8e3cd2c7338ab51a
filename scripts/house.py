"""The house plan, generated from the code: which module imports which, and how big each is.

    .venv/bin/python scripts/house.py            # rewrite docs/architecture.md
    .venv/bin/python scripts/house.py --check    # exit 1 if docs/architecture.md is stale

The import graph counts every import in a module's file, lazy ones (inside functions) too.
``tests/test_layers.py`` asserts the rules on the same graph: ``recon`` never imports ``track``,
the tracker never imports the synthetic benchmark, no cycles, no module over 300 lines, no class
over 80 lines, no function over 98, a docstring on every public function and class, `zip(strict=)`.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("recon", "track")
DOC = ROOT / "docs" / "architecture.md"
MAX_MODULE_LINES = 300
MAX_CLASS_LINES = 80
MAX_FUNCTION_LINES = 98


def module_name(path: Path) -> str:
    """recon/x.py -> recon.x; track/synth/__init__.py -> track.synth."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_files() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imported(path: Path, mod: str) -> set[str]:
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
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        deps.update(n for n in names if n.split(".")[0] in PACKAGES)
    return deps


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (``from recon import x`` counts as recon.x when
    x is a module)."""
    files = module_files()
    graph = {}
    for mod, path in files.items():
        deps = set()
        for d in _imported(path, mod):
            while d not in files and "." in d:     # from recon.camera import Camera -> recon.camera
                d = d.rpartition(".")[0]
            deps.add(d)
        graph[mod] = deps - {mod}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as a list of modules (first = last), or []."""
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if d not in graph:
                continue
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if state.get(d) is None:
                found = visit(d, stack + [d])
                if found:
                    return found
        state[m] = 2
        return []

    for m in sorted(graph):
        if state.get(m) is None:
            found = visit(m, [m])
            if found:
                return found
    return []


def sizes() -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
    """(lines per module, lines per class as 'module.Class', lines per function or method as
    'module.name' / 'module.Class.name')."""
    lines, classes, functions = {}, {}, {}
    for mod, path in module_files().items():
        text = path.read_text()
        lines[mod] = len(text.splitlines())
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                classes[f"{mod}.{node.name}"] = node.end_lineno - node.lineno + 1
                for m in node.body:
                    if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        functions[f"{mod}.{node.name}.{m.name}"] = m.end_lineno - m.lineno + 1
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                functions[f"{mod}.{node.name}"] = node.end_lineno - node.lineno + 1
    return lines, classes, functions


def undocumented() -> list[str]:
    """Public module-level functions and classes, and public methods of public classes, that have
    no docstring ('module.name')."""
    out = []
    for mod, path in module_files().items():
        for node in ast.parse(path.read_text()).body:
            if not isinstance(node, (ast.FunctionDef, ast.ClassDef)) or node.name.startswith("_"):
                continue
            if ast.get_docstring(node) is None:
                out.append(f"{mod}.{node.name}")
            if isinstance(node, ast.ClassDef):
                out += [f"{mod}.{node.name}.{m.name}" for m in node.body if isinstance(m, ast.FunctionDef)
                        and not m.name.startswith("_") and ast.get_docstring(m) is None]
    return out


def loose_zips() -> list[str]:
    """'module:line' of every ``zip(...)`` without ``strict=`` (parallel lists of unequal length
    would be cut short silently)."""
    out = []
    for mod, path in module_files().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "zip"
                    and not any(k.arg == "strict" for k in node.keywords)):
                out.append(f"{mod}:{node.lineno}")
    return out


def _summary(path: Path) -> str:
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    first = doc.strip().split("\n\n")[0].replace("\n", " ")
    return first.split(". ")[0].rstrip(".") if first else ""


def render() -> str:
    graph, files = import_graph(), module_files()
    lines, classes, functions = sizes()
    cycle = find_cycle(graph)
    upward = sorted(f"{m} -> {d}" for m, ds in graph.items() if m.startswith("recon") for d in ds
                    if d.startswith("track"))
    big = sorted(m for m, n in lines.items() if n > MAX_MODULE_LINES)
    big_classes = sorted(c for c, n in classes.items() if n > MAX_CLASS_LINES)
    big_functions = sorted(f for f, n in functions.items() if n > MAX_FUNCTION_LINES)
    bare = undocumented()
    out = ["# Architecture: the import graph (generated)", "",
           "Written by `.venv/bin/python scripts/house.py` from the code (`--check` says whether it is",
           "stale; `tests/test_layers.py` asserts the rules on the same graph). An edge `a --> b` means",
           "module `a` imports module `b` (lazy imports inside functions count).", "",
           f"- modules: {len(files)} ({sum(m.startswith('recon') for m in files)} in `recon`, "
           f"{sum(m.startswith('track') for m in files)} in `track`)",
           f"- import cycles: {len(cycle) and 1} {('(' + ' -> '.join(cycle) + ')') if cycle else ''}".rstrip(),
           f"- imports against the layer rule (`recon` importing `track`): {len(upward)}",
           f"- modules over {MAX_MODULE_LINES} lines: {len(big)}{(': ' + ', '.join(big)) if big else ''}",
           f"- classes over {MAX_CLASS_LINES} lines: {len(big_classes)}"
           f"{(': ' + ', '.join(f'`{c}`' for c in big_classes)) if big_classes else ''}",
           f"- functions over {MAX_FUNCTION_LINES} lines: {len(big_functions)}"
           f"{(': ' + ', '.join(f'`{c}`' for c in big_functions)) if big_functions else ''}",
           f"- public functions and classes without a docstring: {len(bare)}"
           f"{(': ' + ', '.join(f'`{c}`' for c in bare)) if bare else ''}",
           f"- `zip` calls without `strict=`: {len(loose_zips())}", ""]
    for pkg in PACKAGES:
        mods = sorted(m for m in files if m.split(".")[0] == pkg)
        out += [f"## `{pkg}`", "", "```mermaid", "graph LR"]
        edges = sorted({(m, d if d.split(".")[0] == pkg else d.split(".")[0]) for m in mods for d in graph[m]})
        for m, d in edges:           # in track's graph every recon module is one node, `recon`
            out.append(f"  {m.replace('.', '_')}[{m}] --> {d.replace('.', '_')}[{d}]")
        out += ["```", "", "| module | what it is | imports (project modules) |", "|---|---|---|"]
        for m in mods:
            deps = ", ".join(f"`{d}`" for d in sorted(graph[m])) or "-"
            out.append(f"| `{m}` | {_summary(files[m])} | {deps} |")
        out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    text = render()
    if "--check" in (argv if argv is not None else sys.argv[1:]):
        if not DOC.is_file() or DOC.read_text() != text:
            print(f"{DOC.relative_to(ROOT)} is stale: run .venv/bin/python scripts/house.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text)
    print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
