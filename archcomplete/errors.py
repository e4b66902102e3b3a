"""The one error type every reader raises for bad input.

Readers turn whatever went wrong (a parser's exception, NaN vertices, an absurd size) into
``InputError(path, reason)`` so a command can print one line naming the file and the reason,
and a batch can record it and carry on.
"""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """A file that cannot be used, with the reason in one line."""

    def __init__(self, path: str | Path, reason: str):
        self.path = str(path)
        self.reason = " ".join(str(reason).split()) or "unreadable"
        super().__init__(f"{self.path}: {self.reason}")


class OptionError(ValueError):
    """A value the user chose (a command-line option, a flow parameter, a setting in a config
    file) that cannot be used, with the reason in one line. The command line reports it as
    such; any other ``ValueError`` is a bug and keeps its traceback."""


def first_line(exc: BaseException, limit: int | None = 120) -> str:
    """The first line of an exception's message, cut to ``limit`` characters: what a reader's
    one-line refusal quotes of a parser's error, which can run to pages."""
    line = (str(exc).splitlines() or [""])[0]
    return line if limit is None else line[:limit]


def a_or_an(word: str) -> str:
    """``word`` after its article, for refusals that name a kind: "an upsampler", "a vqgan"."""
    return f"{'an' if word[:1].lower() in ('a', 'e', 'i', 'o', 'u') else 'a'} {word}"


YAML_MAX_VALUES = 100_000   # a config is a page of settings; the check costs milliseconds


def parse_yaml(text: str):
    """``yaml.safe_load``, refusing (``ValueError``) a document whose aliases expand it past
    ``YAML_MAX_VALUES`` values. A few hundred bytes of aliases of aliases (the "billion
    laughs") load as a small graph of shared lists, which every reader then walks as billions
    of values: a 500-byte ``--overrides`` file hung ``train`` printing its refusal."""
    import yaml

    data = yaml.safe_load(text)
    seen, stack = 0, [data]
    while stack:
        value = stack.pop()
        seen += 1
        if seen > YAML_MAX_VALUES:
            raise ValueError(f"it expands to over {YAML_MAX_VALUES} values (aliases of aliases); a config is a "
                             "page of settings")
        if isinstance(value, dict):
            stack.extend(value.keys())
            stack.extend(value.values())
        elif isinstance(value, (list, tuple, set, frozenset)):
            stack.extend(value)
    return data


def parse_json(text: str | bytes):
    """``json.loads``, with JSON nested too deeply for the parser (a damaged or hostile file:
    ``[[[[...`` 100,000 deep) raised as the ``ValueError`` every other malformed JSON is,
    where the parser raises ``RecursionError``, which the readers' one-line refusals missed."""
    import json

    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("nested too deeply to read") from None
