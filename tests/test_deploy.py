"""The deployment folder: the work-pool base job templates render (with Prefect's own
templating, the way a worker builds a job) GPUs for ``gpu_count``; ``deploy/prefect.yaml``
points at flows and parameters that exist; and, end to end, a real ``prefect server`` and
process worker run the ``data-build`` deployment deployed from ``deploy/prefect.yaml``.

The ``prefect_stack`` fixture (one server and one process worker per module) is meant to be
reused by other deployment tests in this module: ``stack.deploy(name)``,
``stack.run_deployment_and_wait("flow/deployment", params)``, ``stack.task_runs(run)``.
"""

from __future__ import annotations

import asyncio
import copy
import json
import os
import re
import shlex
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

from flows.server import free_port, stop, wait_healthy

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
POOLS = DEPLOY / "work-pools"
BIN = Path(sys.executable).parent
PREFECT = str(BIN / "prefect") if (BIN / "prefect").exists() else "prefect"

CPU_DEPLOYMENTS = {"data-build", "pipeline"}      # on the process pool
GPU_DEPLOYMENTS = {"retrain", "evaluate"}         # on a Docker or Kubernetes GPU pool
GPU_NODE_LABEL = {"nvidia.com/gpu.present": "true"}


def template(name: str) -> dict:
    return json.loads((POOLS / f"{name}.json").read_text())


def render(base_job_template: dict, values: dict) -> dict:
    """The job configuration a worker makes of a base job template: the variables' defaults
    (as ``BaseJobConfiguration._get_base_config_defaults`` takes them: those not null),
    overridden by the deployment's / flow run's job variables, put into the
    ``job_configuration`` by Prefect's ``apply_values``."""
    from prefect.utilities.templating import apply_values

    props = base_job_template["variables"]["properties"]
    variables = {k: v["default"] for k, v in props.items() if v.get("default") is not None}
    variables.update(values)
    return apply_values(copy.deepcopy(base_job_template["job_configuration"]), variables)


def prefect_yaml() -> dict:
    return yaml.safe_load((DEPLOY / "prefect.yaml").read_text())


def deployment(name: str) -> dict:
    found = [d for d in prefect_yaml()["deployments"] if d["name"] == name]
    assert len(found) == 1, f"deploy/prefect.yaml has {len(found)} deployments named {name!r}"
    return found[0]


# -- work-pool templates ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["process", "docker", "kubernetes"])
def test_template_is_a_valid_base_job_template(name):
    import jsonschema
    from prefect.server.schemas.actions import validate_base_job_template

    t = template(name)
    validate_base_job_template(t)          # what the server checks on `work-pool create`
    jsonschema.Draft202012Validator.check_schema(t["variables"])
    props = t["variables"]["properties"]
    defaults = {k: v["default"] for k, v in props.items() if "default" in v and v["default"] is not None}
    jsonschema.validate(defaults, t["variables"])
    env = render(t, {})["env"]
    assert env["DO_NOT_TRACK"] == "1" and env["PREFECT_SERVER_ANALYTICS_ENABLED"] == "false"
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == props["omp_num_threads"]["default"]
    assert render(t, {"omp_num_threads": "3"})["env"]["OMP_NUM_THREADS"] == "3"


def test_process_template_extends_prefects_default():
    from prefect.workers.process import ProcessWorker

    default = ProcessWorker.get_default_base_job_template()
    ours = template("process")
    assert set(default["job_configuration"]) <= set(ours["job_configuration"])
    assert set(default["variables"]["properties"]) <= set(ours["variables"]["properties"])
    assert ours["job_configuration"]["working_dir"] == "{{ working_dir }}"
    assert render(ours, {})["env"]["OMP_NUM_THREADS"] == "1"


@pytest.mark.parametrize("n", [1, 4])
def test_kubernetes_template_requests_gpu_count_gpus(n):
    manifest = render(template("kubernetes"), {"gpu_count": n})["job_manifest"]
    assert "{{" not in json.dumps(manifest), "a placeholder was left in the manifest"
    pod = manifest["spec"]["template"]["spec"]
    container = pod["containers"][0]
    assert container["resources"]["limits"]["nvidia.com/gpu"] == n
    assert pod["nodeSelector"] == GPU_NODE_LABEL
    assert {"key": "nvidia.com/gpu", "operator": "Exists", "effect": "NoSchedule"} in pod["tolerations"]
    shm = {v["name"]: v for v in pod["volumes"]}["dshm"]
    assert shm["emptyDir"]["medium"] == "Memory"
    assert {"name": "dshm", "mountPath": "/dev/shm"} in container["volumeMounts"]
    assert manifest["kind"] == "Job" and container["image"] == "archcomplete:cuda"


def test_kubernetes_template_defaults_to_one_gpu_and_takes_other_nodes():
    t = template("kubernetes")
    pod = render(t, {})["job_manifest"]["spec"]["template"]["spec"]
    assert pod["containers"][0]["resources"]["limits"] == {"nvidia.com/gpu": 1}
    pod = render(t, {"node_selector": {"pool": "a100"}, "cpu_limit": "8"})["job_manifest"]["spec"]["template"]["spec"]
    assert pod["nodeSelector"] == {"pool": "a100"}
    assert pod["containers"][0]["resources"]["limits"] == {"cpu": "8", "nvidia.com/gpu": 1}


@pytest.mark.parametrize("n", [1, 4, -1])
def test_docker_template_passes_gpu_count_as_a_device_request(n):
    cfg = render(template("docker"), {"gpu_count": n})
    kwargs = cfg["container_create_kwargs"]
    # prefect-docker passes container_create_kwargs to docker-py's containers.create, whose
    # DeviceRequest(**request) needs an int count: `docker run --gpus N` as an API call
    assert kwargs["device_requests"] == [{"driver": "nvidia", "count": n, "capabilities": [["gpu"]]}]
    assert type(kwargs["device_requests"][0]["count"]) is int
    assert kwargs["shm_size"] == "16g"
    assert cfg["image"] == "archcomplete:cuda" and "{{" not in json.dumps(cfg)


# -- prefect.yaml -------------------------------------------------------------------------
def test_prefect_yaml_has_the_four_deployments_on_env_named_pools():
    spec = prefect_yaml()
    assert {d["name"] for d in spec["deployments"]} == CPU_DEPLOYMENTS | GPU_DEPLOYMENTS
    for d in spec["deployments"]:
        want = "ARCHCOMPLETE_CPU_POOL" if d["name"] in CPU_DEPLOYMENTS else "ARCHCOMPLETE_GPU_POOL"
        assert d["work_pool"]["name"] == "{{ $" + want + " }}", d["name"]
        steps = d.get("build", spec["build"])
        assert any(s.get("prefect.deployments.steps.run_shell_script", {}).get("id") == "workdir" for s in steps)
    assert spec["pull"] == [{"prefect.deployments.steps.set_working_directory": {"directory": "{{ workdir.stdout }}"}}]
    assert "/work/" not in (DEPLOY / "prefect.yaml").read_text()


def _workdir_script(name: str) -> str:
    spec = prefect_yaml()
    steps = deployment(name).get("build", spec["build"])
    return next(s["prefect.deployments.steps.run_shell_script"] for s in steps
                if "prefect.deployments.steps.run_shell_script" in s)["script"]


@pytest.mark.parametrize("name,default", [("data-build", None), ("retrain", "/opt/archcomplete")])
def test_workdir_step_defaults_and_takes_the_env_var(name, default, tmp_path, monkeypatch):
    from prefect.deployments.steps.utility import run_shell_script

    var = "ARCHCOMPLETE_WORKDIR" if default is None else "ARCHCOMPLETE_GPU_WORKDIR"
    script = _workdir_script(name)
    monkeypatch.delenv(var, raising=False)
    out = asyncio.run(run_shell_script(script, directory=str(tmp_path), stream_output=False))
    assert out["stdout"] == (default or str(tmp_path.resolve()))
    monkeypatch.setenv(var, "/srv/archcomplete")
    out = asyncio.run(run_shell_script(script, directory=str(tmp_path), stream_output=False))
    assert out["stdout"] == "/srv/archcomplete"


@pytest.mark.parametrize("name", sorted(CPU_DEPLOYMENTS | GPU_DEPLOYMENTS))
def test_deployment_points_to_a_flow_and_its_parameters(name, monkeypatch):
    import inspect

    import jsonschema
    from prefect.flows import load_flow_from_entrypoint
    from prefect.utilities.callables import parameter_schema

    d = deployment(name)
    path, func = d["entrypoint"].split(":")
    if path == "flows/pipeline.py" and not (REPO / path).exists():
        pytest.skip("flows/pipeline.py is not written yet")
    assert (REPO / path).is_file(), d["entrypoint"]
    monkeypatch.chdir(REPO)                 # entrypoints are relative to where `prefect deploy` runs
    flow = load_flow_from_entrypoint(d["entrypoint"])
    assert flow.fn.__name__ == func
    sig = inspect.signature(flow.fn)
    params = dict(d.get("parameters") or {})
    for s in d.get("schedules") or []:
        assert set(s.get("parameters", {})) <= set(sig.parameters), f"{name}: schedule sets unknown parameters"
    assert set(params) <= set(sig.parameters), f"{name}: {sorted(set(params) - set(sig.parameters))} are not parameters"
    required = {p for p, v in sig.parameters.items() if v.default is inspect.Parameter.empty}
    assert required <= set(params), f"{name}: a scheduled or plain run would lack {sorted(required - set(params))}"
    schema = parameter_schema(flow).model_dump()
    for values in [params] + [params | s.get("parameters", {}) for s in d.get("schedules") or []]:
        jsonschema.validate(values, schema)   # what the server enforces on a flow run's parameters
    pool = template("process") if name in CPU_DEPLOYMENTS else None
    job_vars = d["work_pool"].get("job_variables") or {}
    for t in [pool] if pool else [template("docker"), template("kubernetes")]:
        assert set(job_vars) <= set(t["variables"]["properties"]), f"{name}: unknown job variables"
        jsonschema.validate(job_vars, t["variables"])


def test_data_build_runs_nightly_and_then_triggers_retrain():
    from prefect.client.schemas.schedules import CronSchedule

    d = deployment("data-build")
    (nightly,) = d["schedules"]
    CronSchedule(cron=nightly["cron"], timezone=nightly.get("timezone"))   # a valid cron
    minute, hour, dom, month, dow = nightly["cron"].split()
    assert dom == month == dow == "*" and minute.isdigit() and hour.isdigit()
    retrain = deployment("retrain")
    assert nightly["parameters"]["retrain_deployment"] == "archcomplete-retrain/retrain"
    assert retrain["entrypoint"] == "flows/pipeline.py:retrain"
    assert d["parameters"].get("retrain_deployment") is None     # a run by hand builds only
    assert retrain["work_pool"]["job_variables"]["gpu_count"] == retrain["parameters"]["nproc_per_node"]


def test_dockerfiles_copy_what_exists():
    ignored = [ln.strip().rstrip("/") for ln in (REPO / ".dockerignore").read_text().splitlines()
               if ln.strip() and not ln.startswith("#")]
    assert {".venv", "out"} <= set(ignored)
    for name in ("Dockerfile.cpu", "Dockerfile.cuda"):
        text = (DEPLOY / "docker" / name).read_text()
        copies = re.findall(r"^COPY\s+(?!--from)(.+)$", text, flags=re.M)
        assert copies, name
        for line in copies:
            *sources, _dest = shlex.split(line)
            for src in sources:
                assert (REPO / src).exists(), f"{name} copies {src}, which the build context lacks"
                assert src.rstrip("/") not in ignored, f"{name} copies {src}, which .dockerignore drops"
        assert "constraints.txt" in text and "pip install" in text
    assert "download.pytorch.org/whl/${TORCH_CUDA}" in (DEPLOY / "docker" / "Dockerfile.cuda").read_text()


# -- a real server and a process worker ---------------------------------------------------
def _tail(path: Path, n: int = 4000) -> str:
    return path.read_text(errors="replace")[-n:] if path.exists() else "(no log)"


@dataclass
class PrefectStack:
    """A running server and process worker: ``env`` is what every ``prefect`` subprocess
    gets (the temporary PREFECT_HOME, PREFECT_API_URL, ARCHCOMPLETE_CPU_POOL=pool, ...)."""

    api_url: str
    env: dict
    pool: str
    root: Path
    logs: dict = field(default_factory=dict)          # name -> log file of the server / worker
    worker: subprocess.Popen | None = None

    def cli(self, *args: str, cwd: Path = REPO, timeout: float = 180) -> str:
        """A ``prefect`` command against this server; its output, or a failure with it."""
        proc = subprocess.run([PREFECT, *args], cwd=cwd, env=self.env, capture_output=True, text=True,
                              timeout=timeout)
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"prefect {' '.join(args)} exited {proc.returncode}:\n{out[-4000:]}"
        return out

    @contextmanager
    def client(self):
        """A sync Prefect client of this server (``with stack.client() as c: ...``)."""
        from prefect.client.orchestration import get_client
        from prefect.settings import PREFECT_API_URL, temporary_settings

        with temporary_settings(updates={PREFECT_API_URL: self.api_url}):
            with get_client(sync_client=True) as c:
                yield c

    def deploy(self, name: str, *extra: str, cwd: Path = REPO) -> str:
        """``prefect deploy --prefect-file deploy/prefect.yaml --name NAME [EXTRA...]`` from
        ``cwd`` (the repository root: entrypoints are relative to it)."""
        return self.cli("--no-prompt", "deploy", "--prefect-file", str(DEPLOY / "prefect.yaml"), "--name", name,
                        *extra, cwd=cwd)

    def run_deployment(self, deployment: str, params: dict) -> uuid.UUID:
        """A flow run of DEPLOYMENT with ``params``, as ``prefect deployment run`` makes one (the
        server checks them against the deployment's schema); its id. Through the client: the
        CLI costs a Prefect import (about 4 s of CPU) a run."""
        with self.client() as c:
            dep = c.read_deployment_by_name(deployment)
            unknown = set(params) - set(dep.parameter_openapi_schema.get("properties", {}))
            assert not unknown, f"{deployment} takes no parameters {sorted(unknown)}"    # as the CLI refuses them
            return c.create_flow_run_from_deployment(dep.id, parameters=params).id

    def wait(self, run_id: uuid.UUID, timeout: float = 300):
        """The flow run once final; a failure with its logs unless it COMPLETED."""
        deadline = time.monotonic() + timeout
        with self.client() as c:
            while True:
                run = c.read_flow_run(run_id)
                if run.state is not None and run.state.is_final():
                    break
                if time.monotonic() > deadline or self.worker.poll() is not None:
                    pytest.fail(f"flow run {run_id} is {run.state and run.state.name} after {timeout}s "
                                f"(worker exit code {self.worker.poll()}):\n{self.run_logs(run_id)}\n"
                                f"worker log:\n{_tail(self.logs['worker'])}")
                time.sleep(1)
        if not run.state.is_completed():
            pytest.fail(f"flow run {run_id} ended {run.state.name}: {run.state.message}\n{self.run_logs(run_id)}\n"
                        f"worker log:\n{_tail(self.logs['worker'])}")
        return run

    def run_deployment_and_wait(self, deployment: str, params: dict, timeout: float = 300):
        return self.wait(self.run_deployment(deployment, params), timeout)

    def run_logs(self, run_id: uuid.UUID) -> str:
        """The flow run's last 200 log lines (task runs' included), oldest first."""
        from prefect.client.schemas.filters import LogFilter, LogFilterFlowRunId
        from prefect.client.schemas.sorting import LogSort

        with self.client() as c:
            logs = c.read_logs(LogFilter(flow_run_id=LogFilterFlowRunId(any_=[run_id])), limit=200,
                               sort=LogSort.TIMESTAMP_DESC)
        return "\n".join(f"{x.timestamp:%H:%M:%S} {x.message}" for x in reversed(logs))[-8000:]

    def task_runs(self, run_id: uuid.UUID, expect: int | None = None, timeout: float = 30) -> list:
        """The flow run's task runs; with ``expect``, once that many are recorded in a final
        state (the server records task-run states from events, a moment after the run)."""
        from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId

        deadline = time.monotonic() + timeout
        with self.client() as c:
            while True:
                runs = c.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[run_id])))
                settled = [t for t in runs if t.state is not None and t.state.is_final()]
                if expect is None or len(settled) >= expect or time.monotonic() > deadline:
                    return runs
                time.sleep(0.5)


@pytest.fixture(scope="module")
def prefect_stack(tmp_path_factory):
    """A ``prefect server`` on 127.0.0.1 (temporary PREFECT_HOME, no UI, scheduler or
    analytics) and a ``prefect worker`` on a process pool made from
    deploy/work-pools/process.json; both killed (process groups) at the end."""
    root = tmp_path_factory.mktemp("prefect-stack")
    port = free_port()
    pool = "archcomplete-test-cpu"
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("PREFECT_") and k not in ("ARCHCOMPLETE_WORKDIR", "ARCHCOMPLETE_GPU_WORKDIR")}
    env.update(
        PREFECT_HOME=str(root / "home"), PREFECT_API_URL=f"http://127.0.0.1:{port}/api",
        PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1", PREFECT_SERVER_UI_ENABLED="false",
        PREFECT_SERVER_SERVICES_SCHEDULER_ENABLED="false", PREFECT_SERVER_SERVICES_LATE_RUNS_ENABLED="false",
        PREFECT_SERVER_LOGGING_LEVEL="WARNING", PREFECT_WORKER_QUERY_SECONDS="1", OMP_NUM_THREADS="1",
        ARCHCOMPLETE_CPU_POOL=pool, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
    )
    stack = PrefectStack(env["PREFECT_API_URL"], env, pool, root)
    procs = []

    def start(name: str, *args: str) -> subprocess.Popen:
        log = root / f"{name}.log"
        stack.logs[name] = log
        with open(log, "w") as fh:
            proc = subprocess.Popen([PREFECT, *args], cwd=root, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)
        procs.append(proc)
        return proc

    try:
        server = start("server", "server", "start", "--host", "127.0.0.1", "--port", str(port))
        wait_healthy(stack.api_url, server, stack.logs["server"], timeout_s=180)
        stack.cli("work-pool", "create", pool, "--type", "process", "--base-job-template", str(POOLS / "process.json"),
                  "--overwrite")
        stack.worker = start("worker", "worker", "start", "--pool", pool, "--type", "process")
        yield stack
    finally:
        for proc in reversed(procs):
            stop(proc, grace_s=3)     # the worker takes over 15 s to stop on SIGTERM; nothing here needs it to


@pytest.mark.slow
def test_data_build_deployment_runs_on_a_process_worker_then_hits_the_cache(prefect_stack, tmp_path):
    from archcomplete.store.validate import validate_store

    stack = prefect_stack
    out = stack.deploy("data-build")
    assert "data-build/data-build" in out
    with stack.client() as c:
        dep = c.read_deployment_by_name("data-build/data-build")
        pool = c.read_work_pool(stack.pool)
    # the pool from $ARCHCOMPLETE_CPU_POOL, the working directory from the build step's default
    assert dep.work_pool_name == stack.pool and pool.type == "process"
    assert pool.base_job_template == template("process")
    assert dep.pull_steps == [{"prefect.deployments.steps.set_working_directory": {"directory": str(REPO.resolve())}}]
    assert [s.schedule.cron for s in dep.schedules] == [deployment("data-build")["schedules"][0]["cron"]]

    store = tmp_path / "ds.zarr"
    params = {"procedural": 2, "out": str(store), "workers": 1, "houses_per_shard": 1, "augment": 1}
    first = stack.run_deployment_and_wait("data-build/data-build", params)
    assert first.parameters["out"] == str(store) and first.parameters["overwrite"] == "changed"
    assert validate_store(store) == []
    tasks = stack.task_runs(first.id, expect=5)   # plan, 2 shards, finalise, validate
    shards = sorted(t.state.name for t in tasks if t.name.startswith("build-shard"))
    assert shards == ["Completed", "Completed"], [(t.name, t.state.name) for t in tasks]

    # the retrain deployment on a GPU pool with no worker: the trigger schedules it, nothing runs it
    gpu_pool = "archcomplete-test-gpu"
    from prefect.client.schemas.actions import WorkPoolCreate

    with stack.client() as c:
        c.create_work_pool(WorkPoolCreate(name=gpu_pool, type="process"), overwrite=True)
    stack.deploy("retrain", "--pool", gpu_pool)
    trigger = {"retrain_deployment": "archcomplete-retrain/retrain", "retrain_parameters": {"preset": "tiny"}}
    # a store built whole is not built again at all (tests/test_flows.py); one whose finalising
    # failed is, and its shards come from the cache the first run left on the worker
    import zarr

    zarr.open_group(str(store), mode="r+").attrs["complete"] = False
    second = stack.run_deployment_and_wait("data-build/data-build", params | trigger)
    tasks = stack.task_runs(second.id, expect=6)
    shards = sorted(t.state.name for t in tasks if t.name.startswith("build-shard"))
    assert shards == ["Cached", "Cached"], f"the second run rebuilt shards: {[(t.name, t.state.name) for t in tasks]}"
    assert validate_store(store) == []
    from prefect.client.schemas.filters import DeploymentFilter, DeploymentFilterName

    with stack.client() as c:
        (retrain,) = c.read_flow_runs(deployment_filter=DeploymentFilter(name=DeploymentFilterName(any_=["retrain"])))
        c.delete_flow_run(retrain.id)
    assert retrain.parameters["data"] == str(store) and retrain.parameters["preset"] == "tiny"
    assert retrain.parameters["nproc_per_node"] == deployment("retrain")["parameters"]["nproc_per_node"]
    assert retrain.state.is_scheduled() and retrain.work_pool_name == gpu_pool


@pytest.mark.slow
def test_pipeline_deployment_runs_the_dag_then_takes_each_step_from_the_cache(prefect_stack, tmp_path):
    """The whole DAG deployed from prefect.yaml runs on the process worker; run again with one
    level's config changed, that level (and the evaluation that reads it) retrains, and every
    other step is Cached. (That an unchanged step keeps its key is
    tests/test_code_digest.py's and tests/test_flow_commands.py's; a run of the same config
    would only show it again, at 25 s.)"""
    from archcomplete.store.validate import validate_store
    from archcomplete.train.checkpoint import load_checkpoint
    from flows.pipeline import MODELS

    stack = prefect_stack
    assert "archcomplete-pipeline/pipeline" in stack.deploy("pipeline")
    out = tmp_path / "pipeline"
    params = {"out": str(out), "procedural": 3, "augment": 1, "houses_per_shard": 2, "workers": 1,
              "steps": {m: 2 for m in MODELS}, "designs": 1, "detail_to": 0, "parallel": 2,
              "evaluation": {"samples": 3, "refs": 3, "points": 128, "completion_inputs": 1, "completions": 2,
                             "upsampler_patches": 4, "heldout_houses": 1}}

    def steps_of(run) -> dict[str, str]:
        summary = json.loads((out / "pipeline.json").read_text())
        return {s["step"]: s["state"] for s in summary["steps"]}

    first = stack.run_deployment_and_wait("archcomplete-pipeline/pipeline", params, timeout=600)
    names = ["train-vqgan", "encode-dataset", "train-transformer", "train-upsampler1", "train-upsampler2",
             "train-upsampler3", "evaluate-models", "sample-designs"]
    assert steps_of(first) == {n: "Completed" for n in names}
    assert validate_store(out / "dataset.zarr") == []
    for model in MODELS:
        state = load_checkpoint(out / "runs" / model / "checkpoint.pt")
        assert state["step"] == 2, model
    assert load_checkpoint(out / "runs" / "vqgan" / "checkpoint.pt")["config"]["max_steps"] == 2
    for f in ("report.md", "report.html", "tables.json"):
        assert (out / "evaluation" / f).stat().st_size > 0
    tables = json.loads((out / "evaluation" / "tables.json").read_text())
    assert tables["reconstruction"]["heldout_houses"] == 1 and len(tables["upsamplers"]) == 3
    samples = json.loads((out / "designs" / "samples.json").read_text())
    assert len(samples["results"]) == 1      # one design: a noisy 2-step one costs ~7 s to write and show
    if 0 not in samples["empty_results"]:
        for suffix in (".glb", ".vox", ".png", ".npz"):
            assert (out / "designs" / f"sample_000{suffix}").stat().st_size > 0

    # run again with one level's config changed: every other step from the cache
    changed = params | {"steps": {**params["steps"], "upsampler2": 3}}
    second = stack.run_deployment_and_wait("archcomplete-pipeline/pipeline", changed, timeout=300)
    expected = {n: "Cached" for n in names} | {"train-upsampler2": "Completed", "evaluate-models": "Completed"}
    assert steps_of(second) == expected
    assert load_checkpoint(out / "runs" / "upsampler2" / "checkpoint.pt")["step"] == 3
