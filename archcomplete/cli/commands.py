"""The ``archcomplete`` command, assembled from its command groups."""

from __future__ import annotations

import typer

from archcomplete.cli import data, designs, evaluate, grids, tokens
from archcomplete.cli.train import train_app

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="ArchComplete: house files to solid voxel designs, and back.")
app.add_typer(grids.houses_app, name="houses")
app.add_typer(data.data_app, name="data")
app.add_typer(train_app, name="train")
for group in (grids, data, tokens, designs, evaluate):
    app.registered_commands += group.commands.registered_commands


def main() -> None:
    app()
