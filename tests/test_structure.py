"""The package's house: no import cycle between tacmc's modules, the stage folders in the
order of the chain, and every stage documented.

The import graph is read from the source (every ``import``, at module level or inside a
function: a lazy import that closes a cycle is still a cycle of responsibilities). An edge
``a → b`` means module a imports module b (a package's ``__init__`` counts as the package).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "tacmc"

# the chain's stages, lowest first: a stage may import only stages before it (and the
# bottom modules); the edge of the package (cli, the commands) may import anything. results
# (tables, statistics, storage) comes before mc: the engine reduces each chunk with the
# results' streaming statistics as it arrives
BOTTOM = ["tacmc", "tacmc.units", "tacmc.schema", "tacmc.registry", "tacmc.process"]
STAGES = ["tacmc.frames", "tacmc.truth", "tacmc.sensors", "tacmc.nav", "tacmc.chain",
          "tacmc.matching", "tacmc.filters", "tacmc.results", "tacmc.mc", "tacmc.analysis",
          "tacmc.report",
          "tacmc.cli", "tacmc.gather", "tacmc.__main__"]
# a stage's own command line (``python -m tacmc.analysis``) is an edge like the cli: it
# composes the configuration through tacmc.cli
EDGES = ("tacmc.analysis.__main__",)


def _modules() -> dict:
    mods = {}
    for p in ROOT.rglob("*.py"):
        rel = p.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _imports(name: str, path: Path, mods: dict) -> set:
    tree = ast.parse(path.read_text())
    out = set()
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in mods:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def graph() -> dict:
    mods = _modules()
    return {m: _imports(m, p, mods) for m, p in mods.items()}


def find_cycle(g: dict) -> list | None:
    """A cycle of the directed graph ``g`` as a list of nodes, or None."""
    colour, stack = {}, []

    def visit(n):
        colour[n] = 1
        stack.append(n)
        for m in sorted(g.get(n, ())):
            if colour.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in colour:
                c = visit(m)
                if c:
                    return c
        stack.pop()
        colour[n] = 2
        return None

    for n in sorted(g):
        if n not in colour:
            c = visit(n)
            if c:
                return c
    return None


def test_the_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle():
    g = graph()
    # the package root is a facade: besides its bottom part (float64, the version) it
    # re-exports the Python API lazily (tacmc.run, tacmc.load); modules that import the
    # root import that bottom part, so the facade's lazy edges are left out
    g["tacmc"] = {m for m in g["tacmc"] if m in BOTTOM or m == "tacmc.process"}
    # the package root's own set-up imports nothing of tacmc; a package __init__ that
    # re-exports its submodules is an edge package → submodule, never back
    cycle = find_cycle(g)
    assert cycle is None, " → ".join(cycle)


def _stage(mod: str) -> int | None:
    for i, s in enumerate(STAGES):
        if mod == s or mod.startswith(s + "."):
            return i
    return None


def test_stages_import_only_earlier_stages():
    bad = []
    for mod, deps in graph().items():
        i = _stage(mod)
        if i is None or mod in EDGES:
            continue
        for d in deps:
            j = _stage(d)
            if d in BOTTOM or j is None:
                continue
            if j > i and STAGES[i] not in ("tacmc.cli", "tacmc.gather", "tacmc.__main__"):
                bad.append(f"{mod} → {d}")
    assert not bad, bad


def test_bottom_modules_import_no_stage_at_module_level():
    """schema and units sit below every stage (a lazy import of a preset table is allowed)."""
    mods = _modules()
    for name in ("tacmc.schema", "tacmc.units"):
        tree = ast.parse(mods[name].read_text())
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        names = {getattr(n, "module", None) or n.names[0].name for n in top}
        assert not {m for m in names if m and m.startswith("tacmc.")
                    and m != "tacmc.frames.earth"}, (name, names)


@pytest.mark.parametrize("stage", [s for s in STAGES
                                   if (ROOT.parent / s.replace(".", "/")).is_dir()])
def test_every_stage_says_what_enters_and_leaves(stage):
    doc = ast.get_docstring(ast.parse((ROOT.parent / stage.replace(".", "/") / "__init__.py")
                                      .read_text()))
    assert doc and "Enters" in doc and "Leaves" in doc, stage
