"""Seeds are 0 to 2**32 - 1 everywhere (archcomplete/seeds.py): a larger or negative one is a
one-line refusal before anything runs, and the largest trains (its derived seeds fit torch)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.errors import InputError, OptionError
from archcomplete.seeds import SEED_MAX, check_seed

runner = CliRunner()
TOO_BIG = str(SEED_MAX + 1)


@pytest.mark.parametrize("args", [
    ["sample", "--n", "1"], ["complete", "x.npz"], ["plan", "x.npz"], ["interpolate", "a.npz", "b.npz"],
    ["vary", "a.npz"], ["detail", "x.npz", "--to", "128", "--out", "d.npz"], ["evaluate", "--data", "d.zarr"],
    ["train", "vqgan", "--data", "d.zarr"], ["train", "upsampler", "--level", "1", "--data", "d.zarr"],
    ["data", "build", "--procedural", "1", "--out", "d.zarr"], ["houses", "generate", "--n", "1"],
])
def test_a_seed_out_of_range_is_refused_by_every_command(args, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for seed in (TOO_BIG, "-1"):
        res = runner.invoke(app, [*args, "--seed", seed], catch_exceptions=False)
        assert res.exit_code == 2, (args, seed, res.output)
        assert "Invalid value for '--seed'" in res.output, res.output
    assert not any(tmp_path.iterdir())   # nothing written, not even an output folder


def test_a_seed_out_of_range_in_a_config_is_refused(tmp_path):
    from archcomplete.dataset.build import BuildConfig
    from archcomplete.evaluate.config import EvalConfig
    from archcomplete.train.config import preset
    from archcomplete.train.config_file import apply_overrides, read_overrides
    from flows.pipeline import check_parameters

    assert check_seed(0) == 0 and check_seed(SEED_MAX) == SEED_MAX
    for bad in (-1, SEED_MAX + 1, 1.5, True):
        with pytest.raises(OptionError, match=rf"seed must be an integer from 0 to {SEED_MAX}, got {bad!r}"):
            check_seed(bad)
    with pytest.raises(OptionError, match="seed must be"):
        preset("vqgan", "tiny").replace(seed=2**63)
    with pytest.raises(OptionError, match="seed must be"):
        EvalConfig(seed=-3)
    with pytest.raises(OptionError, match="seed must be"):
        BuildConfig(seed=2**40)
    with pytest.raises(OptionError, match="seed must be"):
        check_parameters("tiny", [1, 2, 3], None, None, seed=-1)
    (tmp_path / "o.yaml").write_text(f"seed: {2**70}\n")
    with pytest.raises(InputError, match=r"o.yaml: seed must be an integer from 0 to"):
        apply_overrides(preset("vqgan", "tiny"), read_overrides(tmp_path / "o.yaml"), tmp_path / "o.yaml")


def test_the_largest_seed_trains_an_upsampler(store2, tmp_path):
    """Its patches' seeds, (seed * 1_000_003 + step) * 1_000_033 + i, pass 2**64 from a seed of
    about 18 million: they are reduced to torch's 64 bits, not an overflow."""
    from archcomplete.train.checkpoint import load_checkpoint

    run = tmp_path / "up"
    res = runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store2), "--out", str(run),
                              "--preset", "tiny", "--max-steps", "1", "--seed", str(SEED_MAX)])
    assert res.exit_code == 0, res.output
    assert load_checkpoint(run / "checkpoint.pt", "upsampler")["config"]["seed"] == SEED_MAX
