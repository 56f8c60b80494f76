"""The generator registry: every generator of a training run is made there, saved and restored by name, so a
generator added to a step resumes exactly, and a checkpoint that lacks one the run makes is refused by name."""

import ast
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from reloc.cli import main
from reloc.errors import GeneratorStateError, MissingGeneratorError
from reloc.models.checkpoint import read_checkpoint
from reloc.training import train as train_module
from reloc.training.rng import SOURCES, RngRegistry, derived_seed
from reloc.training.train import train
from tests.reloc.models.test_model import TINY
from tests.reloc.training.test_train import COLORS, tiny_train_cfg

torch.set_num_threads(1)

TRAINING = Path(train_module.__file__).parent
PLAIN = train_module.Trainer


class Counter:
    """A random source of another kind: anything with state_dict() and load_state_dict()."""

    def __init__(self):
        self.n = 0

    def state_dict(self):
        return {"n": self.n}

    def load_state_dict(self, state):
        self.n = state["n"]


def make_all(rngs: RngRegistry):
    return (rngs.torch("latent"), rngs.numpy("synthesis"), rngs.python("coin"), rngs.source("data", Counter()))


def draw(gens) -> tuple:
    t, n, p, c = gens
    c.n += 1
    return torch.rand(3, generator=t).tolist(), n.random(3).tolist(), [p.random() for _ in range(3)], c.n


# ---- the registry ----------------------------------------------------------------------------------------
def test_every_kind_of_generator_is_restored_by_name(tmp_path):
    rngs = RngRegistry(7, rank=1)
    gens = make_all(rngs)
    draw(gens)
    path = tmp_path / "states.pt"
    torch.save(rngs.state_dict(), path)
    expected = [draw(gens), draw(gens)]
    again = RngRegistry(7, rank=1)
    regens = make_all(again)
    again.load_state_dict(torch.load(path, weights_only=True), where="test")  # what a checkpoint holds
    assert [draw(regens), draw(regens)] == expected
    assert rngs.names == ("latent", "synthesis", "coin", "data")


def test_seeds_depend_on_seed_rank_and_name():
    assert derived_seed(0, 0, "data") != derived_seed(0, 1, "data") != derived_seed(1, 1, "data")
    assert RngRegistry(0, rank=3).derive("data", shared=True) == RngRegistry(0).derive("data")
    new = RngRegistry(0).derive("weight_noise")  # a name outside SOURCES: its own seed, none of theirs
    assert new not in {derived_seed(0, 0, name) for name in SOURCES}
    a, b = RngRegistry(5).torch("latent"), RngRegistry(5).torch("latent")
    assert torch.equal(torch.rand(4, generator=a), torch.rand(4, generator=b))


def test_restoring_refuses_a_missing_an_unknown_or_a_different_generator():
    saved = RngRegistry(0)
    saved.torch("latent")
    states = saved.state_dict()
    more = RngRegistry(0)
    more.torch("latent")
    more.numpy("weight_noise")
    with pytest.raises(MissingGeneratorError, match=r"m\.pt \[rng\.rank0\]: no state for generator 'weight_noise'"
                       ) as info:
        more.load_state_dict(states, where="m.pt [rng.rank0]")
    assert info.value.name == "weight_noise"
    fewer = RngRegistry(0)
    with pytest.raises(GeneratorStateError, match="holds generator 'latent', which this run does not make") as info:
        fewer.load_state_dict(states, where="m.pt [rng.rank0]")
    assert info.value.name == "latent"
    other = RngRegistry(0)
    other.numpy("latent")
    with pytest.raises(GeneratorStateError, match="'latent' is stored as 'torch', this run makes it as 'numpy'"):
        other.load_state_dict(states, where="m.pt [rng.rank0]")


def test_a_generator_made_late_or_twice_is_refused():
    for seal in ("saved", "restored"):
        rngs = RngRegistry(0)
        rngs.torch("latent")
        states = rngs.state_dict()
        if seal == "restored":
            rngs = RngRegistry(0)
            rngs.torch("latent")
            rngs.load_state_dict(states, where="test")
        with pytest.raises(RuntimeError, match=f"'late' is made after the generators were {seal}"):
            rngs.numpy("late")
    rngs = RngRegistry(0)
    rngs.torch("latent")
    with pytest.raises(ValueError, match="'latent' is made twice"):
        rngs.numpy("latent")
    with pytest.raises(RuntimeError, match="never saved"):
        rngs.transient().state_dict()


def test_a_seeded_global_block_leaves_the_global_generator_alone():
    before = torch.random.get_rng_state()
    with RngRegistry(0).seeded_global("init"):
        a = torch.rand(3)
    with RngRegistry(0).seeded_global("init"):
        b = torch.rand(3)
    assert torch.equal(a, b) and torch.equal(torch.random.get_rng_state(), before)


def _makes_or_draws_unregistered(node: ast.AST) -> str | None:
    """What a call makes or draws outside the registry: a generator, a seed of global state, or a draw from it."""
    if not isinstance(node, ast.Call):
        return None
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
    owner = ast.unparse(f.value) if isinstance(f, ast.Attribute) else ""
    if name in {"Generator", "default_rng", "RandomState", "Random", "SeedSequence", "PCG64", "MT19937", "Philox",
                "manual_seed", "manual_seed_all", "seed", "fork_rng"}:
        return name
    if owner in {"np.random", "numpy.random", "random"}:
        return f"{owner}.{name}"
    draws = {"rand", "randn", "randint", "randperm", "rand_like", "randn_like", "normal", "bernoulli", "multinomial"}
    if owner == "torch" and name in draws and not any(k.arg == "generator" for k in node.keywords):
        return f"torch.{name} without a generator"
    return None


def test_in_training_only_the_registry_makes_generators():
    found = [f"{p.name}:{node.lineno}: {what}" for p in sorted(TRAINING.glob("*.py")) if p.name != "rng.py"
             for node in ast.walk(ast.parse(p.read_text())) if (what := _makes_or_draws_unregistered(node))]
    assert found == []
    own = [w for n in ast.walk(ast.parse((TRAINING / "rng.py").read_text())) if (w := _makes_or_draws_unregistered(n))]
    assert {"Generator", "default_rng", "Random", "manual_seed"} <= set(own)  # the scan sees generators being made


# ---- a training run with one generator more --------------------------------------------------------------
class WeightNoise(train_module.Trainer):
    """A trainer that draws from one generator more: a little noise on the weights after every CVAE step."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.noise = self.noise_generator()

    def noise_generator(self):
        return self.rngs.torch("weight_noise")

    def cvae_step(self, it):
        super().cvae_step(it)
        with torch.no_grad():
            for p in self.model.parameters():
                p.add_(torch.randn(p.shape, generator=self.noise, device=p.device), alpha=1e-3)


class UnregisteredNoise(WeightNoise):
    def noise_generator(self):
        return torch.Generator().manual_seed(1)  # made outside the registry: a resumed run starts it anew


def weights(result) -> dict:
    return {k: v.clone() for k, v in result.model.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def whole_and_resumed(tmp_path, name: str):
    """An uninterrupted run of 6 iterations, and one saved at 3 and resumed to 6 (by whichever Trainer is set)."""
    whole = train([COLORS], tmp_path / f"{name}_whole.pt", TINY, tiny_train_cfg(), device="cpu")
    train([COLORS], tmp_path / f"{name}_split.pt", TINY, tiny_train_cfg(iters=3), device="cpu")
    resumed = train([COLORS], tmp_path / f"{name}_split.pt", iters=6, resume=True, device="cpu")
    return whole, resumed


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """The weights of an uninterrupted plain run, and a plain checkpoint at iteration 3 of the same run."""
    d = tmp_path_factory.mktemp("plain")
    whole = train([COLORS], d / "whole.pt", TINY, tiny_train_cfg(), device="cpu")
    train([COLORS], d / "split.pt", TINY, tiny_train_cfg(iters=3), device="cpu")
    return weights(whole), d / "split.pt"


def test_a_generator_added_to_a_step_resumes_exactly(plain, tmp_path, monkeypatch):
    monkeypatch.setattr(train_module, "Trainer", WeightNoise)
    whole, resumed = whole_and_resumed(tmp_path, "noise")
    stored = read_checkpoint(tmp_path / "noise_split.pt")["rng"]["rank0"]
    assert stored["weight_noise"]["kind"] == "torch"
    assert same(weights(whole), weights(resumed))  # bit for bit
    assert [r["loss"] for r in resumed.history["loss"]] == [r["loss"] for r in whole.history["loss"]]
    assert not same(weights(whole), plain[0])  # the noise moved the weights


def test_a_generator_made_outside_the_registry_would_restart_on_resume(tmp_path, monkeypatch):
    monkeypatch.setattr(train_module, "Trainer", UnregisteredNoise)
    whole, resumed = whole_and_resumed(tmp_path, "outside")
    assert not same(weights(whole), weights(resumed))  # what the registry prevents


def run_cli(capsys, *argv) -> tuple[int, list[str]]:
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err.strip().splitlines()


def resume_cli(capsys, out):
    return run_cli(capsys, "train", "--data", COLORS, "--out", out, "--resume", "--iters", "6", "--device", "cpu",
                   "--no-progress")


def test_a_checkpoint_without_a_generator_the_run_makes_is_refused_by_name(plain, tmp_path, monkeypatch, capsys):
    out = tmp_path / "m.pt"
    out.write_bytes(plain[1].read_bytes())
    before = out.read_bytes()
    monkeypatch.setattr(train_module, "Trainer", WeightNoise)
    with pytest.raises(MissingGeneratorError) as info:
        train([COLORS], out, iters=6, resume=True, device="cpu")
    assert info.value.name == "weight_noise"
    rc, err = resume_cli(capsys, out)
    assert rc == 2 and len(err) == 1, err
    assert f"{out} [rng.rank0]: no state for generator 'weight_noise', which this run draws from" in err[0]
    assert out.read_bytes() == before
    # and the other way: a checkpoint holding a generator the run does not make
    noisy = tmp_path / "noisy.pt"
    train([COLORS], noisy, TINY, tiny_train_cfg(iters=3), device="cpu")
    monkeypatch.setattr(train_module, "Trainer", PLAIN)
    with pytest.raises(GeneratorStateError, match="holds generator 'weight_noise', which this run does not make"):
        train([COLORS], noisy, iters=6, resume=True, device="cpu")


# ---- checkpoints written before the registry -------------------------------------------------------------
def legacy_layout(rng: dict) -> dict:
    """The ``rng`` entry as the trainer wrote it before the registry: per rank the stream's state and the torch
    generators by name, the critic's among them whether or not the run drew from it."""
    old = {}
    for rank, states in rng.items():
        entry = {name: s["state"] for name, s in states.items() if s["kind"] == "torch"}
        entry.setdefault("critic", torch.Generator().get_state())
        data = states["data"]
        entry["stream"] = {"rng": data["state"]} if data["kind"] == "numpy" else dict(data["state"])
        old[rank] = entry
    return old


def test_a_checkpoint_from_before_the_registry_resumes_exactly(plain, tmp_path, capsys):
    whole, split = plain
    ckpt = torch.load(split, weights_only=True)
    out = tmp_path / "old.pt"
    torch.save({**ckpt, "rng": legacy_layout(ckpt["rng"])}, out)
    resumed = train([COLORS], out, iters=6, resume=True, device="cpu")
    assert same(whole, weights(resumed))
    assert set(read_checkpoint(out)["rng"]["rank0"]) == {"crop", "augment", "latent", "data"}  # now as registered
    # a layout that cannot be mapped: one line naming the file and the field
    unknown = legacy_layout(ckpt["rng"])
    unknown["rank0"]["mystery"] = torch.Generator().get_state()
    torch.save({**ckpt, "rng": unknown}, out)
    before = out.read_bytes()
    rc, err = resume_cli(capsys, out)
    assert rc == 2 and len(err) == 1, err
    assert f"{out} [rng]: generator states in a layout this code cannot map" in err[0] and "mystery" in err[0]
    assert out.read_bytes() == before


def test_training_leaves_the_global_generators_alone(tmp_path):
    before = torch.random.get_rng_state(), np.random.get_state(), random.getstate()
    train([COLORS], tmp_path / "m.pt", TINY, tiny_train_cfg(iters=2), device="cpu")
    after = torch.random.get_rng_state(), np.random.get_state(), random.getstate()
    assert torch.equal(before[0], after[0])
    assert before[1][0] == after[1][0] and np.array_equal(before[1][1], after[1][1]) and before[1][2:] == after[1][2:]
    assert before[2] == after[2]
