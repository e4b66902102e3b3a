"""The flows' command lines (python -m flows.pipeline, .data, .train, .evaluate): --help says
what every option does, from the definitions the archcomplete command uses, and a bad value is
refused in one line (exit code 2) before any flow or server starts."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from flows import data, evaluate, pipeline, train
from flows.command import command, parse_levels, parse_steps

runner = CliRunner()


@pytest.mark.parametrize("module,options", [
    (pipeline, ["--steps", "--levels", "--parallel", "--nproc-per-node", "--detail-to", "--data", "--preset",
                "--init-from", "--overrides"]),
    (data, ["--procedural", "--houses-per-shard", "--workers", "--dask-address", "--retrain-deployment"]),
    (train, ["--stage", "--gpus", "--vqgan-steps", "--upsampler-steps", "--resume", "--preset", "--init-from",
             "--overrides"]),
    (evaluate, ["--transformer", "--upsamplers", "--samples", "--refs"]),
])
def test_every_option_has_help(module, options):
    res = runner.invoke(command(module.main, module.__name__.split(".")[-1]), ["--help"], terminal_width=200)
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    for opt in options:
        (line,) = [x for x in lines if f" {opt} " in x]
        assert len(line.split(opt, 1)[1].strip().split()) > 3, line   # a description, not just the type
    if module in (pipeline, train):   # the presets, as the archcomplete train commands say them
        assert "finetune" in res.output and "cpu" in res.output


@pytest.mark.parametrize("args,reason", [
    (["--steps", "vqgan=300,gpt=5"], "--steps takes MODEL=N pairs"),
    (["--steps", "vqgan=0"], "--steps takes MODEL=N pairs"),
    (["--levels", "1,4"], "--levels must be comma-separated levels 1, 2, 3"),
    (["--detail-to", "300"], "detail_to must be 128, 256 or 512"),
    (["--detail-to", "512", "--levels", "1"], "needs upsampler levels 1 to 3"),
    (["--preset", "huge"], "no preset 'huge'"),
    (["--preset", "finetune"], "the finetune preset continues a trained run: give --init-from"),
    (["--preset", "finetune", "--init-from", "runs/vqgan"], "init_from takes pretrained"),
])
def test_the_pipeline_refuses_a_bad_value_in_one_line_before_it_starts(args, reason, monkeypatch, tmp_path):
    def must_not_run(*a, **k):
        raise AssertionError("a flow started")

    monkeypatch.setattr(pipeline, "pipeline", must_not_run)
    monkeypatch.setattr(pipeline, "retrain", must_not_run)
    res = runner.invoke(command(pipeline.main, "pipeline"), ["--out", str(tmp_path / "o"), *args])
    assert res.exit_code == 2, res.output
    assert reason in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_the_pipeline_takes_overrides_into_each_steps_config_and_key(monkeypatch, tmp_path):
    """flows.pipeline had no --overrides (flows.train and the train commands had): a setting
    could not be changed in the DAG without a preset of its own. Each training's resolved
    config, the step's cache key, now carries the settings; a bad one is refused before any
    flow starts."""
    from flows.pipeline import resolved_config, step_key

    (tmp_path / "lr.yaml").write_text("vqgan:\n  lr: 2.0e-4\nbatch_size: 3\n")
    started = {}
    monkeypatch.setattr(pipeline, "pipeline", lambda *a, **k: started.update(k) or {"steps": []})
    res = runner.invoke(command(pipeline.main, "pipeline"), ["--out", str(tmp_path / "o"), "--overrides",
                                                             str(tmp_path / "lr.yaml")])
    assert res.exit_code == 0, res.output
    assert started["overrides"] == {"vqgan": {"lr": 2.0e-4}, "batch_size": 3}
    changed, plain = (resolved_config("vqgan", "tiny", None, o) for o in (started["overrides"], None))
    assert (changed["vqgan"]["lr"], changed["batch_size"]) == (2.0e-4, 3) and plain["vqgan"]["lr"] == 1e-3
    assert resolved_config("upsampler2", "tiny", 7, started["overrides"])["max_steps"] == 7     # --steps still wins
    assert step_key("vqgan", config=changed) != step_key("vqgan", config=plain)
    (tmp_path / "bad.yaml").write_text("vqgan:\n  colour: 3\n")
    monkeypatch.setattr(pipeline, "pipeline", lambda *a, **k: pytest.fail("a flow started"))
    res = runner.invoke(command(pipeline.main, "pipeline"), ["--out", str(tmp_path / "o"), "--overrides",
                                                             str(tmp_path / "bad.yaml")])
    assert res.exit_code == 1 and res.stderr.strip() == f"error: {tmp_path / 'bad.yaml'}: unknown setting vqgan.colour"
    with pytest.raises(Exception, match="overrides: unknown setting vqgan.colour"):   # a deployment's parameters
        pipeline.check_parameters("tiny", [1, 2, 3], None, None, overrides={"vqgan": {"colour": 3}})


def test_a_missing_data_store_is_one_line_before_the_retrain_starts(monkeypatch, tmp_path):
    monkeypatch.setattr(pipeline, "retrain", lambda *a, **k: pytest.fail("a flow started"))
    res = runner.invoke(command(pipeline.main, "pipeline"), ["--out", str(tmp_path / "o"), "--data",
                                                             str(tmp_path / "none.zarr")])
    assert res.exit_code == 1 and res.stderr.strip() == f"error: {tmp_path / 'none.zarr'}: no such store", res.output


def test_a_mistyped_realdata_folder_is_one_line_before_the_flow_starts(monkeypatch, tmp_path):
    monkeypatch.setattr(pipeline, "pipeline", lambda *a, **k: pytest.fail("a flow started"))
    res = runner.invoke(command(pipeline.main, "pipeline"), ["--out", str(tmp_path / "o"), "--realdata",
                                                             str(tmp_path / "realdta")])
    assert res.exit_code == 1 and res.stderr.strip() == (f"error: {tmp_path / 'realdta'}: does not exist; expected a "
                                                        "folder of real house files")


def test_the_data_flow_refuses_nothing_to_build_before_it_starts(monkeypatch, tmp_path):
    """A folder without a house file, or no source at all, failed inside the flow: Prefect
    logged the flow's traceback before the one line."""
    monkeypatch.setattr(data, "data_build", lambda *a, **k: pytest.fail("a flow started"))
    (tmp_path / "empty").mkdir()
    res = runner.invoke(command(data.main, "data"), [str(tmp_path / "empty"), "--out", str(tmp_path / "ds.zarr")])
    assert res.exit_code == 1 and res.stderr.strip() == f"error: {tmp_path / 'empty'}: the folder is empty: give " \
                                                        "house files or folders of them", res.output
    res = runner.invoke(command(data.main, "data"), ["--out", str(tmp_path / "ds.zarr")])
    assert res.exit_code == 2 and res.stderr.strip() == "error: nothing to build: give sources or procedural > 0"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_the_evaluate_flow_refuses_a_missing_run_or_store_before_it_starts(monkeypatch, tmp_path):
    monkeypatch.setattr(evaluate, "evaluate", lambda *a, **k: pytest.fail("a flow started"))
    for args, said in ((["--transformer", str(tmp_path / "none"), "--data", "x.zarr"],
                        f"error: {tmp_path / 'none' / 'checkpoint.pt'}: no such checkpoint"),
                       (["--transformer", "pretrained", "--upsamplers", str(tmp_path / "up"), "--data", "x.zarr"],
                        f"error: {tmp_path / 'up' / 'checkpoint.pt'}: no such checkpoint"),
                       (["--transformer", "pretrained", "--data", str(tmp_path / "x.zarr")],
                        f"error: {tmp_path / 'x.zarr'}: no such store")):
        res = runner.invoke(command(evaluate.main, "evaluate"), [*args, "--out", str(tmp_path / "ev")])
        assert res.exit_code == 1 and res.stderr.strip() == said, res.output
    assert not (tmp_path / "ev").exists()


def test_the_train_flow_refuses_a_missing_store_before_it_starts(monkeypatch, tmp_path):
    """Each training failed on it in turn, was retried, and ended as 'training exited with
    status 1' under Prefect's tracebacks."""
    monkeypatch.setattr(train, "train_stage1", lambda *a, **k: pytest.fail("a flow started"))
    res = runner.invoke(command(train.main, "train"), ["--data", str(tmp_path / "none.zarr"), "--out", str(tmp_path)])
    assert res.exit_code == 1 and res.stderr.strip() == f"error: {tmp_path / 'none.zarr'}: no such store", res.output


def test_the_parsers():
    assert parse_steps("vqgan=300, upsampler3=2") == {"vqgan": 300, "upsampler3": 2} and parse_steps(None) == {}
    assert parse_levels("3,1") == [3, 1]
    with pytest.raises(ValueError, match="--stage must be"):
        train.main(data="x", out="y", stage="3")
    with pytest.raises(ValueError, match="the finetune preset continues a trained run: give --init-from"):
        train.main(data="x", out="y", preset="finetune")


def test_the_flows_turn_off_what_prefect_sends_out_unless_the_user_says_otherwise():
    """A flow run with no PREFECT_API_URL starts Prefect's temporary server, whose telemetry
    service called home ("Failed to send telemetry: Name or service not known" in every log
    of `python -m flows.pipeline` here). Importing the flows now sets the quiet settings, in
    the process that starts the server, before Prefect reads them; a user's own value stays."""
    import os
    import subprocess
    import sys

    probe = ("import flows.pipeline, os, prefect.settings as s; "
             "print(os.environ['PREFECT_SERVER_ANALYTICS_ENABLED'], os.environ['DO_NOT_TRACK'], "
             "s.get_current_settings().server.analytics_enabled)")
    env = {k: v for k, v in os.environ.items() if k not in ("PREFECT_SERVER_ANALYTICS_ENABLED", "DO_NOT_TRACK")}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["false", "1", "False"]
    env["PREFECT_SERVER_ANALYTICS_ENABLED"] = "true"
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["true", "1", "True"]
