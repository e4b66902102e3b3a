"""The command that runs one of this environment's console scripts (``prefect``, ``torchrun``):
the script beside the running interpreter (a virtual environment's bin/, activated or not),
else the one on PATH, else ``python -m`` its module."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path


def console_script(name: str, module: str) -> list[str]:
    beside = Path(sys.executable).with_name(name)
    if beside.exists():
        return [str(beside)]
    found = shutil.which(name)
    return [found] if found else [sys.executable, "-m", module]
