"""Training: the beta schedule, augmentation, exact resume, data sources, and a run that learns the modes."""

import math

import numpy as np
import pytest
import torch

from reloc.config import AugmentConfig, ModelConfig, TrainConfig, updated
from reloc.data import open_eval_data, open_scene
from reloc.errors import CheckpointError, InputError
from reloc.evaluation.evaluate import evaluate
from reloc.training.streams import SequenceStream, augment
from reloc.training.train import train
from sequences.base import Frame
from tests.reloc.models.test_model import TINY, tiny_model

torch.set_num_threads(1)

COLORS = "synthetic:colors?repeats=2&image_size=16"  # 3 colours x 2 repeats: every image has 2 true modes
NO_AUG = AugmentConfig(random_crop=False, blur_prob=0.0)


def test_beta_schedule_paper_and_scaled():
    cfg = TrainConfig(iters=50_000)  # long run: the paper's schedule as written
    assert [cfg.beta_at(s) for s in (0, 999, 1000, 3000, 5000, 40_000)] == pytest.approx(
        [0, 0, 0, 0.15, 0.3, 0.3])
    short = TrainConfig(iters=2000)  # 2000 / 10000: warm-up from 200 to 1000
    assert [short.beta_at(s) for s in (199, 200, 600, 1000, 1999)] == pytest.approx([0, 0, 0.15, 0.3, 0.3])



def test_lr_schedules():
    assert TrainConfig(lr=1e-3).lr_at(0) == TrainConfig(lr=1e-3).lr_at(9999) == 1e-3  # the paper: constant
    cos = TrainConfig(iters=1000, lr=1e-3, lr_schedule="cosine", lr_min_ratio=0.1, lr_warmup_iters=10)
    assert cos.lr_at(0) == pytest.approx(1e-4, rel=1e-3)  # warm-up: 1/10 of the cosine value at step 0
    assert cos.lr_at(9) == pytest.approx(1e-3, rel=1e-3)
    assert cos.lr_at(500) == pytest.approx(0.55e-3)  # half-way: the mean of lr and min_ratio * lr
    assert cos.lr_at(1000) == pytest.approx(1e-4)
    lrs = [cos.lr_at(s) for s in range(10, 1001, 10)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))
    with pytest.raises(InputError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")


def test_augment_is_seeded_bounded_and_changes_images():
    x = torch.rand(4, 3, 16, 16)
    cfg = AugmentConfig(blur_prob=1.0)
    a = augment(x, cfg, torch.Generator().manual_seed(1))
    b = augment(x, cfg, torch.Generator().manual_seed(1))
    c = augment(x, cfg, torch.Generator().manual_seed(2))
    assert a.shape == x.shape and torch.equal(a, b) and not torch.equal(a, c)
    assert a.min() >= 0 and a.max() <= 1 and (a - x).abs().mean() > 0.01
    off = AugmentConfig(brightness=0, contrast=0, saturation=0, color_gain=0, blur_prob=0)
    assert torch.allclose(augment(x, off, torch.Generator()), x)
    flat = torch.full((2, 3, 16, 16), 0.5)  # blur alone keeps a flat image flat
    blur_only = updated(off, blur_prob=1.0)
    assert torch.allclose(augment(flat, blur_only, torch.Generator().manual_seed(0)), flat, atol=1e-6)



def _augment_step_by_step(x, cfg, generator):
    """The jitter written one operation at a time (the reference for the fused reloc.data.augment)."""
    b = x.shape[0]

    def uniform(half_width, *shape):
        return 1.0 + (2.0 * torch.rand(b, *shape, generator=generator) - 1.0) * half_width

    x = x * (uniform(cfg.brightness, 1, 1, 1) * uniform(cfg.color_gain, 3, 1, 1))
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * uniform(cfg.contrast, 1, 1, 1) + mean
    grey = (x * x.new_tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
    x = (x - grey) * uniform(cfg.saturation, 1, 1, 1) + grey
    c, h, w = x.shape[1:]
    radius = max(1, math.ceil(2 * cfg.blur_sigma_max))
    sigma = 0.1 + torch.rand(b, generator=generator) * (cfg.blur_sigma_max - 0.1)
    apply = torch.rand(b, generator=generator) < cfg.blur_prob
    offsets = torch.arange(-radius, radius + 1, dtype=x.dtype)
    k = torch.exp(-0.5 * (offsets / sigma[:, None]) ** 2)
    k = torch.where(apply[:, None], k / k.sum(1, keepdim=True), (offsets == 0).to(x.dtype)).repeat_interleave(c, 0)
    y = torch.nn.functional.pad(x.reshape(1, b * c, h, w), (radius,) * 4, mode="reflect")
    y = torch.nn.functional.conv2d(y, k.view(b * c, 1, 1, -1), groups=b * c)
    y = torch.nn.functional.conv2d(y, k.view(b * c, 1, -1, 1), groups=b * c)
    return y.view(b, c, h, w).clamp(0.0, 1.0)


@pytest.mark.parametrize("channels_last", [False, True])
def test_fused_augment_matches_step_by_step(channels_last):
    x = torch.rand(8, 3, 20, 24, generator=torch.Generator().manual_seed(3))
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    cfg = AugmentConfig(blur_prob=0.5)
    fused = augment(x, cfg, torch.Generator().manual_seed(1))
    reference = _augment_step_by_step(x, cfg, torch.Generator().manual_seed(1))
    assert torch.allclose(fused, reference, atol=1e-5)
    assert not torch.equal(fused[0], x[0])


def test_view_mix_draws_more_ambiguous_views():
    from reloc.training.streams import SceneStream
    scene = open_scene("synthetic:ceiling?image_size=32")

    def share(ambiguous, seed=0):
        stream = SceneStream(scene, TINY, 64, rng=np.random.default_rng([seed, 0]), ambiguous_fraction=ambiguous)
        b = stream.next_batch()
        T = np.tile(np.eye(4), (64, 1, 1))
        T[:, :3, :3], T[:, :3, 3] = b.R_B33.double().numpy(), b.t_B3.double().numpy()
        return np.mean([scene.landmark_fraction(x) == 0 for x in T]), b

    none0, _ = share(0.0)
    none1, b1 = share(0.6)
    assert none1 > none0 + 0.25 and none1 >= 0.6
    assert torch.equal(b1.images, share(0.6)[1].images)  # seeded like every other draw
    with pytest.raises(InputError, match="no landmarks"):
        SceneStream(open_scene("synthetic:colors"), TINY, 4, rng=np.random.default_rng(0), ambiguous_fraction=0.5)
    with pytest.raises(InputError, match="fraction in"):
        TrainConfig(ambiguous_fraction=1.0)


def tiny_train_cfg(**kw):
    base = dict(iters=6, batch_size=4, latent_samples=4, val_every=0, ckpt_every=3, log_every=1,
                beta_warmup_start=1, beta_warmup_iters=3, schedule_reference_iters=1, augment=AugmentConfig())
    return TrainConfig(**{**base, **kw})


def test_resume_continues_the_same_trajectory(tmp_path):
    whole = train([COLORS], tmp_path / "whole.pt", TINY, tiny_train_cfg(), device="cpu")
    train([COLORS], tmp_path / "split.pt", TINY, tiny_train_cfg(iters=3), device="cpu")
    resumed = train([COLORS], tmp_path / "split.pt", iters=6, resume=True, device="cpu")
    losses = [r["loss"] for r in whole.history["loss"]]
    assert len(losses) == 6 and len(set(losses)) == 6  # the trajectory moves ...
    assert [r["loss"] for r in resumed.history["loss"]] == losses  # ... and resuming retraces it exactly
    a, b = whole.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_training_follows_the_cosine_schedule(tmp_path):
    cfg = tiny_train_cfg(lr_schedule="cosine", lr_warmup_iters=2)
    run = train([COLORS], tmp_path / "run.pt", TINY, cfg, device="cpu")
    assert [r["lr"] for r in run.history["loss"]] == [cfg.lr_at(s) for s in range(6)]
    assert len({r["lr"] for r in run.history["loss"]}) == 6


def test_outputs_are_protected(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        train([COLORS], tmp_path / "none.pt", TINY, tiny_train_cfg(), resume=True, device="cpu")
    out = tmp_path / "x.pt"
    out.write_text("a user's file")
    with pytest.raises(InputError, match="already exists"):
        train([COLORS], out, TINY, tiny_train_cfg(), device="cpu")
    assert out.read_text() == "a user's file"


def test_trains_from_a_sequence_on_disk(tmp_path):
    from sequences.writers import write_sequence

    write_sequence(open_scene(COLORS).training_set(12, seed=3), tmp_path / "seq", "folder", progress=False)
    result = train([str(tmp_path / "seq")], tmp_path / "m.pt", TINY, tiny_train_cfg(iters=4), device="cpu")
    assert len(result.history["loss"]) == 4
    # positions of the 12 frames span the normalisation box: centre and scale from the training set
    xs = open_scene(COLORS).training_set(12, seed=3).poses_N44[:, 0, 3]
    assert result.model.normalization.center[0] == pytest.approx((xs.min() + xs.max()) / 2)


class EmptySequence:
    name, poses_N44 = "empty", np.zeros((0, 4, 4))

    def __len__(self):
        return 0


def test_empty_datasets_are_rejected():
    with pytest.raises(InputError, match="fewer than one batch"):
        SequenceStream([EmptySequence()], TINY, 4, seed=0)
    with pytest.raises(InputError, match="option n: expected an integer in 1..1000000, got 0"):
        open_eval_data(COLORS + "&n=0")
    with pytest.raises(InputError, match="no frames"):
        evaluate(tiny_model(), [], n=5)
    with pytest.raises(InputError, match="no training data"):
        train([], "unused.pt", TINY, tiny_train_cfg(), device="cpu")


def test_learns_every_mode_of_the_colors_scene(tmp_path):
    """MUST-SHOW: 800 steps (~11 s) put samples on every true mode of every view.

    Criterion (reloc.evaluation.metrics.mode_scores): each of an image's 2 true modes receives at least a quarter of
    its fair share (0.25 * n / 2) of samples within 0.3 m / 20 deg, on all 6 distinct views.
    """
    model_cfg = ModelConfig(backbone="resnet10", base_width=4, image_size=16, resize_size=16)
    cfg = TrainConfig(iters=800, lr=1e-3, latent_samples=32, val_every=0, ckpt_every=10_000, augment=NO_AUG)
    result = train([COLORS], tmp_path / "colors.pt", model_cfg, cfg, device="cpu")
    scene = open_scene(COLORS)
    frames = []
    for k in range(scene.n_views):
        T = scene.view_pose(k)[0]
        frames.append(Frame(scene.render(T), T, 0.0, scene.intrinsics, true_modes_N44=scene.modes(T)))
    assert all(len(f.true_modes_N44) == 2 for f in frames)
    res = evaluate(result.model, frames, n=500, gamma=0.1)
    assert res.mode_coverage == 1.0
    assert res.mode_precision > 0.7  # 0.85 over seeds 0-3; samples between modes are the rest
    assert res.recall["0.3m_20deg"] == 1.0
    kl = np.mean([r["kl"] for r in result.history["loss"][-10:]])
    assert kl > 0.5 * np.log(2)  # the latent carries the which-mode bit instead of collapsing
