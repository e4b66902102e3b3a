"""Training configs as files (archcomplete/train/config_file.py): the resolved JSON round trip
and the partial overrides (YAML, TOML, JSON) that ``train ... --overrides`` puts on a preset."""

from __future__ import annotations

import json
import re

import pytest
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.errors import InputError
from archcomplete.train.config import preset, upsampler_preset
from archcomplete.train.config_file import (
    apply_overrides,
    config_dict,
    read_overrides,
    read_train_config,
    write_train_config,
)


def test_a_resolved_config_round_trips(tmp_path):
    cfg = upsampler_preset("cpu", 3)
    assert read_train_config(write_train_config(cfg, tmp_path / "c.json"), "upsampler") == cfg


@pytest.mark.parametrize("name,text", [
    ("o.yaml", "vqgan:\n  lr: 2.0e-4\n  shape:\n    codebook_size: 256\nbatch_size: 4\n"),
    ("o.toml", "batch_size = 4\n[vqgan]\nlr = 2.0e-4\n[vqgan.shape]\ncodebook_size = 256\n"),
    ("o.json", '{"batch_size": 4, "vqgan": {"lr": 2e-4, "shape": {"codebook_size": 256}}}'),
])
def test_overrides_change_only_the_settings_they_name(tmp_path, name, text):
    (tmp_path / name).write_text(text)
    base = preset("vqgan", "tiny")
    cfg = apply_overrides(base, read_overrides(tmp_path / name), tmp_path / name)
    assert (cfg.batch_size, cfg.vqgan.lr, cfg.vqgan.shape.codebook_size) == (4, 2e-4, 256)
    changed = config_dict(cfg)
    changed["batch_size"], changed["vqgan"]["lr"] = base.batch_size, base.vqgan.lr
    changed["vqgan"]["shape"]["codebook_size"] = base.vqgan.shape.codebook_size
    assert changed == config_dict(base)                    # nothing else moved


@pytest.mark.parametrize("name,text,reason", [
    ("a.yaml", "vqgan:\n  lrr: 1\n", "unknown setting vqgan.lrr"),
    ("b.toml", '[vqgan]\nlr = "x"\n', "vqgan.lr must be a number, got 'x'"),
    ("c.yaml", "vqgan: 3\n", "vqgan is a table of settings, got 3"),
    ("d.yaml", "model: transformer\n", "model is not overridden"),
    ("e.yaml", "batch_size: 3\ngrad_accum: 2\n", "batch_size must be a positive multiple of grad_accum"),
    ("n.yaml", "vqgan:\n  lr: -1.0e-4\n", "lr must be >= 0, got -0.0001"),
    ("p.yaml", "gpt:\n  pkeep: 0\n", "pkeep must lie in (0, 1], got 0"),
    ("q.yaml", "ddpm:\n  ema_decay: 1.0\n", "ema_decay must lie in [0, 1), got 1.0"),
    ("f.yaml", "x: [", "not valid YAML"),
    ("g.yaml", "- 1\n- 2\n", "overrides must be a table of settings"),
    ("h.ini", "a=1", "overrides are a .yaml, .yml, .toml or .json file"),
])
def test_a_bad_override_is_one_line_naming_the_file(tmp_path, name, text, reason):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}: .*{re.escape(reason)}") as info:
        apply_overrides(preset("vqgan", "tiny"), read_overrides(path), path)
    assert "\n" not in str(info.value)


def test_train_takes_overrides_and_records_them(store2, tmp_path):
    (tmp_path / "o.yaml").write_text("vqgan:\n  lr: 3.0e-4\n")
    res = CliRunner().invoke(app, ["train", "vqgan", "--data", str(store2), "--out", str(tmp_path / "run"),
                                   "--overrides", str(tmp_path / "o.yaml"), "--max-steps", "1"])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "run" / "config.json").read_text())["vqgan"]["lr"] == 3e-4
    (tmp_path / "l.json").write_text('{"ddpm": {"level": 2}}')
    res = CliRunner().invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store2), "--out",
                                   str(tmp_path / "up"), "--overrides", str(tmp_path / "l.json")])
    assert res.exit_code == 1 and "a level-2 config, but --level 1" in res.output and not (tmp_path / "up").exists()
