"""The real house files at hand: ``$ARCHCOMPLETE_REALDATA``, or ``../shared/realdata`` beside
the working folder or the checkout (third-party houses for the tour, the pipeline's store and
the evaluation on houses no model trained on)."""

from __future__ import annotations

import os
from pathlib import Path

from archcomplete.errors import InputError
from archcomplete.geometry.ingest import house_files

ENV = "ARCHCOMPLETE_REALDATA"


def default_realdata() -> Path | None:
    """``$ARCHCOMPLETE_REALDATA`` (refused unless it is a folder: it was set to be used), else
    the first ``../shared/realdata`` found beside the working folder or the checkout."""
    env = os.environ.get(ENV)
    if env:
        return _folder(Path(env), f" (${ENV})")
    candidates = [Path.cwd().parent / "shared" / "realdata",
                  Path(__file__).resolve().parents[2] / "shared" / "realdata"]
    return next((c for c in candidates if c.is_dir()), None)


def realdata_folder(given: str | Path | None) -> Path | None:
    """The real-data folder a command uses: the one given, else the default. A given one
    that is not a folder is refused in one line: a mistyped --realdata would otherwise
    leave every real house out without a word."""
    return default_realdata() if given is None or str(given) == "" else _folder(Path(given))


def real_house_files(root: Path | None) -> list[Path]:
    """Every supported house file under ``root`` (none for None; a root that is not a
    folder is refused)."""
    return [] if root is None else house_files(_folder(Path(root)))


def _folder(path: Path, named: str = "") -> Path:
    """``path`` when it is a folder; else one line naming it (and what named it)."""
    if path.is_dir():
        return path
    found = "is a file" if path.exists() else "does not exist"
    raise InputError(f"{path}{named}", f"{found}; expected a folder of real house files")
