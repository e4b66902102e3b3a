"""``python -m archcomplete``: the ``archcomplete`` command, as ``python -m archcomplete.cli`` is."""

from archcomplete.cli import main

main()
