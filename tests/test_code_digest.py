"""Cache keys that see the code: each pipeline step is keyed on the digest of the code it runs
(its modules' import closure, the package data, the dependency versions), so editing a library
function a step calls changes that step's key and no other; the data build's plan and shard
keys see the build's code; and a training step runs with the very config its key was made of."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from archcomplete import code_digest
from archcomplete.code_digest import STEP_CODE, module_closure, step_code_digest

PACKAGE = Path(code_digest.__file__).resolve().parent
STEPS = sorted(STEP_CODE)


@pytest.fixture()
def package_copy(tmp_path, monkeypatch):
    """A copy of the package that the digests (and so the keys) are computed from."""
    root = tmp_path / "src" / "archcomplete"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(code_digest, "package_root", lambda: root)
    return root


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{path} no longer holds {old!r}"
    path.write_text(text.replace(old, new, 1))


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + "\n\n" + text + "\n")


def _digests(root: Path) -> dict[str, str]:
    return {s: step_code_digest(s, root) for s in STEPS}


def test_editing_a_function_changes_the_steps_that_run_it_and_no_other(package_copy):
    before = _digests(package_copy)
    assert before == _digests(package_copy)                                     # deterministic
    # the upsampler recipe's EMA update: only the upsampler steps run it
    _edit(package_copy / "train" / "upsampler.py", "e.lerp_(p.detach(), 1 - self.d.ema_decay)",
          "e.lerp_(p.detach(), 0.5 * (1 - self.d.ema_decay))")
    after = _digests(package_copy)
    assert {s for s in STEPS if after[s] != before[s]} == {"upsampler"}
    # the chunk pyramid: only the data build runs it
    _append(package_copy / "dataset" / "pyramid.py", "def _unused_helper():\n    return 1")
    again = _digests(package_copy)
    assert {s for s in STEPS if again[s] != after[s]} == {"data"}
    # the evaluation metrics: the evaluation only (the designs do not compute metrics)
    _edit(package_copy / "evaluate" / "metrics.py", "return d * d", "return d * d + 0.0")
    last = _digests(package_copy)
    assert {s for s in STEPS if last[s] != again[s]} == {"evaluate"}


def test_the_closure_follows_function_level_and_string_named_imports(package_copy):
    names = {p.relative_to(package_copy).as_posix() for p in module_closure(["archcomplete.dataset.build"],
                                                                            package_copy)}
    # imported inside functions only
    assert {"geometry/ingest.py", "geometry/procedural.py", "geometry/voxelize.py"} <= names
    # the packages on the way run their __init__
    assert {"__init__.py", "dataset/__init__.py", "geometry/__init__.py"} <= names
    # not reached from the build
    assert "train/engine.py" not in names and "evaluate/metrics.py" not in names


def test_a_dependency_upgrade_changes_every_digest(package_copy, monkeypatch):
    before = _digests(package_copy)
    real = code_digest.dependency_versions()
    assert {"torch", "zarr", "numcodecs"} <= set(real) and real["torch"]
    monkeypatch.setattr(code_digest, "dependency_versions", lambda: real | {"zarr": "99.0"})
    after = _digests(package_copy)
    assert all(after[s] != before[s] for s in STEPS)


def test_pipeline_keys_see_the_code(package_copy):
    from flows.pipeline import step_key

    keys = lambda: {s: step_key(s, store="fp") for s in ("vqgan", "transformer", "upsampler2", "encode",  # noqa: E731
                                                          "evaluate", "designs")}
    before = keys()
    _edit(package_copy / "train" / "upsampler.py", "total += float(loss.detach()) / len(micro)",
          "total += float(loss.detach()) / max(1, len(micro))")
    after = keys()
    assert {s for s in before if before[s] != after[s]} == {"upsampler2"}


PIPELINE_STEPS = ("vqgan", "encode", "transformer", "upsampler1", "upsampler2", "upsampler3", "evaluate", "designs")


def test_a_dag_process_running_a_copy_of_the_code_keys_and_trains_that_copy(tmp_path):
    """The retrain DAG run from a copy of the code (on ``PYTHONPATH``, as a worker runs a
    deployment from its working directory): its process keys every step on the copy it imports,
    so an edit of the upsampler recipe there changes the upsampler steps' keys and no other, and
    the trainers it launches import that copy too. That a changed key retrains its step and what
    reads its checkpoint, and takes the rest from the cache, is the deployed DAG's third run
    (tests/test_deploy.py)."""
    import subprocess
    import sys

    src = tmp_path / "src"
    for pkg in ("archcomplete", "flows"):
        shutil.copytree(PACKAGE.parent / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    script = (
        "import json, subprocess, sys; import archcomplete; from flows.launch import training_env, torchrun_command; "
        "from flows.pipeline import step_key; "
        "cmd = torchrun_command(['--help'])[:1] + ['-c', 'import archcomplete; print(archcomplete.__file__)']; "
        "trainer = subprocess.run(cmd, env=training_env(threads=1), capture_output=True, text=True, check=True); "
        f"print(json.dumps({{'package': archcomplete.__file__, 'trainer': trainer.stdout.strip(), "
        f"'keys': {{s: step_key(s, store='fp') for s in {PIPELINE_STEPS!r}}}}}))")
    env = dict(os.environ, PYTHONPATH=str(src))

    def run() -> dict:
        res = subprocess.run([sys.executable, "-c", script], cwd=src, env=env, capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 0, res.stderr[-3000:]
        return json.loads(res.stdout.strip().splitlines()[-1])

    before = run()
    copy = str(src / "archcomplete" / "__init__.py")
    assert before["package"] == before["trainer"] == copy
    _edit(src / "archcomplete" / "train" / "upsampler.py", '"patch_pairs": len(self.data),',
          '"patch_pairs": len(self.data), "ema_decay": self.d.ema_decay,')
    after = run()
    changed = {s for s in PIPELINE_STEPS if before["keys"][s] != after["keys"][s]}
    assert changed == {"upsampler1", "upsampler2", "upsampler3"}


def test_the_build_plan_and_shard_keys_see_the_build_code(package_copy, tmp_path):
    from archcomplete.dataset.build import BuildConfig, plan_build, plan_hash, prepare_store, shards_of
    from archcomplete.errors import InputError
    from flows.data import _shard_key

    cfg = BuildConfig(houses_per_shard=1)
    jobs = plan_build([], 1, cfg)
    store = prepare_store(tmp_path / "ds.zarr", jobs, cfg)
    params = {"store": store, "shard": 0, "jobs": shards_of(jobs, 1)[0], "cfg": cfg}
    plan0, shard0 = plan_hash(jobs, cfg), _shard_key(None, params)
    assert prepare_store(tmp_path / "ds.zarr", jobs, cfg) == store          # same code: the store resumes
    _append(package_copy / "geometry" / "voxelize.py", "def _unused_helper():\n    return 1")
    assert plan_hash(jobs, cfg) != plan0 and _shard_key(None, params) != shard0
    with pytest.raises(InputError, match="other inputs, settings or code"):
        prepare_store(tmp_path / "ds.zarr", jobs, cfg)                        # another code's store is not resumed


def test_a_training_step_runs_with_the_config_its_key_was_made_of(tmp_path):
    """The pipeline writes the resolved config into the run and launches with it: the run's
    checkpoint holds exactly that config (here with a max_steps the preset does not have)."""
    from conftest import build_store

    from archcomplete.cli import app
    from archcomplete.train.checkpoint import load_checkpoint
    from archcomplete.train.config_file import FILE_NAME
    from flows.pipeline import resolved_config, write_run_config

    store = tmp_path / "ds.zarr"
    build_store(store, 1)
    cfg = resolved_config("upsampler1", "tiny", 2)
    run = tmp_path / "run"
    path = write_run_config(run, cfg)
    assert path == run / FILE_NAME and json.loads(path.read_text()) == cfg
    res = CliRunner().invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(run),
                                   "--config", str(path)])
    assert res.exit_code == 0, res.output
    state = load_checkpoint(run / "checkpoint.pt", "upsampler")
    assert state["config"] == cfg and state["step"] == 2
    assert json.loads((run / "config.json").read_text()) == cfg


@pytest.mark.parametrize("change, message", [
    ({"max_steps": "ten"}, "max_steps must be an integer"),
    ({"learning_rate": 0.1}, "unknown setting learning_rate"),
    ({"ddpm": {"level": 1, "shape": {"base": 8, "colour": 1}}}, "unknown setting ddpm.shape.colour"),
    ({"model": "gan"}, "unknown model"),
])
def test_a_bad_config_file_is_one_line(tmp_path, change, message):
    from archcomplete.errors import InputError
    from archcomplete.train.config_file import read_train_config
    from flows.pipeline import resolved_config

    path = tmp_path / "c.json"
    path.write_text(json.dumps(resolved_config("upsampler1", "tiny", None) | change))
    with pytest.raises(InputError, match=message) as info:
        read_train_config(path, "upsampler")
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


@pytest.mark.parametrize("model, expected, message", [
    ("upsampler1", "vqgan", "an upsampler config, expected vqgan"),   # it said "a upsampler config"
    ("vqgan", "upsampler", "a vqgan config, expected upsampler"),
])
def test_another_models_config_file_is_refused_by_its_kind(tmp_path, model, expected, message):
    from archcomplete.errors import InputError
    from archcomplete.train.config_file import read_train_config
    from flows.pipeline import resolved_config

    path = tmp_path / "c.json"
    path.write_text(json.dumps(resolved_config(model, "tiny", None)))
    with pytest.raises(InputError) as info:
        read_train_config(path, expected)
    assert str(info.value) == f"{path}: {message}"


def test_a_spurious_ast_recursion_error_is_parsed_again(tmp_path, monkeypatch):
    """CPython 3.11 can fail a parse made while another thread parses (python/cpython#106905):
    a flow's step keys must not fail with it."""
    import ast

    real, calls = ast.parse, []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise SystemError("AST constructor recursion depth mismatch (before=177, after=74)")
        return real(*args, **kwargs)

    module = tmp_path / "m.py"
    module.write_text("import archcomplete.files\n")
    monkeypatch.setattr(code_digest.ast, "parse", flaky)
    assert code_digest._parse(module)[1] == frozenset({"archcomplete.files"}) and len(calls) == 2
    monkeypatch.setattr(code_digest.ast, "parse", lambda *a, **k: (_ for _ in ()).throw(SystemError("other")))
    other = tmp_path / "n.py"
    other.write_text("x = 1\n")
    with pytest.raises(SystemError, match="other"):   # any other SystemError is a bug, and stays one
        code_digest._parse(other)
