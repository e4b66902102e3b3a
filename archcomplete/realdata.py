"""The real house files at hand: ``$ARCHCOMPLETE_REALDATA``, or ``../shared/realdata`` beside
the working folder or the checkout (third-party houses for the tour, the pipeline's store and
the evaluation on houses no model trained on)."""

from __future__ import annotations

import os
from pathlib import Path

from archcomplete.geometry.ingest import house_files


def default_realdata() -> Path | None:
    env = os.environ.get("ARCHCOMPLETE_REALDATA")
    candidates = [Path(env)] if env else []
    candidates += [Path.cwd().parent / "shared" / "realdata",
                   Path(__file__).resolve().parents[2] / "shared" / "realdata"]
    return next((c for c in candidates if c.is_dir()), None)


def real_house_files(root: Path | None) -> list[Path]:
    """Every supported house file under ``root`` (none when it is not a folder)."""
    return house_files(root) if root is not None and Path(root).is_dir() else []
