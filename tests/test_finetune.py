"""Fine-tuning and the shipped form of a run: --init-from takes the source's weights and
architecture and records where it started; a weights-only export loads and predicts as the
run it came from (bit for bit under bf16 autocast, whose casts its bf16 weights already are)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from archcomplete.errors import InputError
from archcomplete.models.vqgan import VQGANShape
from archcomplete.pretrained import run_folder, upsampler_folders
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.train.config import TrainConfig, VQGANTrain, upsampler_preset
from archcomplete.train.engine import train
from archcomplete.train.export import export_run, shipped_state
from archcomplete.train.inference import load_upsampler, load_vqgan
from archcomplete.train.upsampler import upsampler_recipe
from archcomplete.train.vqgan import vqgan_recipe

SOURCE = TrainConfig("vqgan", "src", batch_size=2, max_steps=2, log_every=1, ckpt_every=2,
                     vqgan=VQGANTrain(shape=VQGANShape(channels=(4, 8, 8, 16), res_blocks=1, codebook_size=16,
                                                       code_dim=8, restart_every=2),
                                      disc_channels=4, disc_start=100, beta=0.0, lr=1e-3,
                                      perceptual_weights="random", box_margin=8))


@pytest.fixture(scope="module")
def store(store2):
    return str(store2)   # the session's 2-house store (tests/conftest.py)


def test_init_from_takes_the_weights_and_shape_and_records_the_source(store, tmp_path):
    train(vqgan_recipe(store), SOURCE, tmp_path / "src", progress=False)
    other = dataclasses.replace(SOURCE.vqgan, lr=0.0, shape=VQGANShape(channels=(2, 4, 4, 4), code_dim=4))
    train(vqgan_recipe(store), SOURCE.replace(max_steps=1, vqgan=other), tmp_path / "ft", progress=False,
          init_from=tmp_path / "src")
    src, ft = (load_checkpoint(tmp_path / n / "checkpoint.pt", "vqgan") for n in ("src", "ft"))
    assert ft["config"]["vqgan"]["shape"]["channels"] == [4, 8, 8, 16]          # the source's architecture
    assert ft["init_from"]["path"].endswith("src/checkpoint.pt") and len(ft["init_from"]["sha256"]) == 64
    w_src, w_ft = src["modules"]["vqgan"], ft["modules"]["vqgan"]
    assert torch.equal(w_src["encoder.net.0.weight"], w_ft["encoder.net.0.weight"])  # lr 0: unchanged
    with pytest.raises(InputError, match="a vqgan checkpoint, expected upsampler"):
        train(upsampler_recipe(store), upsampler_preset("tiny", 1), tmp_path / "bad", progress=False,
              init_from=tmp_path / "src")


def test_a_finetuned_run_has_seen_what_its_source_saw(store3, tmp_path):
    """Held out means never seen by the weights: a house the source trained on is not held out
    for a run fine-tuned from it, though the fine-tuning left it out (--holdout)."""
    from archcomplete.train.checkpoint import save_checkpoint
    from archcomplete.train.split import describe, make_split, run_split, unseen_rows

    data = str(store3)
    train(vqgan_recipe(data), SOURCE, tmp_path / "all", progress=False)                       # saw houses 0-2
    train(vqgan_recipe(data, make_split(data, 1)), SOURCE, tmp_path / "two", progress=False)  # saw 0 and 1
    last = unseen_rows(data, [make_split(data, 1)])
    assert len(last) >= 1                                                   # house 2's rows
    for source, unseen in (("all", []), ("two", last)):
        ft = tmp_path / f"ft-{source}"
        train(vqgan_recipe(data, make_split(data, 1)), SOURCE.replace(max_steps=1), ft, progress=False,
              init_from=tmp_path / source)
        split = run_split(ft, "vqgan")
        assert split is not None and unseen_rows(data, [split]) == unseen
        train(vqgan_recipe(data, make_split(data, 1)), SOURCE.replace(max_steps=2), ft, progress=False, resume=True)
        assert run_split(ft, "vqgan") == split                              # a resume keeps what it inherited
    assert "fine-tuned from weights that had seen 3 sources" in describe(run_split(tmp_path / "ft-all", "vqgan"), "")
    # a source that records no split: what it saw is unknown, so nothing counts as held out
    state = load_checkpoint(tmp_path / "two" / "checkpoint.pt", "vqgan")
    state["metadata"].pop("split")
    save_checkpoint(tmp_path / "two" / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"})
    train(vqgan_recipe(data, make_split(data, 1)), SOURCE.replace(max_steps=1), tmp_path / "ft-old", progress=False,
          init_from=tmp_path / "two")
    split = run_split(tmp_path / "ft-old", "vqgan")
    assert split is not None and split.inherited is None and unseen_rows(data, [split]) == []
    assert "record no split: nothing counts as held out" in describe(split, "")


def test_a_decoder_only_finetune_keeps_every_houses_tokens(store, tmp_path):
    """trains=decoder: the encoder and codebook end bit for bit as they started, so the tokens a
    transformer was trained on still mean what they meant; the decoder does learn."""
    from archcomplete.errors import OptionError

    train(vqgan_recipe(store), SOURCE, tmp_path / "src", progress=False)
    shape = dataclasses.replace(SOURCE.vqgan.shape, restart_every=0)
    decoder_only = dataclasses.replace(SOURCE.vqgan, shape=shape, trains="decoder")
    train(vqgan_recipe(store), SOURCE.replace(max_steps=3, vqgan=decoder_only), tmp_path / "ft", progress=False,
          init_from=tmp_path / "src")
    src, ft = (load_checkpoint(tmp_path / n / "checkpoint.pt", "vqgan")["modules"]["vqgan"] for n in ("src", "ft"))
    kept = [k for k in src if k.startswith(("encoder.", "quantizer.codebook"))]
    assert kept and all(torch.equal(src[k], ft[k]) for k in kept)
    assert not torch.equal(src["decoder.net.0.weight"], ft["decoder.net.0.weight"])
    x = (torch.rand(2, 1, 64, 64, 64, generator=torch.Generator().manual_seed(1)) > 0.9).float()
    assert torch.equal(load_vqgan(tmp_path / "src").encode(x), load_vqgan(tmp_path / "ft").encode(x))
    with pytest.raises(OptionError, match="needs restart_every=0"):
        dataclasses.replace(SOURCE.vqgan, trains="decoder")       # restarts would move the codebook
    with pytest.raises(OptionError, match="trains must be all or decoder"):
        dataclasses.replace(decoder_only, trains="encoder")
    # a random encoder is nothing to keep: one line, and no run folder
    from typer.testing import CliRunner

    from archcomplete.cli import app

    res = CliRunner().invoke(app, ["train", "vqgan", "--data", store, "--out", str(tmp_path / "none"),
                                   "--trains", "decoder", "--max-steps", "1"])
    assert res.exit_code != 0 and "give --init-from" in res.output and not (tmp_path / "none").exists()
    res = CliRunner().invoke(app, ["train", "vqgan", "--data", store, "--out", str(tmp_path / "cli"),
                                   "--trains", "decoder", "--max-steps", "1", "--init-from", str(tmp_path / "src")])
    assert res.exit_code == 0, res.output
    cfg = load_checkpoint(tmp_path / "cli" / "checkpoint.pt", "vqgan")["config"]["vqgan"]
    assert cfg["trains"] == "decoder" and cfg["shape"]["restart_every"] == 0   # the tiny preset restarts: not here


def test_a_weights_only_export_predicts_as_its_run(store, tmp_path):
    train(vqgan_recipe(store), SOURCE, tmp_path / "run", progress=False)
    path = export_run(tmp_path / "run", tmp_path / "shipped" / "vqgan", {"model": "vqgan", "figures": {"iou": 0.5}})
    state = torch.load(path, weights_only=True)
    assert set(state["modules"]) == {"vqgan"} and "optimizers" not in state and "rng" not in state
    assert state["modules"]["vqgan"]["decoder.net.0.weight"].dtype == torch.bfloat16
    assert state["modules"]["vqgan"]["quantizer.codebook.weight"].dtype == torch.float32
    card = (tmp_path / "shipped" / "vqgan" / "card.json").read_text()
    assert '"iou": 0.5' in card and (tmp_path / "shipped" / "vqgan" / "card.md").read_text().startswith("# vqgan")
    full, shipped = load_vqgan(tmp_path / "run"), load_vqgan(tmp_path / "shipped" / "vqgan")
    x = (torch.rand(1, 1, 64, 64, 64, generator=torch.Generator().manual_seed(0)) > 0.95).float()
    ids = full.encode(x, precision="bf16")
    assert torch.equal(ids, shipped.encode(x, precision="bf16"))
    assert torch.equal(full.decode(ids, precision="bf16"), shipped.decode(ids, precision="bf16"))


def test_a_levels_chosen_sampler_and_decision_become_its_default(tmp_path):
    from archcomplete.train.checkpoint import save_checkpoint

    state = load_checkpoint(run_folder("pretrained:upsampler3", "upsampler1") / "checkpoint.pt", "upsampler")
    out = shipped_state(state, sampler=(5, 1.0, "iou"))
    assert {k: out["config"]["ddpm"][k] for k in ("sample_steps", "sample_eta", "sample_decision")} == \
        {"sample_steps": 5, "sample_eta": 1.0, "sample_decision": "iou"}
    save_checkpoint(tmp_path / "up3" / "checkpoint.pt", {k: v for k, v in out.items() if k != "format"})
    sampler = load_upsampler(tmp_path / "up3").default_sampler()
    assert (sampler.steps, sampler.eta, sampler.decision) == (5, 1.0, "iou")
    assert "sample_decision" not in shipped_state(state, sampler=(1, 0.0))["config"]["ddpm"]


def test_pretrained_names_resolve_or_are_refused_clearly(tmp_path):
    assert run_folder(tmp_path, "vqgan") == tmp_path
    with pytest.raises(InputError, match="no such shipped model"):
        run_folder("pretrained:nothing", "vqgan")
    with pytest.raises(InputError, match="pretrained:upsampler1"):
        load_upsampler("pretrained")
    assert upsampler_folders(f"{tmp_path}/a, {tmp_path}/b") == [tmp_path / "a", tmp_path / "b"]


def test_patch_on_the_command_line_wins_over_the_sources(store, tmp_path):
    """The shipped level 3 trains on 8^3 patches; a fine-tune at 16^3 (more context) keeps its
    weights, which fit any patch, and trains and samples at 16; without --patch the source's 8
    stays; a patch beyond the level's chunk is one line, and no run."""
    from typer.testing import CliRunner

    from archcomplete.cli import app

    base = ["train", "upsampler", "--level", "3", "--data", store, "--preset", "finetune", "--max-steps", "1",
            "--init-from", "pretrained"]
    for patch, name in ((["--patch", "16"], "p16"), ([], "p8")):
        res = CliRunner().invoke(app, [*base, *patch, "--out", str(tmp_path / name)])
        assert res.exit_code == 0, res.output
    shipped = load_checkpoint(run_folder("pretrained", "upsampler3") / "checkpoint.pt", "upsampler")["config"]["ddpm"]
    runs = {n: load_checkpoint(tmp_path / n / "checkpoint.pt", "upsampler") for n in ("p16", "p8")}
    assert shipped["patch"] == 8 and runs["p8"]["config"]["ddpm"]["patch"] == 8
    assert runs["p16"]["config"]["ddpm"]["patch"] == 16 and load_upsampler(tmp_path / "p16").patch == 16
    assert runs["p16"]["config"]["ddpm"]["shape"] == shipped["shape"]            # still the source's network
    assert runs["p16"]["init_from"]["path"].endswith("upsampler3/checkpoint.pt")
    res = CliRunner().invoke(app, [*base, "--patch", "40", "--out", str(tmp_path / "p40")])
    assert res.exit_code == 2 and not (tmp_path / "p40").exists()
    assert [ln for ln in res.stderr.splitlines() if ln.strip()] == ["error: patch must lie in 4..32 for level 3, got 40"]
    # the finetune preset with nothing to fine-tune would train random weights at its low rates
    res = CliRunner().invoke(app, [*base[:-2], "--out", str(tmp_path / "none")])
    assert res.exit_code == 2 and not (tmp_path / "none").exists()
    assert res.stderr.strip() == ("error: the finetune preset continues a trained run: give --init-from "
                                  "RUN|pretrained, or another --preset to train from nothing")


def test_a_resume_is_refused_only_for_another_network_or_diffusion(tmp_path):
    """What a resumed run may change is its schedule (a cooldown, more steps, how often codes
    restart, a level's sampler); what shapes its weights it may not, for every model, nor
    what a level's network predicts and on which patch."""
    from archcomplete.train.config import preset
    from archcomplete.train.init import check_resumable

    path = tmp_path / "run" / "checkpoint.pt"
    state = {"config": dataclasses.asdict(SOURCE)}
    schedule = dataclasses.replace(SOURCE.vqgan, lr=1.0, shape=dataclasses.replace(SOURCE.vqgan.shape, restart_every=0))
    check_resumable(SOURCE.replace(max_steps=99, cooldown_steps=5, vqgan=schedule), state, path)   # allowed
    wider = dataclasses.replace(SOURCE.vqgan, disc_channels=8)
    with pytest.raises(InputError, match=r"vqgan.disc_channels 4 in the run, 8 in this config"):
        check_resumable(SOURCE.replace(vqgan=wider), state, path)
    gpt = preset("transformer", "tiny")
    deeper = dataclasses.replace(gpt.gpt, shape=dataclasses.replace(gpt.gpt.shape, n_layer=gpt.gpt.shape.n_layer + 1))
    with pytest.raises(InputError, match=r"gpt.shape.n_layer \d+ in the run, \d+ in this config.*--config "):
        check_resumable(gpt.replace(gpt=deeper), {"config": dataclasses.asdict(gpt)}, path)
    # a level keeps what its network predicts, its noise schedule and its patch; its sampler may change
    level = upsampler_preset("cpu", 2)                      # x0 prediction, patch 8 of the 16-voxel chunk
    run = {"config": dataclasses.asdict(level)}
    check_resumable(level.replace(max_steps=7, ddpm=dataclasses.replace(level.ddpm, sample_steps=5, lr=0.0)), run, path)
    for change, said in (({"prediction": "eps"}, "ddpm.prediction x0 in the run, eps in this config"),
                         ({"schedule": "cosine"}, "ddpm.schedule linear in the run, cosine in this config"),
                         ({"timesteps": 500}, "ddpm.timesteps 1000 in the run, 500 in this config"),
                         ({"patch": 16}, "ddpm.patch 8 in the run, 16 in this config"),
                         ({"patch": None}, "ddpm.patch 8 in the run, 16 in this config")):   # None: the chunk
        with pytest.raises(InputError, match=r"^.*checkpoint.pt: holds a run of other diffusion settings \("
                                             + said + r"\); .*--config .*, or start a new run from its weights "
                                             r"with --init-from$"):
            check_resumable(level.replace(ddpm=dataclasses.replace(level.ddpm, **change)), run, path)
    whole = level.replace(ddpm=dataclasses.replace(level.ddpm, patch=None))   # the whole chunk, named or not
    check_resumable(whole.replace(ddpm=dataclasses.replace(level.ddpm, patch=16)), {"config": dataclasses.asdict(whole)},
                    path)
    del run["config"]["ddpm"]["prediction"]                 # a run from before x0 prediction existed: eps
    with pytest.raises(InputError, match="ddpm.prediction eps in the run, x0 in this config"):
        check_resumable(level, run, path)


def test_a_transformer_fine_tuned_on_another_vqgans_codes_is_warned(store2, tiny_stage1, tmp_path):
    """A transformer learns one VQGAN's codes. Fine-tuned on the tokens of a VQGAN with another
    encoder or codebook (one trained from scratch), it starts from weights that read them as
    other shapes: one warning line, and the run trains. The tokens of a VQGAN that trained its
    decoder only (the demo's) are its codes: no warning, though its checkpoint differs."""
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.train.checkpoint import save_checkpoint
    from archcomplete.train.init import other_codes

    vq, _ = tiny_stage1
    res = CliRunner().invoke(app, ["train", "transformer", "--data", str(store2), "--preset", "finetune",
                                   "--max-steps", "1", "--init-from", "pretrained", "--vqgan", str(vq),
                                   "--out", str(tmp_path / "other")])
    warned = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert res.exit_code == 0 and warned == [
        f"warning: the transformer pretrained learnt the codes of the VQGAN pretrained:vqgan, and {vq} encodes "
        "houses to other codes (another encoder or codebook): the weights this run starts from read its tokens as "
        "other shapes; start from a transformer of its codes, or from none"], res.output
    assert other_codes("pretrained", "pretrained") is None
    state = load_checkpoint(run_folder("pretrained", "vqgan") / "checkpoint.pt", "vqgan")
    weights = state["modules"]["vqgan"]
    for part in ("decoder", "encoder"):             # a decoder trained on, then an encoder
        changed = next(k for k in weights if k.startswith(f"{part}.") and weights[k].is_floating_point())
        weights[changed] = weights[changed] + 1.0
        save_checkpoint(tmp_path / part / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"})
        assert (other_codes("pretrained", tmp_path / part) is None) == (part == "decoder")
