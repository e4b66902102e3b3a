"""The training engine: exact resume after a stop, DDP (2 gloo processes) equal to one
process with the doubled batch, checkpoints refused when they are not ours."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket

import pytest
import torch
import torch.multiprocessing as mp

from archcomplete.errors import InputError
from archcomplete.models.precision import resolve
from archcomplete.models.vqgan import VQGANShape
from archcomplete.train.checkpoint import load_checkpoint, save_checkpoint
from archcomplete.train.config import TrainConfig, VQGANTrain
from archcomplete.train.engine import batch_positions, train
from archcomplete.train.vqgan import vqgan_recipe

MICRO = TrainConfig("vqgan", "micro", batch_size=2, max_steps=6, log_every=1, ckpt_every=3,
                    vqgan=VQGANTrain(shape=VQGANShape(channels=(4, 8, 8, 8), res_blocks=1, light_top=True,
                                                      codebook_size=16, code_dim=8, restart_every=2),
                                     disc_channels=4, disc_start=4, beta=0.0, lr=1e-3, disc_lr=1e-3,
                                     perceptual_weights="random", box_margin=8))  # one box: ranks agree


@pytest.fixture(scope="module")
def store(store3):
    return str(store3)   # the session's 3-house store (tests/conftest.py)


def _losses(run):
    return [json.loads(line) for line in open(run / "metrics.jsonl")]


def test_batches_are_a_function_of_the_step():
    a = [batch_positions(s, 4, 10, seed=3) for s in range(5)]
    assert a == [batch_positions(s, 4, 10, seed=3) for s in range(5)]
    flat = sum(a[:5], [])[:20]
    assert sorted(flat[:10]) == list(range(10)) and sorted(flat[10:20]) == list(range(10))  # epochs


def test_resume_continues_exactly(store, tmp_path):
    full = tmp_path / "full"
    train(vqgan_recipe(store), MICRO, full, progress=False)
    part = tmp_path / "part"
    train(vqgan_recipe(store), MICRO, part, max_steps=3, progress=False)
    with pytest.raises(ValueError, match="--resume"):
        train(vqgan_recipe(store), MICRO, part, progress=False)
    with open(part / "metrics.jsonl", "a") as fh:   # what a kill -9 after the step-3 checkpoint leaves
        fh.write(json.dumps({"step": 4, "loss": -1.0}) + "\n" + '{"step": 5, "lo')
    (part / "checkpoint.pt.4242-0badcafe.tmp").write_bytes(b"half a checkpoint")   # killed while saving step 6
    train(vqgan_recipe(store), MICRO, part, resume=True, progress=False)
    a, b = _losses(full), _losses(part)
    assert train(vqgan_recipe(store), MICRO, part, resume=True, progress=False) == {"step": 6}   # at its end
    assert _losses(part) == b
    assert [r["step"] for r in b] == [1, 2, 3, 4, 5, 6]
    assert not list(part.glob("*.tmp"))
    for ra, rb in zip(a, b):  # the loss curve continues as if never stopped (disc joins at 4)
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-6, abs=1e-7), (ra, rb)
        assert ra["disc"] == pytest.approx(rb["disc"], rel=1e-6, abs=1e-7)
    sa, sb = load_checkpoint(full / "checkpoint.pt", "vqgan"), load_checkpoint(part / "checkpoint.pt", "vqgan")
    wa, wb = sa["modules"]["vqgan"], sb["modules"]["vqgan"]
    assert all(torch.allclose(wa[k].float(), wb[k].float(), atol=1e-6) for k in wa)
    # MICRO's precision is auto: bf16 on a CPU with AMX/AVX-512 BF16, recorded; the codebook
    # (restarted every 2 steps from encoder outputs) stays fp32 under the autocast
    assert sa["precision"] == resolve("auto", "cpu") == sb["precision"]
    assert wa["quantizer.codebook.weight"].dtype == torch.float32


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_run_at_a_checkpoint_that_resumes_exactly(store, tmp_path, signum):
    """SIGTERM (a scheduler, a cancellation) or Ctrl-C during step 2 of 6, with checkpoints every
    3 steps: the run ends after step 2 with its checkpoint there, not at step 0's state, and
    resumes to the run that was never stopped."""
    from archcomplete.faults import Stopped

    def signalled_at_step_2(cfg, device, world):
        recipe = vqgan_recipe(store)(cfg, device, world)
        step = recipe.step

        def step_then_signal(micro, k, sync):
            out = step(micro, k, sync)
            if k == 1:
                signal.raise_signal(signum)   # arrives mid-run, as from outside
            return out
        recipe.step = step_then_signal
        return recipe

    before = signal.getsignal(signum)
    run = tmp_path / "run"
    with pytest.raises(Stopped, match=rf"run .*run: step 2: stopped by {signum.name}; the step-2 checkpoint is "
                                      "saved: run the same command with --resume to continue"):
        train(signalled_at_step_2, MICRO, run, progress=False)
    assert signal.getsignal(signum) is before                 # the handler it found is back
    assert load_checkpoint(run / "checkpoint.pt", "vqgan")["step"] == 2
    assert [r["step"] for r in _losses(run)] == [1, 2] and "stop_requested" not in _losses(run)[0]
    train(vqgan_recipe(store), MICRO, run, resume=True, progress=False)
    full = tmp_path / "full"
    train(vqgan_recipe(store), MICRO, full, progress=False)
    for ra, rb in zip(_losses(full), _losses(run), strict=True):
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-6, abs=1e-7), (ra, rb)


def test_a_run_resumes_only_on_the_houses_it_trained_on(store, store2, tmp_path):
    """Resumed on another store or split, a checkpoint would record only the new houses, and
    evaluation would count the ones it trained on first as held out."""
    from archcomplete.train.init import check_same_data
    from archcomplete.train.split import make_split

    run = tmp_path / "run"
    train(vqgan_recipe(store), MICRO, run, max_steps=3, progress=False)
    before = (run / "checkpoint.pt").read_bytes()
    with pytest.raises(InputError, match=r"checkpoint.pt: holds a run of other training data \(it trained on the "
                                         r"store .*store3.*, and .*store2.* holds other houses\)"):
        train(vqgan_recipe(str(store2)), MICRO, run, resume=True, progress=False)
    with pytest.raises(InputError, match=r"it trained on 3 of the store's houses \(--holdout 0\), this split has "
                                         r"2 \(--holdout 1\)"):
        train(vqgan_recipe(store, make_split(store, 1)), MICRO, run, resume=True, progress=False)
    assert (run / "checkpoint.pt").read_bytes() == before
    copy = shutil.copytree(store, tmp_path / "copy.zarr")     # the same houses at another place: allowed
    train(vqgan_recipe(str(copy)), MICRO, run, resume=True, progress=False)
    assert load_checkpoint(run / "checkpoint.pt", "vqgan")["step"] == 6
    from archcomplete.folder_lock import folder_lock

    with folder_lock(run, "another training"):   # the same command running elsewhere
        with pytest.raises(InputError, match=r"run: is in use by another training \(process \d+\)"):
            train(vqgan_recipe(store), MICRO, run, resume=True, progress=False)
    assert load_checkpoint(run / "checkpoint.pt", "vqgan")["step"] == 6
    # a transformer resumed on another VQGAN's tokens, or on its own VQGAN trained further
    gpt = {"metadata": {"vqgan_run": "/r/vq", "vqgan_sha256": "a"}}
    with pytest.raises(InputError, match=r"the VQGAN run /r/vq has changed since it trained on its tokens"):
        check_same_data(gpt, {"vqgan_run": "/r/vq", "vqgan_sha256": "b"}, run / "checkpoint.pt")
    with pytest.raises(InputError, match=r"trained on the tokens of the VQGAN run /r/vq, not of /r/other"):
        check_same_data(gpt, {"vqgan_run": "/r/other", "vqgan_sha256": "b"}, run / "checkpoint.pt")
    check_same_data(gpt, {"vqgan_run": "/elsewhere/vq", "vqgan_sha256": "a"}, run / "checkpoint.pt")  # a copy
    check_same_data({"metadata": {}}, {"split": {"fingerprint": "x", "rows": [1]}}, run / "checkpoint.pt")  # no split
    # a resume that would train other parts (--trains), and a checkpoint whose optimiser state
    # fits no group of this run's (a setting check_resumable does not know of): one line each, the run kept
    frozen = dataclasses.replace(MICRO.vqgan, trains="decoder", shape=dataclasses.replace(MICRO.vqgan.shape,
                                                                                            restart_every=0))
    with pytest.raises(InputError, match=r"holds a run of other trained parts \(vqgan.trains all in the run, decoder "
                                         r"in this config\); .*, or start a new run from its weights with --init-from"):
        train(vqgan_recipe(store), MICRO.replace(vqgan=frozen), run, resume=True, progress=False)
    state = load_checkpoint(run / "checkpoint.pt", "vqgan")
    state["optimizers"]["vqgan"]["param_groups"][0]["params"].pop()
    save_checkpoint(run / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"})
    before = (run / "checkpoint.pt").read_bytes()
    with pytest.raises(InputError, match=r"checkpoint.pt: its optimiser state 'vqgan' does not fit the run this "
                                         r"config makes \(loaded state dict contains a parameter group .*\); resume "
                                         r"it with the settings it was started with \(--config .*config.json\)$"):
        train(vqgan_recipe(store), MICRO, run, resume=True, progress=False)
    assert (run / "checkpoint.pt").read_bytes() == before


def test_a_run_resumed_in_another_precision_records_both(store, tmp_path):
    """A run may be resumed on other hardware, where ``auto`` picks another precision: its
    checkpoint and its model card record each stretch ([first step, precision]), not only the
    last one."""
    from archcomplete.train.export import export_run

    run = tmp_path / "run"
    train(vqgan_recipe(store), MICRO.replace(precision="fp32"), run, max_steps=2, progress=False)
    assert load_checkpoint(run / "checkpoint.pt", "vqgan")["precisions"] == [[0, "fp32"]]
    train(vqgan_recipe(store), MICRO.replace(precision="bf16"), run, max_steps=3, resume=True, progress=False)
    train(vqgan_recipe(store), MICRO.replace(precision="bf16"), run, max_steps=4, resume=True, progress=False)
    state = load_checkpoint(run / "checkpoint.pt", "vqgan")
    assert state["step"] == 4 and state["precision"] == "bf16"
    assert state["precisions"] == [[0, "fp32"], [2, "bf16"]]
    card = json.loads((export_run(run, tmp_path / "shipped", {"model": "vqgan"}).parent / "card.json").read_text())
    assert card["precision"] == "bf16" and card["precisions"] == [[0, "fp32"], [2, "bf16"]]
    old = {k: v for k, v in state.items() if k not in ("format", "precisions")}   # a run from before the record
    save_checkpoint(run / "checkpoint.pt", old)
    train(vqgan_recipe(store), MICRO.replace(precision="fp32"), run, max_steps=5, resume=True, progress=False)
    assert load_checkpoint(run / "checkpoint.pt", "vqgan")["precisions"] == [[0, "bf16"], [4, "fp32"]]


def _ddp_worker(rank: int, world: int, port: int, store: str, run: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    train(vqgan_recipe(store), MICRO.replace(batch_size=2, max_steps=3, precision="fp32"), run, progress=False)
    torch.distributed.destroy_process_group()


def test_two_gloo_processes_match_one_process_with_the_doubled_batch(store, tmp_path, capfd):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.start_processes(_ddp_worker, args=(2, port, store, str(tmp_path / "ddp")), nprocs=2, start_method="spawn")
    # the VQGAN's rank-local buffers are asked for as this torch asks (train/data_parallel.py), not
    # by the deprecated broadcast_buffers=False, whose FutureWarning each rank printed per module
    assert "FutureWarning" not in capfd.readouterr().err
    single = tmp_path / "single"   # like with like: fp32 both (bf16 rounds the two splits apart by ~5e-4)
    train(vqgan_recipe(store), MICRO.replace(batch_size=2, max_steps=3, precision="fp32"), single, progress=False)
    for ra, rb in zip(_losses(tmp_path / "ddp"), _losses(single)):
        assert ra["rec"] == pytest.approx(rb["rec"], rel=1e-4), (ra, rb)
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-4), (ra, rb)


def test_checkpoints_of_other_kinds_or_corrupt_are_refused(tmp_path):
    save_checkpoint(tmp_path / "t.pt", {"kind": "transformer", "step": 1})
    with pytest.raises(InputError, match="a transformer checkpoint, expected vqgan"):
        load_checkpoint(tmp_path / "t.pt", "vqgan")
    (tmp_path / "bad.pt").write_bytes(b"\x80\x02garbage")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(InputError, match="not an archcomplete checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_weights_that_do_not_fit_their_model_are_refused_naming_the_first_mismatch(tmp_path):
    """A transformer checkpoint whose weights did not fit its model ended in torch's traceback,
    and the VQGAN's refusal quoted only torch's first line, which names the class. A checkpoint
    without its settings or weights ended in a KeyError's, in every command that read it."""
    from archcomplete.pretrained import run_folder
    from archcomplete.train.inference import load_gpt, load_vqgan

    for kind, key, load in (("transformer", "gpt", load_gpt), ("vqgan", "vqgan", load_vqgan)):
        run = tmp_path / kind
        shutil.copytree(run_folder("pretrained", kind), run)
        state = load_checkpoint(run / "checkpoint.pt", kind)
        weights = state["modules"][key]
        first = next(iter(weights))
        shape = list(weights[first].shape)
        weights[first] = torch.zeros(2)
        if kind == "vqgan":
            weights["decoder.extra"] = torch.zeros(1)
        save_checkpoint(run / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"})
        mismatch = (f"size mismatch for {first}: copying a param with shape torch.Size([2]) from checkpoint, the "
                    f"shape in current model is torch.Size({shape})")
        if kind == "vqgan":         # torch lists the unexpected key first; the line says one more follows
            mismatch = 'Unexpected key(s) in state_dict: "decoder.extra" (and 1 more)'
        with pytest.raises(InputError) as info:
            load(run)
        assert str(info.value) == f"{run / 'checkpoint.pt'}: weights or settings do not fit the model ({mismatch})"
    # a checkpoint cut down to its marks, and one whose settings lack the model's part: one line, not a KeyError
    save_checkpoint(run / "checkpoint.pt", {"kind": "vqgan", "step": 1})
    with pytest.raises(InputError, match=r"checkpoint.pt: an incomplete vqgan checkpoint \(no config, modules, "
                                         r"metadata\); it was not written whole by archcomplete$"):
        load_vqgan(run)
    save_checkpoint(run / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"} | {"config": {}})
    with pytest.raises(InputError, match=r"weights or settings do not fit the model \(it has no 'vqgan'\)$"):
        load_vqgan(run)


def test_a_store_that_fails_validation_is_refused_before_training(store, tmp_path):
    import shutil

    import zarr

    bad = tmp_path / "bad.zarr"
    shutil.copytree(store, bad)
    root = zarr.open_group(str(bad), mode="r+")
    attrs = dict(root.attrs)
    attrs["complete"] = False
    root.attrs.update(attrs)
    with pytest.raises(InputError, match="fails validation"):
        train(vqgan_recipe(str(bad)), MICRO, tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()
