"""The ``archcomplete`` command, assembled from its command groups."""

from __future__ import annotations

import typer

from archcomplete.cli import data, designs, evaluate, grids, tokens
from archcomplete.cli.train import train_app

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="ArchComplete: house files to solid voxel designs, and back.")


def _version(asked: bool) -> None:
    """What a bug report needs: this package's version and the two it depends on most."""
    if asked:
        import platform
        from importlib import metadata

        from archcomplete import __version__

        typer.echo(f"archcomplete {__version__} (python {platform.python_version()}, torch {metadata.version('torch')}, "
                   f"zarr {metadata.version('zarr')})")
        raise typer.Exit()


@app.callback()
def _options(version: bool = typer.Option(False, "--version", is_eager=True, callback=_version,
                                          help="Print the version and exit.")) -> None:
    pass   # the options of `archcomplete` itself; the help text is the app's


app.add_typer(grids.houses_app, name="houses")
app.add_typer(data.data_app, name="data")
app.add_typer(train_app, name="train")
for group in (grids, data, tokens, designs, evaluate):
    app.registered_commands += group.commands.registered_commands


def main() -> None:
    app()
