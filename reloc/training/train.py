"""Training the pose posterior: the loop, validation, checkpoints, exact resume, distributed data parallel.

Loss (CVAE, Zangeneh et al. Eq. 1): beta * KL(q(z|y) || N(0, I)) + mean over M reparameterised z ~ q(z|y)
of lambda_r ||R_hat - R||_F + lambda_t ||t_hat - t||_2 (translations in the normalised scene frame); beta
follows ``TrainConfig.beta_at``. AdamW. Augmentation on training batches only.

Steps: ``Trainer.run()`` reads as the run: ``resume`` (optimiser, iteration, history, every generator), then
``cvae_step`` for ``iters`` iterations (with ``validate`` on schedule), then ``critic_step`` for ``critic_iters``,
``checkpoint`` on schedule, and ``finish`` (precision choice, final checkpoint).

Randomness: one base seed; every source has its own generator derived from (seed, rank, source), all made in one
registry (reloc.training.rng): poses or frame order, crops, photometric jitter, latents, the critic's draws,
synthesised views; model initialisation is seeded there too, without touching the global RNG. The checkpoint's
``rng`` holds the registry's states (per rank) and a resumed run restores every generator by name, refusing a
checkpoint that lacks one it makes; so ``resume=True`` continues exactly the trajectory an uninterrupted run would
have taken. Checkpoints written before the registry are mapped. A resumed run must name the same data and method
as the checkpoint, and the checkpoint must hold its optimiser and generator states.

Divergence: the loss is checked before every optimiser step (both stages) and the weights before every
checkpoint; the first non-finite value stops training with TrainingDivergedError, leaving the last good
checkpoint as it was.

Distributed: run the same command under ``torchrun --nproc_per_node=K``; the process group is created
from the environment (gloo on CPU, nccl on CUDA), the model is wrapped in DistributedDataParallel, each
rank draws its own data (DistributedSampler for sequences, per-rank seeds for scenes), and only rank 0
validates, writes checkpoints and shows progress. ``batch_size`` is per process.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import yaml
from tqdm import tqdm

from reloc.config import ModelConfig, SampleConfig, TrainConfig, updated
from reloc.data import is_synthetic, open_eval_data, open_scene, to_float
from reloc.device import bf16_is_fast, resolve_device
from reloc.errors import CheckpointError, InputError, TrainingDivergedError
from reloc.evaluation.evaluate import evaluate
from reloc.evaluation.metrics import THRESHOLDS, threshold_key
from reloc.models import build_model
from reloc.models.base import PosePosterior
from reloc.models.checkpoint import (
    configs_from,
    first_nonfinite,
    model_from,
    read_checkpoint,
    sample_config_from,
    save_checkpoint,
    yaml_path,
)
from reloc.models.resnet import load_torchvision_weights
from reloc.outputs import provenance
from reloc.training.rng import RngRegistry
from reloc.training.rng import derived_seed as derived_seed  # where benchmarks and tests import it from
from reloc.training.streams import SequenceStream, augment, make_stream
from reloc_io import check_output

BF16_RECALL_TOLERANCE = 0.01


@dataclass
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False  # we created the process group, so we destroy it

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def distributed_context(device: torch.device) -> DistContext:
    """Join the process group torchrun describes in the environment (or one the caller already made)."""
    if dist.is_available() and dist.is_initialized():
        return DistContext(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", 0)))
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistContext(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", 0)), True)


@dataclass
class TrainResult:
    model: PosePosterior
    checkpoint: Path
    history: dict = field(default_factory=dict)
    inference_precision: str = "fp32"
    is_main: bool = True  # rank 0 (the process that wrote the checkpoint)


def _validation_frames(data: list[str], val: str | None, train_cfg: TrainConfig):
    """Materialised held-out frames (rendered or decoded once), or None when there is nothing to hold out."""
    if val is not None:
        seq = open_eval_data(val)
    elif len(data) == 1 and is_synthetic(data[0]):
        seq = open_scene(data[0]).training_set(train_cfg.val_size, seed=10_000 + train_cfg.seed)
    else:
        return None
    picks = np.linspace(0, len(seq) - 1, min(len(seq), train_cfg.val_size)).round().astype(int)  # spread out
    return [seq[int(i)] for i in np.unique(picks)]


def train(data: list[str], out: str | Path, model_cfg: ModelConfig | None = None,
          train_cfg: TrainConfig | None = None, sample_cfg: SampleConfig | None = None, *,
          method: str | None = None, iters: int | None = None,
          val: str | None = None, device: str | torch.device = "auto", resume: bool = False,
          overwrite: bool = False, backbone_weights: str | Path | None = None,
          progress: bool = False) -> TrainResult:
    """Train on ``data`` (data specs, see reloc.data) and write the checkpoint ``out``.

    ``method``: the pose posterior to build (None: "cvae", or the checkpoint's when resuming).
    With ``resume=True`` the model, optimiser, iteration, generator states and configs come from ``out``;
    ``iters`` (if given) replaces the stored iteration count; ``data`` and ``method`` must be the stored ones.
    Otherwise ``out`` must not exist unless ``overwrite``. ``out`` is checked writable before any work.
    """
    out = Path(out)
    device = resolve_device(device)
    ctx = distributed_context(device)
    if device.type == "cuda" and ctx.world_size > 1:
        device = torch.device("cuda", ctx.local_rank)
        torch.cuda.set_device(device)
    try:
        return Trainer(data, out, model_cfg, train_cfg, sample_cfg, method=method, iters=iters, val=val,
                       device=device, resume=resume, overwrite=overwrite, backbone_weights=backbone_weights,
                       progress=progress, ctx=ctx).run()
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: what is on disk is the last complete checkpoint
        exc.kept = _kept_on_disk(out)
        raise
    finally:
        if ctx.owns_group:
            dist.destroy_process_group()


def _kept_on_disk(out: Path) -> str:
    """What an interrupted training leaves: the last complete checkpoint (a checkpoint being written when the
    signal came is a temporary file, removed), or nothing."""
    try:
        iteration = yaml.safe_load(yaml_path(out).read_text())["iteration"]
    except (OSError, ValueError, TypeError, KeyError, yaml.YAMLError):
        return f"no checkpoint written to {out}"
    return f"kept {out} from iteration {iteration} (--resume continues it)"


class Trainer:
    """One training run, as its steps: ``run()`` resumes the stored run if asked, then takes every step of both
    stages (``cvae_step``, then ``critic_step``), validating and checkpointing on schedule, and ends with the
    precision choice and the final checkpoint.

    Construction does all the checking and building: the output path, the configurations (from the checkpoint
    when resuming), the generators (all made in ``self.rngs``, before any is saved or restored), the stream, the
    model (the stored one when resuming: its architecture decides which generators the run makes), the optimiser.
    A subclass may make more generators in ``self.rngs`` in its ``__init__`` and draw from them in a step.
    """

    def __init__(self, data: list[str], out: Path, model_cfg: ModelConfig | None = None,
                 train_cfg: TrainConfig | None = None, sample_cfg: SampleConfig | None = None, *,
                 method: str | None = None, iters: int | None = None, val: str | None = None,
                 device: torch.device, resume: bool = False, overwrite: bool = False,
                 backbone_weights: str | Path | None = None, progress: bool = False, ctx: DistContext | None = None):
        check_outputs([out, yaml_path(out)], data, {"--val": val, "--backbone-weights": backbone_weights})
        if not resume and out.exists() and not overwrite:
            raise InputError(f"{out}: already exists; pass --resume to continue it or choose another --out")
        self.stored = None  # the checkpoint this run continues
        if resume:
            self.stored = read_checkpoint(out)
            check_resumable(self.stored, out, data, method)
            model_cfg, train_cfg, _ = configs_from(self.stored, out)
            sample_cfg = sample_config_from(self.stored, out)
            method = self.stored["method"]
        self.data, self.out, self.val, self.device, self.progress = data, out, val, device, progress
        self.ctx = ctx or DistContext()
        self.existed = out.exists()
        self.model_cfg, self.cfg, self.sample_cfg = _checked_configs(model_cfg, train_cfg, sample_cfg, iters)
        self.total = self.cfg.iters + self.cfg.critic_iters

        self.rngs = RngRegistry(self.cfg.seed, self.ctx.rank)
        crop_gen = self.rngs.torch("crop") if self.cfg.augment.random_crop else None
        self.augment_gen = self.rngs.torch("augment", device=device)
        self.latent_gen = self.rngs.torch("latent", device=device)
        # One data seed for all ranks: the DistributedSampler shares its permutation, scenes mix in the rank.
        self.stream, self.normalization = make_stream(
            data, self.model_cfg, self.cfg.batch_size, self.rngs, world_size=self.ctx.world_size,
            crop_generator=crop_gen, ambiguous_fraction=self.cfg.ambiguous_fraction, synthesis=self.cfg.synthesis)
        self.model = self._model(method or "cvae", backbone_weights)
        # Only a model with an importance critic takes (and draws from) the critic's generator.
        self.has_critic = getattr(self.model, "critic", None) is not None
        if self.cfg.critic_iters and not self.has_critic:
            raise InputError("train config [critic_iters]: a critic stage needs model.critic_depth > 0")
        self.critic_gen = self.rngs.torch("critic", device=device) if self.has_critic else None
        # fused: one kernel over all parameters (half the time of the per-tensor loop for 15 M parameters on CPU)
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=self.cfg.lr,
                                           weight_decay=self.cfg.weight_decay, fused=device.type in ("cpu", "cuda"))
        self.start, self.history = 0, {"loss": [], "val": []}
        self.saved_at: int | None = None  # the iteration of the last good checkpoint in ``out``
        self.net: torch.nn.Module = self.model  # what the CVAE steps call: the DDP wrapper under torchrun
        self.pool: CriticPool | None = None
        self.val_frames = None
        self.bar: tqdm | None = None
        self.postfix: dict[str, str] = {}
        self.clock0 = 0.0

    def _model(self, method: str, backbone_weights: str | Path | None) -> PosePosterior:
        """The stored model when resuming, else a new one (seeded initialisation, then the backbone weights)."""
        if self.stored is not None:
            model = model_from(self.stored, self.out)
        else:
            with self.rngs.seeded_global("init", shared=True):
                model = build_model(method, self.model_cfg, self.normalization)
            if backbone_weights is not None:
                load_torchvision_weights(model.features.resnet, backbone_weights)
        model = model.to(self.device, memory_format=torch.channels_last).train()  # channels_last: faster oneDNN
        amp = self.cfg.backbone_precision == "bf16" or (self.cfg.backbone_precision == "auto"
                                                         and bf16_is_fast(self.device))
        model.features.autocast_dtype = torch.bfloat16 if amp else None
        return model

    # --- the run --------------------------------------------------------------------------------------------

    def run(self) -> TrainResult:
        if self.stored is not None:
            self.resume(self.stored)
        self.begin()
        for it in range(self.start, self.total):
            if it < self.cfg.iters:
                self.cvae_step(it)
                if self.val_frames and (it + 1) % self.cfg.val_every == 0:
                    self.validate(it + 1)
            else:
                self.critic_step(it)
            self.bar.update(1)
            if (it + 1) % self.cfg.ckpt_every == 0 and it + 1 < self.total:
                self.checkpoint(it + 1)
        self.bar.close()
        return self.finish()

    def resume(self, ckpt: dict) -> None:
        """Continue the stored run: the optimiser's state, the iteration, the history and every generator (the
        weights came with the model, built from the same checkpoint)."""
        self.optimizer.load_state_dict(ckpt["optimizer_state"])
        self.start, self.history = int(ckpt["iteration"]), ckpt["history"]
        self.saved_at = self.start
        rank = f"rank{self.ctx.rank}"
        self.rngs.load_state_dict(stored_generators(ckpt["rng"], self.out, rank, self.rngs.names),
                                  where=f"{self.out} [rng.{rank}]")

    def begin(self) -> None:
        """This process's row of the history, the DDP wrapper, the validation frames, the progress bar."""
        # Every process that trains this checkpoint adds a row: iterations, wall time, CPU, commit, command.
        self.history.setdefault("runs", []).append({"from_iteration": self.start, **provenance()})
        self.clock0 = time.perf_counter()
        if self.ctx.world_size > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
        if self.ctx.is_main and self.cfg.val_every:
            self.val_frames = _validation_frames(self.data, self.val, self.cfg)
        self.bar = tqdm(total=self.total, initial=self.start, desc="train", unit="it",
                        disable=not (self.progress and self.ctx.is_main), dynamic_ncols=True)

    def cvae_step(self, it: int) -> None:
        """Iteration ``it`` of the CVAE stage: the scheduled learning rate, an augmented batch, the loss (with the
        critic's term where the model has one), the divergence check, the optimiser step."""
        lr = self.cfg.lr_at(it)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        batch = self.stream.next_batch()
        x = augment(to_float(batch.images, self.device), self.cfg.augment, self.augment_gen)
        x = x.contiguous(memory_format=torch.channels_last)
        extra = {"critic_generator": self.critic_gen} if self.has_critic else {}
        loss, terms = self.net(x, batch.R_B33.to(self.device), batch.t_B3.to(self.device), step=it, cfg=self.cfg,
                               generator=self.latent_gen, **extra)
        self._require_finite(it, lr, loss, {"loss": loss, **terms})
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        done = it + 1
        if done % self.cfg.log_every == 0 or done == self.cfg.iters:
            row = {"lr": lr, "loss": float(loss.detach()), **{k: float(v) for k, v in terms.items()}}
            if "trans" in row:
                row["trans_m"] = row["trans"] * self.normalization.scale
            self._log(done, row)

    def critic_step(self, it: int) -> None:
        """Iteration ``it`` of the critic stage (module-level ``critic_step``), on the pool of views where
        ``critic_pool`` asks for one (made at the stage's first step, again identically when a run resumes in it)."""
        if self.pool is None and self.cfg.critic_pool:
            self.pool = CriticPool(self.model, self.data, self.model_cfg, self.cfg, self.device, self.ctx,
                                   rngs=self.rngs.transient())
        batch = self.pool.batch(self.cfg.batch_size, self.critic_gen) if self.pool else self.stream.next_batch()
        row = critic_step(self.model, batch, self.optimizer, self.cfg, it - self.cfg.iters, self.critic_gen,
                          self.device, self.ctx,
                          check=lambda lr, loss: self._require_finite(it, lr, loss, {"critic": loss}))
        done = it + 1
        if done % self.cfg.log_every == 0 or done == self.total:
            self._log(done, row)

    def validate(self, done: int) -> None:
        """Recall on the held-out frames (rank 0), logged in the history and on the progress bar."""
        result = evaluate(self.model, self.val_frames, n=self.cfg.val_samples, gamma=self.cfg.val_gamma,
                          seed=self.cfg.seed)
        self.model.train()
        self.history["val"].append({"iter": done, **result.to_dict()})
        loose = threshold_key(*THRESHOLDS[-1])
        self.postfix["val@" + loose] = f"{result.recall[loose]:.2f}"
        self.bar.set_postfix(self.postfix, refresh=False)

    def checkpoint(self, iteration: int, precision: str = "fp32") -> None:
        """Write ``out`` (rank 0; every rank takes part): weights checked finite, BatchNorm statistics shared,
        every rank's generator states."""
        bad = first_nonfinite(self.model.state_dict())
        if bad is not None:  # a step with finite loss but overflowing gradients
            raise TrainingDivergedError(f"training diverged: weight {bad} is non-finite at iteration {iteration} "
                                        f"(lr {self.optimizer.param_groups[0]['lr']:g}); {self._kept()}")
        if self.ctx.world_size > 1:
            # DDP broadcasts BatchNorm statistics from rank 0 before each forward; after the last step each
            # rank holds its own batch's update, so share rank 0's now (what the next forward would do).
            for buffer in self.model.buffers():
                dist.broadcast(buffer, src=0)
        states = self._generator_states()  # every rank takes part in the gather
        if self.ctx.is_main:
            save_checkpoint(self.out, self.model, self.cfg, self.sample_cfg, iteration=iteration,
                            optimizer=self.optimizer, rng=states, history=self.history, data=list(self.data),
                            inference_precision=precision)
        self.saved_at = iteration

    def finish(self) -> TrainResult:
        """The inference precision (from the validation frames), the final checkpoint, the model for inference."""
        precision = "fp32"
        if self.ctx.is_main and self.val_frames:
            precision, comparison = choose_precision(self.model, self.val_frames, self.cfg, self.device)
            self.history["precision"] = comparison
        self.history["runs"][-1].update(to_iteration=self.total, wall_seconds=time.perf_counter() - self.clock0)
        self.checkpoint(self.total, precision)
        model = self.model
        model.features.autocast_dtype = None
        model.eval()
        model.inference_precision = precision
        model.data_specs = list(self.data)
        model.sample_config = self.sample_cfg
        model.train_config = self.cfg  # as load_checkpoint sets it
        return TrainResult(model, self.out, self.history, precision, self.ctx.is_main)

    # --- helpers of the steps -------------------------------------------------------------------------------

    def _log(self, done: int, row: dict) -> None:
        self.history["loss"].append({"iter": done, **row})
        self.postfix.update({k: f"{row[k]:.3g}" for k in ("kl", "rot", "trans_m", "beta", "critic") if k in row})
        self.bar.set_postfix(self.postfix, refresh=False)

    def _generator_states(self) -> dict:
        local = self.rngs.state_dict()
        if self.ctx.world_size == 1:
            return {"rank0": local}
        gathered = [None] * self.ctx.world_size
        dist.all_gather_object(gathered, local)
        return {f"rank{r}": s for r, s in enumerate(gathered)}

    def _kept(self) -> str:
        if self.saved_at is not None:
            return f"kept {self.out} from iteration {self.saved_at} (--resume continues from it)"
        return (f"no checkpoint written ({self.out} left as it was)" if self.existed
                else f"no checkpoint written to {self.out}")

    def _require_finite(self, it: int, lr: float, loss: torch.Tensor, terms: dict[str, torch.Tensor]) -> None:
        """Stop before the optimiser step at the first non-finite loss (every rank agrees, so none waits)."""
        ok = torch.isfinite(loss.detach())
        if self.ctx.world_size > 1:
            flag = (~ok).to(torch.float32).reshape(1)
            dist.all_reduce(flag)
            ok = flag.item() == 0
        if bool(ok):
            return
        values = {k: float(v.detach()) if isinstance(v, torch.Tensor) else float(v) for k, v in terms.items()}
        bad = {k: v for k, v in values.items() if not math.isfinite(v)}
        what = ", ".join(f"{k} {v}" for k, v in bad.items()) or "on another process"
        raise TrainingDivergedError(f"training diverged at iteration {it + 1}: non-finite loss ({what}) at "
                                    f"lr {lr:g}; {self._kept()}")


def _checked_configs(model_cfg: ModelConfig | None, train_cfg: TrainConfig | None, sample_cfg: SampleConfig | None,
                     iters: int | None) -> tuple[ModelConfig, TrainConfig, SampleConfig]:
    model_cfg = model_cfg or ModelConfig()
    train_cfg = train_cfg or TrainConfig()
    sample_cfg = sample_cfg or SampleConfig()
    if iters is not None:
        train_cfg = updated(train_cfg, iters=iters)
    if sample_cfg.importance_factor != 1 and not model_cfg.critic_depth:
        raise InputError("sample config [importance_factor]: importance resampling needs model.critic_depth > 0")
    return model_cfg, train_cfg, sample_cfg


# The checkpoints' generator states before the registry: per rank {"stream": the stream's state, and the torch
# generators below}. That trainer saved all four whether or not the run drew from them (crop without random_crop,
# critic without a critic); one this run does not make was never drawn from, so it is left out.
LEGACY_TORCH_GENERATORS = ("crop", "augment", "latent", "critic")


def stored_generators(stored, path: Path, rank: str, names: tuple[str, ...]) -> dict:
    """The generator states of ``rank`` (e.g. "rank0") in a checkpoint's ``rng`` entry, as RngRegistry states:
    as stored, or mapped from the layout written before the registry (``names``: the generators this run makes)."""
    if not isinstance(stored, dict):
        raise CheckpointError(f"{path} [rng]: not a table of generator states per process "
                              f"({type(stored).__name__}); it cannot be resumed")
    state = stored.get(rank)
    if state is None:
        raise InputError(f"{path}: no generator state for rank {rank.removeprefix('rank')}; resume with the same "
                         f"number of processes as the run that wrote it")
    if isinstance(state, dict) and all(isinstance(v, dict) and "kind" in v for v in state.values()):
        return state
    try:
        stream = state["stream"]
        unknown = sorted(set(state) - {"stream", *LEGACY_TORCH_GENERATORS})
        if unknown:
            raise KeyError(unknown[0])
        if "rng" in stream:  # a scene's pose generator
            mapped = {"data": {"kind": "numpy", "state": stream["rng"]}}
        else:  # a sequence stream's place in its order, and its view synthesis generator if it had one
            mapped = {"data": {"kind": SequenceStream.__name__,
                               "state": {"epoch": int(stream["epoch"]), "position": int(stream["position"])}}}
            if "synthesis_rng" in stream:
                mapped["synthesis"] = {"kind": "numpy", "state": stream["synthesis_rng"]}
        mapped.update({name: {"kind": "torch", "state": state[name]} for name in LEGACY_TORCH_GENERATORS
                       if name in state and name in names})
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path} [rng]: generator states in a layout this code cannot map "
                              f"({type(exc).__name__}: {exc}); continue it with the code that wrote it, or train "
                              "anew") from None
    return mapped


@dataclass
class PooledBatch:
    """A batch of the critic pool: the views' features, already computed."""

    features: torch.Tensor
    R_B33: torch.Tensor
    t_B3: torch.Tensor


class CriticPool:
    """``train_cfg.critic_pool`` training views for the critic stage, rendered or decoded once, with the frozen
    CVAE's eval-mode features. Its own stream, source "critic_pool" of a transient registry (``rngs``, or one of
    ``train_cfg.seed`` and the rank): seeded per rank and never saved, so a run that resumes in the critic stage
    makes the same pool again. The images are not kept: features of 20 000 views take 41 MB at 512 floats each."""

    CHUNK = 256

    def __init__(self, model: PosePosterior, data: list[str], model_cfg: ModelConfig, train_cfg: TrainConfig,
                 device: torch.device, ctx: DistContext, *, rngs: RngRegistry | None = None):
        rngs = rngs if rngs is not None else RngRegistry(train_cfg.seed, ctx.rank, saved=False)
        stream, _ = make_stream(data, model_cfg, self.CHUNK, rngs, source="critic_pool", shared_seed=False,
                                world_size=ctx.world_size, ambiguous_fraction=train_cfg.ambiguous_fraction)
        feats, R, t = [], [], []
        model.eval()
        with torch.no_grad():
            for start in range(0, train_cfg.critic_pool, self.CHUNK):
                b = stream.next_batch()
                b_n = min(self.CHUNK, train_cfg.critic_pool - start)
                x = to_float(b.images[:b_n], device).contiguous(memory_format=torch.channels_last)
                feats.append(model.features(x).float())
                R.append(b.R_B33[:b_n].to(device))
                t.append(b.t_B3[:b_n].to(device))
        self.features, self.R_N33, self.t_N3 = torch.cat(feats), torch.cat(R), torch.cat(t)

    def __len__(self) -> int:
        return len(self.features)

    def batch(self, size: int, generator: torch.Generator) -> PooledBatch:
        idx = torch.randint(len(self), (size,), generator=generator, device=generator.device).to(self.features.device)
        return PooledBatch(self.features[idx], self.R_N33[idx], self.t_N3[idx])


def critic_step(model: PosePosterior, batch, optimizer: torch.optim.Optimizer, train_cfg: TrainConfig,
                stage_step: int, generator: torch.Generator, device: torch.device, ctx: DistContext,
                check=None) -> dict:
    """One step of the critic stage (``TrainConfig.critic_iters``): the critic's loss against the frozen CVAE.

    Features and negatives as at test time: eval mode (BatchNorm's running statistics), the images as rendered
    (no augmentation). Only the critic's parameters get gradients, so the shared optimiser (AdamW skips a
    parameter without one) moves nothing else. Under DDP the critic's gradients are averaged here by hand:
    this step bypasses the DDP wrapper, whose forward is the CVAE's loss. ``check(lr, loss)`` runs before the
    step (the trainer stops there at a non-finite loss).
    """
    model.eval()
    for group in optimizer.param_groups:
        group["lr"] = train_cfg.critic_lr_at(stage_step)
    if isinstance(batch, PooledBatch):
        feats = batch.features
    else:
        x = to_float(batch.images, device).contiguous(memory_format=torch.channels_last)
        with torch.no_grad():
            feats = model.features(x)
    loss = model.critic_loss(feats, batch.R_B33.to(device), model.normalize_t(batch.t_B3.to(device)),
                             train_cfg.critic_negatives, generator, train_cfg.critic_jitter_t,
                             train_cfg.critic_jitter_deg)
    if check is not None:
        check(optimizer.param_groups[0]["lr"], loss)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if ctx.world_size > 1:
        for p in model.parameters():
            if p.grad is not None:
                dist.all_reduce(p.grad)
                p.grad /= ctx.world_size
    optimizer.step()
    return {"lr": optimizer.param_groups[0]["lr"], "critic": float(loss.detach())}


def check_outputs(paths: list[Path], data: list[str], inputs: dict) -> None:
    """Refuse, before any work, a checkpoint path (or its YAML) that cannot be written or is an input."""
    for path in paths:
        check_output(path, flag="--out", overwrite=True, inputs=inputs)
        for spec in data:  # one check per spec: ``inputs`` maps each flag to one path
            if not is_synthetic(spec):
                check_output(path, flag="--out", overwrite=True, inputs={"--data": str(spec).partition("?")[0]})


def _spec_key(spec: str) -> str:
    """A data spec with its path made absolute (the same data named from another folder compares equal)."""
    if is_synthetic(spec):
        return spec
    path, sep, query = str(spec).partition("?")
    return str(Path(spec).resolve()) if Path(spec).exists() or not sep else str(Path(path).resolve()) + sep + query


def check_resumable(ckpt: dict, path: Path, data: list[str], method: str | None) -> None:
    """A resumed run continues the stored one: same data, same method, and the states to continue from."""
    stored = list(ckpt.get("data") or [])
    given = [str(d) for d in data]
    if stored and stored != given and [_spec_key(s) for s in stored] != [_spec_key(s) for s in given]:
        raise InputError(f"--data: {path} was trained on {stored}; got {given} (a resumed run keeps its data)")
    if method is not None and method != ckpt["method"]:
        raise InputError(f"--method: {path} was trained with {ckpt['method']!r}; got {method!r} "
                         "(a resumed run keeps its method; leave --method out)")
    missing = [k for k in ("optimizer_state", "rng") if not ckpt.get(k)]
    if missing:
        raise CheckpointError(f"{path}: holds no training state ({', '.join(missing)}), e.g. a copy from "
                              "`reloc export`; it cannot be resumed: resume the checkpoint it came from")


def choose_precision(model: PosePosterior, frames, train_cfg: TrainConfig, device: torch.device
                     ) -> tuple[str, dict]:
    """bf16 if native here and its validation recall is within 0.01 of fp32 at every threshold."""
    if not bf16_is_fast(device):
        return "fp32", {"bf16": "not native on this device"}
    kwargs = dict(n=train_cfg.val_samples, gamma=train_cfg.val_gamma, seed=train_cfg.seed)
    fp32 = evaluate(model, frames, precision="fp32", **kwargs).recall
    bf16 = evaluate(model, frames, precision="bf16", **kwargs).recall
    model.train()
    worst = max(abs(fp32[k] - bf16[k]) for k in fp32)
    decision = "bf16" if worst <= BF16_RECALL_TOLERANCE else "fp32"
    return decision, {"fp32": fp32, "bf16": bf16, "max_abs_diff": worst, "chosen": decision}
