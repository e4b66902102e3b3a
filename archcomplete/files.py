"""Files written whole or not at all, and the digest a file is named by.

Every writer in the project writes to a temporary name beside its target and renames it into
place (one atomic step on a file system): a reader, or a run killed in the middle, never sees
half a file, and a failed write leaves nothing behind.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def replacing(target: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside ``target`` for the block to write; renamed onto ``target``
    when the block ends, removed when it raises. ``suffix`` ends the temporary name (some
    writers choose a format by it, or append their own when it is missing: ``.npy``)."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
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
    is removed first."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(tmp_name or f"{target.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        yield tmp
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        _remove_tree(tmp)
        raise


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
