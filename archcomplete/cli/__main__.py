"""``python -m archcomplete.cli``: the ``archcomplete`` command."""

from archcomplete.cli import main

main()
