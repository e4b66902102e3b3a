"""The digest of the code a step runs: what cache keys and store plans are made of, so that a
change to the library that can alter a step's output is never served from the cache.

A step is named by its entry modules. Its code is their import closure inside the package —
every ``import archcomplete.x`` / ``from archcomplete.x import y`` at module or function level
(the library imports lazily inside functions), and every string literal naming a package
module (``importlib.import_module("archcomplete.x")``) — plus the packages' ``__init__`` files
that importing runs, the package data (the storage schemas) and the resolved versions of the
dependencies whose behaviour the outputs depend on. Files whose content is the step's shell
but whose imports are not (the command line module, whose commands import everything lazily)
are named separately and count by content only.

Source files rather than the git tree: the digest sees uncommitted edits and works the same in
an installed wheel, where there is no repository.
"""

from __future__ import annotations

import ast
import hashlib
import json
import re
import threading
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path

PACKAGE = "archcomplete"
# dependencies whose versions can change what a step writes (numerics, codecs, tessellation)
DEPENDENCIES = ("numpy", "scipy", "torch", "zarr", "numcodecs", "trimesh", "ifcopenshell", "pymeshlab",
                "scikit-image", "embreex", "DracoPy", "pycollada")
DATA_SUFFIXES = (".json",)
_MODULE_TEXT = re.compile(rf"{PACKAGE}(\.[A-Za-z_]\w*)+")

# the code of each step of the pipeline (flows/pipeline.py, flows/data.py): (closure roots,
# shell files), relative to the package (so this table is not itself read as imports)
_TRAIN = ("train.engine", "train.split", "train.config_file")
_TRAIN_SHELL = ("cli/common.py", "cli/train.py", "train/__main__.py")
STEP_CODE: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "data": (("dataset.build", "store.validate"), ()),
    "vqgan": (("train.vqgan", *_TRAIN), _TRAIN_SHELL),
    "transformer": (("train.transformer", *_TRAIN), _TRAIN_SHELL),
    "upsampler": (("train.upsampler", *_TRAIN), _TRAIN_SHELL),
    "encode": (("train.runs",), ()),
    "evaluate": (("evaluate.suite", "evaluate.report"), ()),
    "designs": (("apps.designs", "train.runs", "upsample.hierarchy"), ()),
}


def package_root() -> Path:
    import archcomplete

    return Path(archcomplete.__file__).resolve().parent


def _module_file(name: str, root: Path) -> Path | None:
    """The file of package module ``name`` under ``root`` (the package folder), or None."""
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


_PARSED: dict[tuple[str, int, int], tuple[str, frozenset[str]]] = {}
# one ast.parse of ours at a time, and again if it fails spuriously: CPython 3.11's AST
# construction keeps its recursion depth per interpreter, so a parse while another thread
# parses (a flow's tasks computing their keys) can fail with "SystemError: AST constructor
# recursion depth mismatch" (python/cpython#106905); each parse starts the count afresh
_PARSING = threading.Lock()


def _ast_of(data: bytes, path: Path) -> ast.Module:
    with _PARSING:
        try:
            return ast.parse(data, filename=str(path))
        except SystemError as exc:   # once more: the next parse counts afresh
            if "recursion depth mismatch" not in str(exc):
                raise
            return ast.parse(data, filename=str(path))


def _parse(path: Path) -> tuple[str, frozenset[str]]:
    """(sha256 of the file, the package module names it imports or names), cached per content."""
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _PARSED:
        data = path.read_bytes()
        names: set[str] = set()
        for node in ast.walk(_ast_of(data, path)):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
                names.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _MODULE_TEXT.fullmatch(node.value):
                names.add(node.value)
        _PARSED[key] = (hashlib.sha256(data).hexdigest(), frozenset(n for n in names if n.split(".")[0] == PACKAGE))
    return _PARSED[key]


def module_closure(entries: Iterable[str], root: Path | None = None) -> list[Path]:
    """The files of ``entries`` and of every package module they import, directly or not,
    with the ``__init__`` of every package on the way; sorted."""
    root = Path(root) if root is not None else package_root()
    seen: set[Path] = set()
    todo = list(entries)
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for k in range(1, len(parts) + 1):           # importing a.b.c runs a, a.b and a.b.c
            path = _module_file(".".join(parts[:k]), root)
            if path is None or path in seen:
                continue
            seen.add(path)
            todo.extend(_parse(path)[1])
    return sorted(seen)


def dependency_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for dist in DEPENDENCIES:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def code_digest(entries: Iterable[str], shell: Iterable[str] = (), root: Path | None = None) -> str:
    """sha256 of the code that ``entries`` run (see the module docstring); ``shell`` files
    (relative to the package folder) count by content, their imports not followed."""
    root = Path(root) if root is not None else package_root()
    files = set(module_closure(entries, root))
    files.update(root / s for s in shell)
    files.update(p for p in root.rglob("*") if p.suffix in DATA_SUFFIXES and p.is_file()
                 and "__pycache__" not in p.parts)
    blob = {"files": {p.relative_to(root).as_posix(): _file_sha(p) for p in sorted(files)},
            "dependencies": dependency_versions()}
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()


def _file_sha(path: Path) -> str:
    return _parse(path)[0] if path.suffix == ".py" else hashlib.sha256(path.read_bytes()).hexdigest()


def step_code_digest(step: str, root: Path | None = None) -> str:
    """The code digest of one pipeline step (a key of ``STEP_CODE``; ``upsampler1``.. name
    the upsampler's)."""
    name = "upsampler" if step.startswith("upsampler") else step
    try:
        entries, shell = STEP_CODE[name]
    except KeyError:
        raise ValueError(f"no code is recorded for step {step!r}; steps: {', '.join(STEP_CODE)}") from None
    return code_digest([f"{PACKAGE}.{e}" for e in entries], shell, root)
