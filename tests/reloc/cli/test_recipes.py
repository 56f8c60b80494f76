"""Recipes shipped with the package, the default recipe per device, and sampling defaults carried by checkpoints."""

import json

import pytest
import torch
import yaml

from reloc.cli import main
from reloc.config import default_recipe, load_recipe, recipe_names
from reloc.data import fit_recipe
from reloc.errors import CheckpointError, InputError
from reloc.models.checkpoint import load_checkpoint, read_checkpoint
from tests.sequences._helpers import KITCHEN, require

# The cpu recipe, shrunk to a few seconds: every field the test does not name keeps the recipe's value.
TINY_CPU = {"model": {"base_width": 8, "image_size": 32, "resize_size": 32, "feature_dim": 16},
            "train": {"iters": 4, "batch_size": 4, "latent_samples": 4, "critic_iters": 3, "critic_pool": 8,
                      "critic_negatives": 4, "val_every": 0, "ckpt_every": 100, "schedule_reference_iters": 4}}
CEILING = "synthetic:ceiling?image_size=32"


def test_every_shipped_recipe_is_complete_and_listed_by_train_help(capsys):
    assert {"paper", "cpu", "demo"} <= set(recipe_names())
    for name in recipe_names():
        r = load_recipe(name)
        assert r.description and r.hardware and r.expected, name
        assert r.train.iters >= 1000, name  # a budget in iterations, not a smoke test
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    for name in recipe_names():
        assert f"  {name} " in out and load_recipe(name).description in out


def test_the_cpu_recipe_is_the_ceiling_recipe_with_its_sampling():
    cpu, paper, demo = load_recipe("cpu"), load_recipe("paper"), load_recipe("demo")
    assert (cpu.train.iters, cpu.train.critic_iters, cpu.sample.importance_factor) == (10_500, 16_000, 8)
    assert cpu.model.critic_depth == 3 and cpu.model.encoder_input == "pose+image"
    assert paper.model.image_size == 224 and paper.model.pooling == "avg" and paper.sample.importance_factor == 1
    assert (demo.model, demo.train, demo.sample) == (cpu.model, cpu.train, cpu.sample)


def test_fitting_the_cpu_recipe_turns_off_only_what_cannot_apply():
    cpu = load_recipe("cpu")
    same = fit_recipe("cpu", cpu.model, cpu.train, cpu.sample, ["synthetic:ceiling"], "cvae")
    assert same == (cpu.model, cpu.train, cpu.sample, [])
    kitchen = f"{require(KITCHEN)}?split=train"
    model, train, sample, notes = fit_recipe("cpu", cpu.model, cpu.train, cpu.sample, [kitchen], "cvae")
    assert train.ambiguous_fraction == 0 and model.critic_depth == 3 and sample == cpu.sample
    assert notes == [f"cpu's ambiguous_fraction 0.15 is for synthetic scenes with landmarks; 0 for {kitchen}"]
    model, train, sample, notes = fit_recipe("cpu", cpu.model, cpu.train, cpu.sample, [kitchen], "wta")
    assert (model.critic_depth, train.critic_iters, sample.importance_factor) == (0, 0, 1) and len(notes) == 2


def test_the_default_recipe_fits_the_device():
    assert default_recipe(torch.device("cpu"))[0] == "cpu"
    assert default_recipe(torch.device("cuda"))[0] == "paper"


def test_an_unknown_recipe_is_one_line(capsys):
    with pytest.raises(SystemExit):  # argparse refuses it with the list of recipes
        main(["train", "--data", CEILING, "--out", "x.pt", "--preset", "fast"])
    assert "invalid choice: 'fast'" in capsys.readouterr().err
    with pytest.raises(InputError, match="expected one of"):
        load_recipe("fast")


@pytest.fixture(scope="module")
def critic_ckpt(tmp_path_factory):
    d = tmp_path_factory.mktemp("recipe")
    (d / "tiny.yaml").write_text(yaml.safe_dump(TINY_CPU))
    assert main(["train", "--data", CEILING, "--preset", "cpu", "--config", str(d / "tiny.yaml"), "--out",
                 str(d / "m.pt"), "--device", "cpu", "--no-progress"]) == 0
    return d


def test_a_checkpoint_samples_as_its_recipe_says_unless_told_otherwise(critic_ckpt):
    d = critic_ckpt
    assert read_checkpoint(d / "m.pt")["sample_config"] == {"importance_factor": 8}
    assert load_checkpoint(d / "m.pt").sample_config.importance_factor == 8
    base = ["evaluate", "--checkpoint", str(d / "m.pt"), "--data", CEILING + "&n=3", "--n", "20", "--device", "cpu",
            "--no-progress"]
    assert main(base + ["--json", str(d / "a.json")]) == 0
    a = json.loads((d / "a.json").read_text())
    assert a["sampling"]["importance_factor"] == 8  # the recipe's, recorded as used
    assert a["gamma"] == 0.05  # the ceiling's protocol
    assert main(base + ["--json", str(d / "b.json"), "--importance-factor", "1", "--gamma", "0.1"]) == 0
    b = json.loads((d / "b.json").read_text())
    assert b["sampling"]["importance_factor"] == 1 and b["gamma"] == 0.1


def test_localize_records_the_sampling_it_used(critic_ckpt):
    d = critic_ckpt
    assert main(["localize", "--checkpoint", str(d / "m.pt"), "--sequence", CEILING + "&frames=4", "--json",
                 str(d / "l.json"), "--particles", "100", "--samples", "20", "--device", "cpu", "--no-progress"]) == 0
    cfg = json.loads((d / "l.config.json").read_text())
    assert cfg["localize"]["importance_factor"] == 8
    assert cfg["provenance"]["checkpoint_sha256"] and cfg["provenance"]["cpu"]


def test_export_keeps_what_inference_needs_and_samples_the_same(critic_ckpt, tmp_path):
    d = critic_ckpt
    out = tmp_path / "small.pt"
    assert main(["export", "--checkpoint", str(d / "m.pt"), "--out", str(out)]) == 0
    full, small = read_checkpoint(d / "m.pt"), read_checkpoint(out)
    assert small["optimizer_state"] is None and small["rng"] == {} and small["history"] == {}
    assert small["sample_config"] == full["sample_config"] and small["model_config"] == full["model_config"]
    assert out.stat().st_size < (d / "m.pt").stat().st_size
    a, b = load_checkpoint(d / "m.pt"), load_checkpoint(out)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k]), k
    assert main(["export", "--checkpoint", str(d / "m.pt"), "--out", str(out)]) == 2  # exists: refused
    assert main(["export", "--checkpoint", str(out), "--out", str(out), "--overwrite"]) == 2  # its own input


def test_a_checkpoint_with_a_retired_option_loads_only_where_it_was_off(critic_ckpt, tmp_path):
    ckpt = torch.load(critic_ckpt / "m.pt", weights_only=True)
    ckpt["train_config"].update(beta_end=None, kl_free_nats_per_dim=0.0, prior_wta_weight=0.0, prior_wta_samples=64,
                                fragment_fraction=0.0, prefetch=False, prior_best_of=0, prior_best_of_weight=1.0)
    torch.save(ckpt, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt").train_config == load_checkpoint(critic_ckpt / "m.pt").train_config
    ckpt["train_config"]["prior_wta_weight"] = 0.5
    torch.save(ckpt, tmp_path / "on.pt")
    with pytest.raises(CheckpointError, match=r"train_config.prior_wta_weight.*retired option.*9be9cc4"):
        load_checkpoint(tmp_path / "on.pt")
    ckpt["train_config"].update(prior_wta_weight=0.0, prior_best_of=64)
    torch.save(ckpt, tmp_path / "best_of.pt")
    with pytest.raises(CheckpointError, match=r"train_config.prior_best_of.*retired option.*8901692"):
        load_checkpoint(tmp_path / "best_of.pt")
