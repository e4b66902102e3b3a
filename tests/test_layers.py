"""The layering of the code, read from its imports (every import, including those inside
functions, which is where cycles used to hide):

    base -> geometry -> voxels/formats -> dataset/store -> models -> train/upsample
         -> apps/evaluate -> flows/cli

A module imports only from its own layer or the layers before it, so nothing in the library
reaches up into ``flows/`` or the command line, and no two packages import each other, even
within a layer. The layers are named by module prefixes below; a new top-level module or
package fails the first test until it is given a layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# (layer, module prefixes); the longest prefix that matches a module decides its layer
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("archcomplete", "archcomplete.errors", "archcomplete.design_space", "archcomplete.files",
              "archcomplete.settings")),
    ("geometry", ("archcomplete.geometry", "archcomplete.config", "archcomplete.realdata")),
    ("voxels/formats", ("archcomplete.voxels", "archcomplete.formats")),
    ("dataset/store", ("archcomplete.store", "archcomplete.dataset")),
    ("models", ("archcomplete.models",)),
    ("train/upsample", ("archcomplete.train", "archcomplete.upsample", "archcomplete.pretrained")),
    ("apps/evaluate", ("archcomplete.apps", "archcomplete.evaluate", "archcomplete.viewer", "archcomplete.tour")),
    # entry points: a __main__ is a command line (torchrun -m archcomplete.train, python -m archcomplete)
    ("flows/cli", ("archcomplete.cli", "archcomplete.__main__", "archcomplete.train.__main__", "flows")),
]
RANK = {name: i for i, (name, _) in enumerate(LAYERS)}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def sources() -> dict[str, Path]:
    files = [*REPO.glob("archcomplete/**/*.py"), *REPO.glob("flows/**/*.py")]
    return {module_name(p): p for p in sorted(files)}


def imports(module: str, path: Path) -> set[str]:
    """Every project module ``module`` imports, at the top or inside a function."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found |= {f"{target}.{a.name}" for a in node.names}   # `from pkg import module`
    known = sources()
    return {name for name in found if name in known and name != module}


def layer_of(module: str) -> str:
    best = max(((p, name) for name, prefixes in LAYERS for p in prefixes
                if module == p or module.startswith(p + ".")), key=lambda x: len(x[0]), default=None)
    if best is None:
        raise AssertionError(f"{module} has no layer: add its prefix to LAYERS in {Path(__file__).name}")
    return best[1]


def package_of(module: str) -> str:
    """The unit of the cycle check: a subpackage of archcomplete (archcomplete.train), a
    top-level module (archcomplete.config), or flows."""
    parts = module.split(".")
    if parts[-1] == "__main__":   # an entry point stands on its own, as in the layers
        return module
    if parts[0] == "flows":
        return "flows"
    if len(parts) >= 2 and (REPO / "archcomplete" / parts[1]).is_dir():
        return ".".join(parts[:2])
    return module


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return {m: imports(m, p) for m, p in sources().items()}


def test_every_module_has_a_layer(graph):
    for module in graph:
        layer_of(module)


def test_no_module_imports_from_a_later_layer(graph):
    upward = sorted(f"{m} ({layer_of(m)}) imports {t} ({layer_of(t)})"
                    for m, targets in graph.items() for t in targets if RANK[layer_of(t)] > RANK[layer_of(m)])
    assert not upward, "imports against the layering:\n" + "\n".join(upward)


def test_no_package_level_cycle(graph):
    edges: dict[str, set[str]] = {}
    why: dict[tuple[str, str], str] = {}
    for m, targets in graph.items():
        for t in targets:
            a, b = package_of(m), package_of(t)
            if a != b and b != "archcomplete":   # the package root (its version) is below everything
                edges.setdefault(a, set()).add(b)
                why.setdefault((a, b), f"{m} -> {t}")
    cycles = [sorted(c) for c in strongly_connected(edges) if len(c) > 1]
    described = [" -> ".join(f"{a} ({why[(a, b)]})" for a, b in zip(cycle, cycle[1:]))
                 for cycle in (shortest_cycle(edges, comp[0], set(comp)) for comp in cycles)]
    assert not cycles, "package-level import cycles (one of each shown):\n" + "\n".join(described)


def shortest_cycle(edges: dict[str, set[str]], start: str, within: set[str]) -> list[str]:
    """start -> ... -> start, the fewest steps, through ``within`` only (breadth first)."""
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(edges.get(v, ())):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if w in within and w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"{start} is on no cycle")


def strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of a directed graph."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(comp)

    for v in sorted(set(edges) | {w for ws in edges.values() for w in ws}):
        if v not in index:
            visit(v)
    return out


def test_the_check_sees_a_cycle_and_an_upward_import():
    """The checks themselves: a two-package cycle and a library module importing a flow."""
    assert [sorted(c) for c in strongly_connected({"a": {"b"}, "b": {"a"}, "c": {"a"}}) if len(c) > 1] == [["a", "b"]]
    assert RANK[layer_of("archcomplete.geometry.ingest")] < RANK[layer_of("flows.pipeline")]
    assert layer_of("archcomplete.train.__main__") == "flows/cli" and layer_of("archcomplete.train.engine") == \
        "train/upsample"
