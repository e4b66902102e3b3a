"""Typed settings from plain data: a config file's tables (TOML, YAML, JSON) made into the
frozen dataclasses that hold them (``TrainConfig``, the ingest and voxelisation ``Config``),
every value checked against its field's type.

One reader for every config file, so that each refuses the same way: an unknown setting or a
value of the wrong kind is a ``ValueError`` naming the setting (``vqgan.shape.channels must
be an integer, got 'x'``), never a traceback from deep inside, and a value of the wrong kind
is never taken as it is (YAML's ``force: "no"`` is a string, and was true).
"""

from __future__ import annotations

import dataclasses
import reprlib
import types
import typing

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 60
_repr.maxlist = _repr.maxdict = 4
_repr.maxlevel = 2
_short = _repr.repr   # a refusal stays one short line whatever the value


def from_data(cls, data, where: str = ""):
    """An instance of dataclass ``cls`` from ``data`` (a dict), each field checked by its type
    hint; ``where`` prefixes the setting names in the refusals (``vqgan.``)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where.rstrip('.') or 'config'} must be a table of settings, got {_short(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, data)) - names)
    if unknown:
        more = f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""
        raise ValueError(f"unknown setting {where}{unknown[0]}{more}")
    values = {k: _value(hints[k], v, f"{where}{k}") for k, v in data.items()}
    try:
        return cls(**values)
    except TypeError as exc:   # a required field missing
        raise ValueError(f"{where.rstrip('.') or 'config'}: {exc}") from None


def _value(hint, value, where: str):
    if dataclasses.is_dataclass(hint):
        return from_data(hint, value, where + ".")
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _value(inner[0], value, where) if len(inner) == 1 else value
    if origin in (tuple, frozenset):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list, got {_short(value)}")
        item = args[0] if args else None
        items = [_value(item, v, where) if item not in (None, Ellipsis) else v for v in value]
        return tuple(items) if origin is tuple else frozenset(items)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {_short(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {_short(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {_short(value)}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be text, got {_short(value)}")
        return value
    return value
