"""A resolved training config as a JSON file, and back: what the pipeline keys a training
step on is written into the run folder and the training subprocess is launched with that
very file (``archcomplete train ... --config RUN/train-config.json``), so the key and the run
cannot drift apart.

Reading is strict: an unknown setting, a missing model or a value of the wrong kind is one
line naming the file and the setting.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from archcomplete.errors import InputError, a_or_an, first_line, parse_json, parse_yaml
from archcomplete.files import make_folder, read_config_text
from archcomplete.settings import from_data
from archcomplete.train.config import TrainConfig

FILE_NAME = "train-config.json"


def config_dict(cfg: TrainConfig) -> dict:
    """The config as JSON-ready data (tuples as lists), the form keys are made of."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def write_train_config(cfg: TrainConfig, path: str | Path) -> Path:
    path = Path(path)
    make_folder(path.parent)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(config_dict(cfg), indent=1, sort_keys=True) + "\n")
    tmp.replace(path)
    return path


def read_train_config(path: str | Path, model: str | None = None) -> TrainConfig:
    """The TrainConfig in ``path``; with ``model``, refuses a config of another model."""
    path = Path(path)
    text = read_config_text(path)
    try:
        data = parse_json(text)
    except ValueError as exc:
        raise InputError(path, f"not a JSON config ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(path, "a training config must be a JSON object")
    try:
        cfg = config_from_dict(data)
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    if model is not None and cfg.model != model:
        raise InputError(path, f"{a_or_an(cfg.model)} config, expected {model}")
    return cfg


def read_overrides(path: str | Path) -> dict:
    """A partial training config, YAML, TOML or JSON by its suffix: the settings to change on
    top of a preset, nested as the resolved config nests them (``vqgan: {lr: 2e-4}``)."""
    import tomllib

    path = Path(path)
    text = read_config_text(path, "overrides")
    suffix = path.suffix.lower()
    try:
        if suffix in (".yaml", ".yml"):
            data = parse_yaml(text) or {}
        elif suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix == ".json":
            data = parse_json(text)
        else:
            raise InputError(path, "overrides are a .yaml, .yml, .toml or .json file")
    except InputError:
        raise
    except Exception as exc:   # the parsers' errors
        raise InputError(path, f"not valid {suffix.lstrip('.').upper()} ({first_line(exc, limit=None)})") from None
    if not isinstance(data, dict):
        raise InputError(path, "overrides must be a table of settings, e.g. vqgan: {lr: 2.0e-4}")
    return data


def apply_overrides(cfg: TrainConfig, overrides: dict, path: str | Path) -> TrainConfig:
    """``cfg`` with the settings of ``overrides`` (``read_overrides``) changed, each checked as
    a config file's are: an unknown setting or a value of the wrong kind is one line naming
    ``path`` and the setting. The model and the preset it started from stay."""
    for fixed in ("model", "preset"):
        if fixed in overrides:
            raise InputError(path, f"{fixed} is not overridden (choose it with the command and --preset)")
    try:
        return config_from_dict(_merged(config_dict(cfg), overrides, ""))
    except ValueError as exc:   # also the configs' own OptionErrors
        raise InputError(path, str(exc)) from None


def _merged(base: dict, changes: dict, where: str) -> dict:
    out = dict(base)
    for key, value in changes.items():
        if key not in base:
            raise ValueError(f"unknown setting {where}{key}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ValueError(f"{where}{key} is a table of settings, got {value!r}")
            out[key] = _merged(base[key], value, f"{where}{key}.")
        else:
            out[key] = value
    return out


def config_from_dict(data: dict) -> TrainConfig:
    """The TrainConfig of ``config_dict``'s data; ValueError naming a bad or unknown setting."""
    return from_data(TrainConfig, data)
