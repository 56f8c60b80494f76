"""The importance critic: its loss trains only itself, the CVAE trains exactly as without it, resampling."""

import pytest
import torch

from reloc.config import ModelConfig, TrainConfig
from reloc.data import open_eval_data
from reloc.errors import InputError
from reloc.evaluation.evaluate import evaluate
from reloc.inference.sampling import sample, systematic_indices
from reloc.models.checkpoint import load_checkpoint, read_checkpoint
from reloc.training import train as train_module
from reloc.training.train import train
from tests.reloc.models.test_model import TINY, random_rotations, tiny_model
from tests.reloc.training.test_train import COLORS, tiny_train_cfg

torch.set_num_threads(1)


def test_critic_loss_reaches_the_critic_only():
    model = tiny_model(critic_depth=2).train()
    images = torch.rand(3, 3, 16, 16)
    loss, terms = model(images, random_rotations(3), torch.randn(3, 3), step=10,
                        cfg=TrainConfig(latent_samples=5, critic_negatives=7),
                        generator=torch.Generator().manual_seed(0), critic_generator=torch.Generator().manual_seed(1))
    assert set(terms) == {"kl", "rot", "trans", "beta", "critic"}
    assert 0 < float(terms["critic"]) < 10
    model.zero_grad()
    model.critic_loss(model.features(images).detach(), random_rotations(3), torch.randn(3, 3), 7).backward()
    for name, p in model.named_parameters():
        assert (p.grad is not None and p.grad.abs().sum() > 0) == name.startswith("critic"), name


def test_the_cvae_trains_exactly_as_without_a_critic(tmp_path):
    cfg = tiny_train_cfg(iters=4)
    plain = train([COLORS], tmp_path / "plain.pt", TINY, cfg, device="cpu")
    with_critic = train([COLORS], tmp_path / "critic.pt", ModelConfig(**{**TINY.__dict__, "critic_depth": 2}),
                        cfg, device="cpu")
    a, b = plain.model.state_dict(), with_critic.model.state_dict()
    assert set(b) - set(a) and all(k.startswith("critic") for k in set(b) - set(a))
    assert all(torch.equal(a[k], b[k]) for k in a)  # same initial weights, batches, latents, updates
    assert [r["rot"] for r in plain.history["loss"]] == [r["rot"] for r in with_critic.history["loss"]]
    assert all("critic" in r for r in with_critic.history["loss"])
    # the critic travels in the checkpoint, and resuming continues it
    again = train([COLORS], tmp_path / "critic.pt", iters=5, resume=True, device="cpu")
    assert again.model.config.critic_depth == 2
    assert load_checkpoint(tmp_path / "critic.pt").critic is not None
    frames = list(open_eval_data(COLORS + "&n=3"))
    res = evaluate(again.model, frames, n=20, gamma=0.1, importance_factor=4)
    assert res.n_images == 3 and 0 <= res.mode_precision <= 1


def test_systematic_indices_follow_the_weights():
    w = torch.tensor([[0.0, 1.0, 0.0, 3.0], [1.0, 1.0, 1.0, 1.0]], dtype=torch.float64)
    idx = systematic_indices(w, 8, torch.Generator().manual_seed(0))
    assert idx.shape == (2, 8)
    assert torch.bincount(idx[0], minlength=4).tolist() == [0, 2, 0, 6]
    assert torch.bincount(idx[1], minlength=4).tolist() == [2, 2, 2, 2]


def test_importance_resampling_keeps_the_samples_the_critic_favours():
    model = tiny_model(critic_depth=1).eval()
    with torch.no_grad():  # a critic that scores a pose by its normalised x translation alone, sharply
        first = model.critic[0][0]
        first.weight.zero_()
        first.bias.zero_()
        first.weight[0, 0] = 1.0  # input column 0: t_n x
        model.critic[1].weight.zero_()
        model.critic[1].weight[0, 0] = 50.0
    image = torch.rand(1, 3, 16, 16)
    g = torch.Generator().manual_seed(0)
    _, t_plain = sample(model, image, 400, generator=g)
    _, t_sir = sample(model, image, 400, generator=torch.Generator().manual_seed(0), importance_factor=8)
    assert t_sir.shape == t_plain.shape
    assert t_sir[0, :, 0].mean() > t_plain[0, :, 0].quantile(0.9)  # the kept samples sit in the favoured tail


def test_importance_factor_is_checked():
    with pytest.raises(InputError, match="importance critic"):
        sample(tiny_model().eval(), torch.rand(1, 3, 16, 16), 5, importance_factor=2)
    with pytest.raises(InputError, match="whole number"):
        sample(tiny_model(critic_depth=1).eval(), torch.rand(1, 3, 16, 16), 5, importance_factor=0)
    with pytest.raises(InputError, match="critic_depth"):
        ModelConfig(critic_depth=-1)
    with pytest.raises(InputError, match="critic_negatives"):
        TrainConfig(critic_negatives=0)
    for field, bad in (("critic_iters", -1), ("critic_lr", 0.0), ("critic_pool", -1)):
        with pytest.raises(InputError, match=rf"\[{field}\]"):
            TrainConfig(**{field: bad})


def test_the_critic_stage_decays_its_own_learning_rate():
    cfg = TrainConfig(lr=0.5, critic_lr=2e-3, critic_iters=100, lr_min_ratio=0.1)
    assert cfg.critic_lr_at(0) == pytest.approx(2e-3)
    assert cfg.critic_lr_at(50) == pytest.approx(2e-3 * 0.55)
    assert cfg.critic_lr_at(100) == pytest.approx(2e-4)


def test_the_critic_stage_trains_the_critic_alone(tmp_path):
    model_cfg = ModelConfig(**{**TINY.__dict__, "critic_depth": 2})
    plain = train([COLORS], tmp_path / "plain.pt", TINY, tiny_train_cfg(iters=4), device="cpu")
    cfg = TrainConfig(**{**tiny_train_cfg(iters=4).__dict__, "critic_weight": 0.0, "critic_iters": 4,
                         "critic_negatives": 5, "ckpt_every": 2})
    staged = train([COLORS], tmp_path / "staged.pt", model_cfg, cfg, device="cpu")
    a, b = plain.model.state_dict(), staged.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # the CVAE: as trained without a critic, untouched by the stage
    rows = staged.history["loss"]
    assert [r["iter"] for r in rows if "critic" in r] == [5, 6, 7, 8]  # critic_weight 0: no critic in stage 1
    assert read_checkpoint(tmp_path / "staged.pt")["iteration"] == 8
    no_stage = TrainConfig(**{**cfg.__dict__, "critic_iters": 0})
    untrained = train([COLORS], tmp_path / "untrained.pt", model_cfg, no_stage, device="cpu").model.state_dict()
    assert not all(torch.equal(untrained[k], b[k]) for k in b if k.startswith("critic"))  # the stage moved it
    with pytest.raises(InputError, match="critic_iters"):
        train([COLORS], tmp_path / "bad.pt", TINY, cfg, device="cpu")


@pytest.mark.parametrize("pool", [0, 10])
def test_an_interrupted_critic_stage_resumes_exactly(tmp_path, monkeypatch, pool):
    model_cfg = ModelConfig(**{**TINY.__dict__, "critic_depth": 2})
    cfg = TrainConfig(**{**tiny_train_cfg(iters=3).__dict__, "critic_iters": 4, "critic_negatives": 5,
                         "ckpt_every": 2, "critic_pool": pool})
    whole = train([COLORS], tmp_path / "whole.pt", model_cfg, cfg, device="cpu")
    steps, real_step = [], train_module.critic_step

    def stop_after_three(*args, **kwargs):  # the checkpoint at iteration 6 (3 + 3) is on disk, then it stops
        if len(steps) == 3:
            raise KeyboardInterrupt
        steps.append(1)
        return real_step(*args, **kwargs)

    monkeypatch.setattr(train_module, "critic_step", stop_after_three)
    with pytest.raises(KeyboardInterrupt):
        train([COLORS], tmp_path / "split.pt", model_cfg, cfg, device="cpu")
    monkeypatch.setattr(train_module, "critic_step", real_step)
    assert read_checkpoint(tmp_path / "split.pt")["iteration"] == 6
    resumed = train([COLORS], tmp_path / "split.pt", resume=True, device="cpu")
    a, b = whole.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [r["critic"] for r in whole.history["loss"][-2:]] == [r["critic"] for r in resumed.history["loss"][-2:]]
