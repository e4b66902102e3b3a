# Prefect 3 deployments of archcomplete (see deploy/README.md).
#
# Deploy from the repository root: entrypoints are paths relative to the directory that
# `prefect deploy` runs in, not to this file.
#
#   export ARCHCOMPLETE_CPU_POOL=archcomplete-cpu ARCHCOMPLETE_GPU_POOL=archcomplete-gpu
#   cd REPO && prefect deploy --prefect-file deploy/prefect.yaml --all
#   cd REPO && prefect deploy --prefect-file deploy/prefect.yaml --name pipeline
#
# Environment variables read when `prefect deploy` runs:
#   ARCHCOMPLETE_CPU_POOL    the process pool of data-build and pipeline (required: Prefect's
#                            `{{ $VAR }}` has no default, and an unset one is left in the
#                            text, so the pool lookup fails by name; `--pool NAME` overrides it)
#   ARCHCOMPLETE_GPU_POOL    the GPU pool (Docker, Kubernetes or a process worker on a GPU
#                            machine) of retrain and evaluate (required when they are deployed)
#   ARCHCOMPLETE_WORKDIR     where the CPU deployments' flow runs start (the checkout the
#                            process worker sees); default: the directory `prefect deploy`
#                            runs in, i.e. the repository root
#   ARCHCOMPLETE_GPU_WORKDIR where the GPU deployments' flow runs start; default:
#                            /opt/archcomplete, the code folder of deploy/docker/Dockerfile.*
#                            (set it to the checkout for a process worker on a GPU machine)
# The working directories are resolved by the build steps below (a shell `${VAR:-default}`,
# the only way to give a default) and stored in each deployment's pull step, so the workers
# need none of these variables. Relative paths in the parameters (out/...) are relative to
# that working directory.

name: archcomplete
prefect-version: 3.9.4

build:
  - prefect.deployments.steps.run_shell_script:
      id: workdir
      script: sh -c 'printf "%s" "${ARCHCOMPLETE_WORKDIR:-$(pwd -P)}"'
      stream_output: false

push: null

pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ workdir.stdout }}"

definitions:
  gpu_actions:
    build: &gpu_build
      - prefect.deployments.steps.run_shell_script:
          id: workdir
          script: sh -c 'printf "%s" "${ARCHCOMPLETE_GPU_WORKDIR:-/opt/archcomplete}"'
          stream_output: false
  work_pools:
    cpu: &cpu_pool
      name: "{{ $ARCHCOMPLETE_CPU_POOL }}"

deployments:
  # The dataset store, nightly. The scheduled runs then trigger `retrain` on the new store
  # (its plan unchanged, every retrain step comes from the cache). Runs started by hand do
  # not, unless given --param retrain_deployment=archcomplete-retrain/retrain.
  - name: data-build
    description: "Build or resume the dataset store (Zarr; a path or an fsspec URL such as s3://bucket/ds.zarr), shards on Dask."
    entrypoint: flows/data.py:data_build
    tags: [archcomplete, data]
    work_pool: *cpu_pool
    parameters:
      sources: []
      out: out/data/dataset.zarr
      procedural: 64
      augment: 2
      seed: 0
      houses_per_shard: 16
      workers: 4
      dask_address: null
      overwrite: changed
      retrain_deployment: null
      retrain_parameters: {}
    schedules:
      - cron: "0 2 * * *"
        timezone: UTC
        slug: nightly
        active: true
        parameters:
          retrain_deployment: archcomplete-retrain/retrain

  # Everything after the data build, from an existing store, on the GPU pool: each training
  # step is `torchrun --nproc_per_node 4`, one step at a time, on the run's 4 GPUs.
  - name: retrain
    description: "Train both stages (paper preset) on a store, evaluate, sample designs; each step cached on its inputs."
    entrypoint: flows/pipeline.py:retrain
    tags: [archcomplete, train, gpu]
    concurrency_limit: 1
    build: *gpu_build
    work_pool:
      name: "{{ $ARCHCOMPLETE_GPU_POOL }}"
      job_variables:
        gpu_count: 4
    parameters:
      data: out/data/dataset.zarr
      out: out/retrain
      preset: paper
      levels: [1, 2, 3]
      nproc_per_node: 4
      parallel: 1
      designs: 16
      detail_to: 512

  # The paper's metrics and the report for trained runs (the layout retrain writes).
  - name: evaluate
    description: "COV / MMD / 1-NNA, UHD / TMD, novelty and IoU of trained runs, as report.md / report.html and artifacts."
    entrypoint: flows/evaluate.py:evaluate
    tags: [archcomplete, evaluate, gpu]
    build: *gpu_build
    work_pool:
      name: "{{ $ARCHCOMPLETE_GPU_POOL }}"
      job_variables:
        gpu_count: 1
    parameters:
      transformer: out/retrain/runs/transformer
      data: out/data/dataset.zarr
      out: out/evaluate
      upsamplers: [out/retrain/runs/upsampler1, out/retrain/runs/upsampler2, out/retrain/runs/upsampler3]

  # The whole DAG (data build -> both stages -> evaluate -> designs) on the CPU pool, with
  # the tiny preset: a smoke run of the deployment path, or a CPU-only installation.
  - name: pipeline
    description: "Data build, stage 1 and stage 2 training, evaluation and designs in one flow run."
    entrypoint: flows/pipeline.py:pipeline
    tags: [archcomplete, pipeline]
    work_pool: *cpu_pool
    parameters:
      out: out/pipeline
      procedural: 8
      augment: 2
      preset: tiny
      levels: [1, 2, 3]
      nproc_per_node: 1
      parallel: 2
      workers: 2
      designs: 4
      detail_to: 256
