"""Where a store lives: a local path, or an fsspec URL (``file://``, ``s3://``, ``gs://``,
``memory://``, ...).

Arrays go through Zarr: a local path opens Zarr's ``LocalStore`` as it always did, a URL
an ``FsspecStore`` with the storage options below. The store's own plain files (the
build plan, the shard markers) and whole-store operations (does it exist, remove it, how
many bytes) go through fsspec's filesystem for the URL; for a local path through pathlib
and ``os``, as before.

Storage options (credentials, endpoints) come from the environment only, so Dask workers
inherit them and no secret travels in a task's arguments: the filesystem's own variables
(``AWS_ACCESS_KEY_ID``, ``AWS_PROFILE``, ``AWS_ENDPOINT_URL`` for s3fs;
``GOOGLE_APPLICATION_CREDENTIALS`` for gcsfs), fsspec's config (``FSSPEC_S3_ANON=true``
or ``~/.config/fsspec/*.json``), and the JSON object in ``ARCHCOMPLETE_STORAGE_OPTIONS``,
which is passed to every URL's filesystem and wins over the others.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from archcomplete.errors import InputError, parse_json
from archcomplete.files import write_text_atomic

OPTIONS_ENV = "ARCHCOMPLETE_STORAGE_OPTIONS"
# object stores whose URL's first path component is a bucket (container), which must exist
BUCKETED = frozenset({"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "oss"})


def is_url(path: str | Path) -> bool:
    """True for an fsspec URL (``proto://...`` or a chain ``a::b://...``); a ``Path`` is local."""
    return not isinstance(path, Path) and ("://" in str(path) or "::" in str(path))


def store_text(path: str | Path) -> str:
    """How a store is named to Dask workers, in keys and in messages: a URL without its
    trailing slash, or the local path as given."""
    return str(path).rstrip("/") if is_url(path) else str(path)


def store_place(path: str | Path) -> str:
    """Where a store is, said so that it means the same from any folder: a URL as
    ``store_text``, a local path made absolute. What a run records of the store it trained
    on: a relative path, read from another folder, names another store or none."""
    return store_text(path) if is_url(path) else str(Path(path).resolve())


def protocols(url: str) -> list[str]:
    """The URL's protocols, outermost first: ``["s3"]`` of ``s3://bucket/x``,
    ``["simplecache", "s3"]`` of ``simplecache::s3://bucket/x``."""
    return [(part.split("://", 1)[0] if "://" in part else part).lower() or "file" for part in url.split("::")]


def protocol(url: str) -> str:
    """The URL's outermost protocol."""
    return protocols(url)[0]


def storage_options(url: str) -> dict:
    """The options the URL's filesystem is made with (see the module's doc)."""
    opts: dict = {}
    if protocol(url) in ("file", "local"):
        opts["auto_mkdir"] = True   # Zarr writes keys into folders that do not exist yet
    text = os.environ.get(OPTIONS_ENV, "").strip()
    if text:
        try:
            extra = parse_json(text)
        except ValueError as exc:
            raise InputError(OPTIONS_ENV, f"not JSON ({exc})") from None
        if not isinstance(extra, dict):
            raise InputError(OPTIONS_ENV, "must be a JSON object of storage options")
        opts.update(extra)
    return opts


def filesystem(url: str):
    """(fsspec filesystem, path inside it) of a URL, or one line naming what to install."""
    import fsspec.core
    from fsspec.registry import get_filesystem_class, known_implementations

    for proto in protocols(url):   # name the filesystem that is missing, before using any
        try:
            get_filesystem_class(proto)
        except ImportError as exc:
            package = known_implementations.get(proto, {}).get("class", proto).split(".")[0]
            raise InputError(url, f"{proto}:// URLs need the {package} package, which is not installed "
                                  f"(pip install {package}; fsspec says: {exc})") from None
        except ValueError:
            raise InputError(url, f"no fsspec filesystem knows {proto}:// URLs") from None
    try:
        fs, root = fsspec.core.url_to_fs(url, **storage_options(url))
    except (ImportError, ValueError, TypeError) as exc:
        raise InputError(url, f"not a usable store URL ({exc.__class__.__name__}: {exc})") from None
    return fs, root.rstrip("/")


class Location:
    """One store's place: Zarr's arguments for it and its plain files, local or remote."""

    def __init__(self, path: str | Path):
        self.is_url = is_url(path)
        self.text = store_text(path)
        if self.is_url:
            self.fs, self.root = filesystem(self.text)
            self.options = storage_options(self.text)
            self.path = None
        else:
            self.path = Path(path)

    def __str__(self) -> str:
        return self.text

    def not_a_store(self) -> str | None:
        """Why a local place is not a Zarr store, in words; None where it may be one (a URL is
        asked by opening it). Zarr said "GroupNotFoundError: No group found in store 'x' at
        path ''" of a results folder or an npz given as a store."""
        if self.path is None:
            return None
        if self.path.is_file():
            return f"is a file ({self.path.suffix or 'no suffix'}), not a Zarr store (a store is a folder holding zarr.json)"
        if self.path.is_dir() and not (self.path / "zarr.json").exists():
            return "not a Zarr store (no zarr.json)"
        return None

    # -- Zarr and xarray -------------------------------------------------------------------
    def zarr_kwargs(self) -> dict:
        """Keyword arguments that make zarr.open_group / xarray.open_zarr use this place."""
        return {"storage_options": self.options} if self.is_url else {}

    def store_like(self) -> str:
        return self.text if self.is_url else str(self.path)

    def open_group(self, mode: str = "r", **kwargs):
        import zarr

        return zarr.open_group(self.store_like(), mode=mode, **self.zarr_kwargs(), **kwargs)

    # -- plain files, relative to the store's root ----------------------------------------
    def _key(self, rel: str) -> str:
        return f"{self.root}/{rel}" if rel else self.root

    def refresh(self, rel: str | None = "") -> None:
        """Forget the listing of folder ``rel`` (None: every listing) that the filesystem
        cached: s3fs and gcsfs keep them per instance, and other processes write here."""
        if self.is_url:
            self.fs.invalidate_cache(None if rel is None else self._key(rel))

    def require_bucket(self) -> None:
        """Refuse, in one line, a store on an object store whose bucket does not exist: a build
        creates stores, never buckets (a bucket carries its owner's permissions, region and
        costs). A bucket one may not ask about is let through, and any other failure to ask (an
        unreachable store) propagates as itself: ``exists`` would read both as "missing"."""
        if not self.is_url or protocols(self.text)[-1] not in BUCKETED:
            return
        bucket = self.root.split("/", 1)[0]
        try:
            self.fs.info(bucket)
        except PermissionError:
            return
        except FileNotFoundError:
            raise InputError(self.text, f"its bucket {bucket} does not exist (create it first; a build creates "
                                        "stores, not buckets)") from None

    def exists(self) -> bool:
        """Whether anything is at the store's place (an empty local folder counts, as it
        always did; on a URL, something must be stored under it)."""
        if not self.is_url:
            return self.path.exists()
        self.refresh()
        try:
            return self.fs.isfile(self._key("zarr.json")) or (self.fs.isdir(self.root) and bool(self.fs.ls(self.root)))
        except FileNotFoundError:
            return False

    def has(self, rel: str) -> bool:
        if not self.is_url:
            return (self.path / rel).is_file()
        self.refresh(rel.rsplit("/", 1)[0] if "/" in rel else "")
        return self.fs.isfile(self._key(rel))

    def read_text(self, rel: str) -> str:
        if not self.is_url:
            return (self.path / rel).read_text()
        return self.fs.cat_file(self._key(rel)).decode()

    def write_text(self, rel: str, text: str) -> None:
        """Write a whole small file so that a reader sees all of it or none: locally a
        temporary file renamed into place; on an object store one PUT (objects appear whole)."""
        if not self.is_url or self._is_local_fs():
            target = self.path / rel if not self.is_url else Path(self._key(rel))
            write_text_atomic(target, text)
            return
        self.fs.pipe_file(self._key(rel), text.encode())

    def list_names(self, rel: str, pattern: str) -> list[str]:
        """Names of the files directly in folder ``rel`` matching the regex ``pattern``."""
        rx = re.compile(pattern)
        if not self.is_url:
            folder = self.path / rel
            return sorted(p.name for p in folder.iterdir() if rx.fullmatch(p.name)) if folder.is_dir() else []
        self.refresh(rel)
        try:
            names = [n.rstrip("/").rsplit("/", 1)[-1] for n in self.fs.ls(self._key(rel), detail=False)]
        except FileNotFoundError:
            return []
        return sorted(n for n in names if rx.fullmatch(n))

    def files(self, rel: str) -> set[str]:
        """Every file under folder ``rel`` (at any depth), as paths relative to it."""
        if self.path is not None:
            folder = self.path / rel
            return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()} if folder.is_dir() else set()
        self.refresh(None)
        prefix = self._key(rel).rstrip("/") + "/"
        try:
            found = self.fs.find(prefix)
        except FileNotFoundError:
            return set()
        root = prefix.split("://", 1)[-1]
        return {f.split("://", 1)[-1][len(root):] for f in found if f.split("://", 1)[-1].startswith(root)}

    def remove(self, first: str | None = None) -> None:
        """Remove the whole store. On a URL, ``first`` (the plan) goes first and the root's
        ``zarr.json`` last, so a removal cut short leaves what reads as an interrupted
        creation (a group without a plan), which the next build redoes."""
        if not self.is_url:
            shutil.rmtree(self.path)
            return
        self.refresh(None)
        if first and self.fs.isfile(self._key(first)):
            self.fs.rm_file(self._key(first))
        head = self._key("zarr.json")
        rest = [k for k in self.fs.find(self.root) if k.rstrip("/") != head]
        if rest:
            self.fs.rm(rest)
        if self.fs.isfile(head):
            self.fs.rm_file(head)
        try:   # what is left: empty folders (file://, memory://); object stores have none
            if self.fs.exists(self.root):
                self.fs.rm(self.root, recursive=True)
        except FileNotFoundError:
            pass
        self.refresh(None)

    def nbytes(self) -> int:
        """Bytes stored under the store's place."""
        if not self.is_url:
            return sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())
        self.refresh(None)
        return int(sum(info.get("size") or 0 for info in self.fs.find(self.root, detail=True).values()))

    def _is_local_fs(self) -> bool:
        from fsspec.implementations.local import LocalFileSystem

        return self.is_url and isinstance(self.fs, LocalFileSystem)
