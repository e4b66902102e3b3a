"""Files written whole or not at all, the digest a file is named by, and files read only
when their size is within a limit.

Every writer in the project writes to a temporary name beside its target and renames it into
place (one atomic step on a file system): a reader, or a run killed in the middle, never sees
half a file, and a failed write leaves nothing behind. An output place that cannot be written
(a file where a folder must go, a folder where a file must go) is refused in one line, and
``check_output_place`` lets a long job refuse it before it starts.
"""

from __future__ import annotations

import hashlib
import os
import re
import secrets
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from archcomplete.errors import InputError, parse_json


def make_folder(folder: str | Path) -> Path:
    """``folder`` and its parents, made where missing. An output place that cannot be a
    folder (it, or a folder above it, is a file; a parent the system will not make) is the
    user's to fix, so it is one line (``InputError``) instead of mkdir's traceback. Faults
    with a cause of their own (permission denied, no space) keep propagating as themselves,
    for ``faults`` to report."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError, FileNotFoundError) as exc:
        _refuse_a_file_in_the_way(folder)
        made = Path(exc.filename) if exc.filename else folder
        what = "" if made == folder else f"{made} "
        raise InputError(folder, f"cannot be made a folder: {what}cannot be created ({exc.strerror}); "
                                 "choose another output place") from None
    return folder


def check_output_place(target: str | Path, folder: bool, store: bool = False) -> Path:
    """Refuse, before any work, an output ``target`` (a folder when ``folder``, else a file;
    ``store``: a Zarr store of its own) that could not be written, or would be written into a
    Zarr store: a long job (detailing to 512^3) should not fail at its end over the name it
    was given. Leaves nothing behind (``_refuse_unwritable`` removes its probe)."""
    target = require_folder_place(target) if folder else require_file_place(target)
    _refuse_a_file_in_the_way(target.parent)
    refuse_inside_store(target, itself=folder and not store)
    _refuse_unwritable(target, target if folder else target.parent)
    return target


def _refuse_unwritable(target: Path, place: Path) -> None:
    """Refuse ``target`` when the nearest folder of ``place`` that exists takes no new file
    (permission denied, a read-only file system). Told by making one empty file there and
    removing it: modes cannot tell (root passes them all, and a read-only mount or /sys does
    not take its files), and a detail to 512^3 failed only at its end, its minutes lost."""
    import tempfile

    existing = next((p for p in (place, *place.parents) if p.is_dir()), None)
    if existing is None:
        return
    try:
        handle, probe = tempfile.mkstemp(prefix=".archcomplete-probe-", dir=existing)
    except OSError as exc:
        where = "" if existing == place else f" ({existing}, the nearest folder of it that exists)"
        raise InputError(target, f"cannot be written: no file can be made in {place}{where}: {exc.strerror}; "
                                 "choose another output place") from None
    os.close(handle)
    os.unlink(probe)


def store_row(spec: str | Path) -> tuple[str, str] | None:
    """(store, row) of an input spelt ``STORE.zarr#N``; None for any other input, a file
    with a ``#`` in its name (``h#2.obj``) among them."""
    text = str(spec)
    if "#" in text and text.split("#", 1)[0].rstrip("/").endswith(".zarr"):
        store, row = text.split("#", 1)
        return store, row
    return None


def input_path(spec: str | Path) -> Path:
    """The file or folder an input names: a store row's store, anything else itself."""
    row = store_row(spec)
    return Path(row[0]) if row else Path(str(spec))


def refuse_overwriting_input(target: str | Path, *sources: str | Path) -> None:
    """Refuse, before any work, an output that is one of the command's input files:
    ``convert house.ifc --out house.ifc`` replaced the user's model (walls, doors, storeys,
    everything BIM holds) with its voxel export, and nothing of the original was left."""
    from archcomplete.errors import OptionError

    out = Path(target)
    for source in sources:
        path = input_path(source)
        try:
            same = out.exists() and path.exists() and os.path.samefile(out, path)
        except OSError:
            same = False
        if same:
            raise OptionError(f"--out {target} is the input {source}: writing it would replace the file it was "
                              "read from; choose another --out")


def refuse_inside_store(target: str | Path, itself: bool = True) -> None:
    """Refuse an output that lies inside a Zarr store (a folder holding ``zarr.json``), or,
    with ``itself``, is one: a run, report or batch of designs written there (``--out`` given
    the store that ``--data`` names) would mix its files into the store's. A store output
    (``itself=False``) may replace a store, never go inside one."""
    target = Path(target)
    store = next((p for p in ((target,) if itself else ()) + tuple(target.parents) if (p / "zarr.json").is_file()),
                 None)
    if store is not None:
        where = "is a Zarr store" if store == target else f"lies inside the Zarr store {store}"
        raise InputError(target, f"{where}; this output goes outside it: choose another output place")


def _refuse_a_file_in_the_way(folder: Path) -> None:
    """Refuse ``folder`` when it, or the nearest of its parents that exists, is a file."""
    blocker = next((p for p in (folder, *folder.parents) if p.exists() or p.is_symlink()), None)
    if blocker is not None and not blocker.is_dir():
        what = "is a file" if blocker == folder else f"lies under {blocker}, which is a file"
        raise InputError(folder, f"cannot be made a folder: it {what}; choose another output place")


def require_file_place(target: str | Path) -> Path:
    """Refuse, in one line, a file output whose place holds a folder."""
    target = Path(target)
    if target.is_dir():
        raise InputError(target, "is a folder; name a file to write (a folder is never replaced by a file)")
    return target


def require_folder_place(target: str | Path) -> Path:
    """Refuse, in one line, a folder output (a store, a detail result) whose place holds a
    file: replacing a folder is what ``--overwrite`` means, replacing someone's file is not."""
    target = Path(target)
    if (target.exists() or target.is_symlink()) and not target.is_dir():
        raise InputError(target, "is a file, not a folder; choose another output place (a file is never "
                                 "replaced by a folder)")
    return target


@contextmanager
def replacing(target: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside ``target`` for the block to write; renamed onto ``target``
    when the block ends, removed when it raises. ``suffix`` ends the temporary name (some
    writers choose a format by it, or append their own when it is missing: ``.npy``)."""
    target = require_file_place(target)
    make_folder(target.parent)
    # a name no other writer picks (not mkstemp's: its files are private to the user, and the
    # renamed file would stay so, unlike every other output)
    tmp = target.with_name(f"{target.name}.{os.getpid()}-{secrets.token_hex(4)}{suffix}")
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def replacing_folder(target: str | Path, tmp_name: str | None = None) -> Iterator[Path]:
    """A temporary folder path beside ``target`` (not yet created: the block makes it, e.g. as a
    Zarr store); moved onto ``target`` (replacing a folder there) when the block ends, removed
    when it raises. ``tmp_name`` names it (default: ``TARGET.tmpPID``); a leftover of that name
    is removed first, and with the default, those of killed writers."""
    target = require_folder_place(target)
    make_folder(target.parent)
    tmp = target.with_name(tmp_name or f"{target.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    if tmp_name is None:
        remove_dead_writers_folders(target)
    try:
        yield tmp
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        _remove_tree(tmp)
        raise


def remove_dead_writers_folders(target: Path) -> None:
    """Remove the ``TARGET.tmpPID`` folders of writers that no longer run (a detail result at
    512^3 killed with SIGKILL or by the OOM killer: no clean-up ran, and the next writer's
    PID differs). A folder whose PID is alive is left: it may be another writer's."""
    pattern = re.compile(re.escape(target.name) + r"\.tmp(\d+)")
    for p in target.parent.iterdir():
        m = pattern.fullmatch(p.name)
        if m and p.is_dir() and not _alive(int(m.group(1))):
            _remove_tree(p)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # another user's process
        return True
    return True


_TEMPORARY = re.compile(r".+\.\d+-[0-9a-f]{8}\.tmp")   # replacing()'s names, with its default suffix


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporary files ``replacing`` left in ``folder`` when its writer was killed
    (SIGKILL, the OOM killer: no clean-up runs), a checkpoint's full size each. Call it only
    while holding the folder (``folder_lock``): then no writer of them is alive."""
    stale = [p for p in Path(folder).iterdir() if p.is_file() and _TEMPORARY.fullmatch(p.name)]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def _remove_tree(path: Path, attempts: int = 20, settle_s: float = 0.05) -> None:
    """Remove a folder that writes still finishing in other threads (Zarr's I/O loop goes on
    with a write's other chunks after one fails) may add to: until it stays gone."""
    for _ in range(attempts):
        shutil.rmtree(path, ignore_errors=True)
        time.sleep(settle_s)
        if not path.exists():
            return


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """``data`` as the whole file ``path``, or nothing."""
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """``text`` as the whole file ``path``, or nothing."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding=encoding)
    return Path(path)


def sha256_of(path: str | Path) -> str:
    """The file's sha256, read in 1 MB blocks (house sources, checkpoints, token files)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def folder_sha256(folder: str | Path) -> str:
    """One sha256 of a folder's files, their paths relative to it and their contents in sorted
    order: the digest of a detail result, a Zarr folder with no single file to hash."""
    folder = Path(folder)
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(path.relative_to(folder).as_posix().encode() + b"\0" + bytes.fromhex(sha256_of(path)))
    return h.hexdigest()


CONFIG_MAX_BYTES = 1 << 20   # a config is a page of text; a large file given as one was read whole (1 GB: 11 s, 2.3 GB)


def listed_names(manifest: str | Path, key: str, rows: str | None = None) -> set[str]:
    """The names under ``key`` in the rows of a JSON manifest an earlier run wrote (a list of
    objects, or such a list under ``rows`` of an object): what the next run there may replace.
    Only plain names of the manifest's folder count, so no row reaches outside it; a missing,
    unreadable or foreign manifest lists nothing."""
    try:
        data = parse_json(Path(manifest).read_text())
    except (OSError, ValueError):
        return set()
    if rows is not None:
        data = data.get(rows) if isinstance(data, dict) else None
    if not isinstance(data, list):
        return set()
    names = {row.get(key) for row in data if isinstance(row, dict)}
    return {x for x in names if isinstance(x, str) and x and Path(x).name == x}


def read_bytes_bounded(path: str | Path, limit: int, kind: str) -> bytes:
    """The file's bytes, refusing a missing file or one over ``limit`` before reading it."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(path, "no such file") from None       # as the npz, mesh and token readers say it
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror})") from None
    if size > limit:
        limit_text = f"{limit >> 20} MB" if limit >= 1 << 20 else f"{limit} byte"
        raise InputError(path, f"{size} bytes is over the {limit_text} limit for {kind} files")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror or exc.__class__.__name__})") from None


def read_config_text(path: str | Path, kind: str = "config") -> str:
    """A config file's text (UTF-8), refusing one over ``CONFIG_MAX_BYTES`` before reading it."""
    try:
        return read_bytes_bounded(path, CONFIG_MAX_BYTES, kind).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a text file ({exc.reason} at byte {exc.start})") from None
