"""The sampling defaults every application and the evaluation share, so that what
``archcomplete sample`` draws and what the evaluation measures come from the same settings.

* top-k 100: the transformer samples among the 100 likeliest codes (paper §5.1).
* ``half-z``: the observed part of a completion is the lower half of the design (of its own
  token layers, not of the 48 m cube) — a prefix of the (z, y, x) token raster, as the
  paper's "prepend tokens for the partial input" has it.
"""

DEFAULT_TOP_K = 100
DEFAULT_KEEP = "half-z"


def keep_value(keep: str) -> str:
    """A ``--keep`` value as the sidecars and tables record it: ``HALF-Z`` and ``0:4, 0:8, 0:8``
    name what ``half-z`` and ``0:4,0:8,0:8`` do."""
    return "".join(str(keep).split()).lower()
