"""The ``archcomplete`` command line, one module per command group; ``commands.py`` assembles them.
Thin: each command parses options, calls the library and reports. Bad input is one line on
stderr naming the file and the reason (exit code 1), a bad option one line (exit code 2); in a
batch the bad file is reported and the rest go on.

``torchrun -m archcomplete.train`` imports ``cli.train`` alone, so nothing here imports the
assembled app at import time: ``main`` and ``app`` load it when first used.
"""

from __future__ import annotations


def main() -> None:
    from archcomplete.cli.commands import app

    app()


def __getattr__(name: str):
    if name == "app":   # `from archcomplete.cli import app`: the assembled command line
        from archcomplete.cli.commands import app

        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
