"""Training the pose posterior: the loop, validation, checkpoints, exact resume, distributed data parallel.

Loss (CVAE, Zangeneh et al. Eq. 1): beta * KL(q(z|y) || N(0, I)) + mean over M reparameterised z ~ q(z|y)
of lambda_r ||R_hat - R||_F + lambda_t ||t_hat - t||_2 (translations in the normalised scene frame); beta
follows ``TrainConfig.beta_at``. AdamW. Augmentation on training batches only.

Randomness: one base seed; every source has its own generator derived from (seed, rank, source): poses or
frame order, crops, photometric jitter, latents, synthesised views; model initialisation is seeded inside
``fork_rng`` so the global RNG is never touched. All generator states go into the checkpoint, so ``resume=True``
continues exactly the trajectory an uninterrupted run would have taken. A resumed run must name the same data and
method as the checkpoint, and the checkpoint must hold its optimiser and generator states.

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
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import yaml
from tqdm import tqdm

from reloc.config import ModelConfig, SampleConfig, TrainConfig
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
from reloc.training.streams import augment, make_stream
from reloc_io import check_output

BF16_RECALL_TOLERANCE = 0.01
SOURCES = {"data": 0, "crop": 1, "augment": 2, "latent": 3, "init": 4, "critic": 5, "critic_pool": 6,
           "synthesis": 7}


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


def derived_seed(seed: int, rank: int, source: str) -> int:
    return int(np.random.SeedSequence([seed, rank, SOURCES[source]]).generate_state(1)[0])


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
        return _train(data, out, model_cfg, train_cfg, sample_cfg, method, iters, val, device, resume, overwrite,
                      backbone_weights, progress, ctx)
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


def _train(data, out, model_cfg, train_cfg, sample_cfg, method, iters, val, device, resume, overwrite, backbone_weights,
           progress, ctx: DistContext) -> TrainResult:
    ckpt = None
    check_outputs([out, yaml_path(out)], data, {"--val": val, "--backbone-weights": backbone_weights})
    if not resume and out.exists() and not overwrite:
        raise InputError(f"{out}: already exists; pass --resume to continue it or choose another --out")
    if resume:
        ckpt = read_checkpoint(out)
        check_resumable(ckpt, out, data, method)
        model_cfg, train_cfg, _ = configs_from(ckpt, out)
        sample_cfg = sample_config_from(ckpt, out)
        method = ckpt["method"]
    method = method or "cvae"
    existed = out.exists()
    model_cfg = model_cfg or ModelConfig()
    train_cfg = train_cfg or TrainConfig()
    sample_cfg = sample_cfg or SampleConfig()
    if iters is not None:
        train_cfg = replace(train_cfg, iters=iters)
    model_cfg.validate()
    train_cfg.validate()
    sample_cfg.validate()
    if sample_cfg.importance_factor != 1 and not model_cfg.critic_depth:
        raise InputError("sample config [importance_factor]: importance resampling needs model.critic_depth > 0")
    seed = train_cfg.seed

    gens = {name: torch.Generator(device=device if name in ("augment", "latent", "critic") else "cpu")
            .manual_seed(derived_seed(seed, ctx.rank, name)) for name in ("crop", "augment", "latent", "critic")}
    crop_gen = gens["crop"] if train_cfg.augment.random_crop else None
    # One data seed for all ranks: the DistributedSampler shares its permutation, scenes mix in the rank.
    stream, normalization = make_stream(data, model_cfg, train_cfg.batch_size, seed=derived_seed(seed, 0, "data"),
                                        rank=ctx.rank, world_size=ctx.world_size, crop_generator=crop_gen,
                                        ambiguous_fraction=train_cfg.ambiguous_fraction,
                                        synthesis=train_cfg.synthesis,
                                        synthesis_seed=derived_seed(seed, ctx.rank, "synthesis"))

    if ckpt is not None:
        model = model_from(ckpt, out)
    else:
        with torch.random.fork_rng(devices=[]):  # seeded initialisation without touching the global RNG
            torch.manual_seed(derived_seed(seed, 0, "init"))
            model = build_model(method, model_cfg, normalization)
        if backbone_weights is not None:
            load_torchvision_weights(model.features.resnet, backbone_weights)
    model = model.to(device, memory_format=torch.channels_last).train()  # channels_last: faster oneDNN convs
    amp = train_cfg.backbone_precision == "bf16" or (train_cfg.backbone_precision == "auto" and bf16_is_fast(device))
    model.features.autocast_dtype = torch.bfloat16 if amp else None
    # fused: one kernel over all parameters (half the time of the per-tensor loop for 15 M parameters on CPU)
    optimizer = torch.optim.AdamW(model.parameters(), lr=train_cfg.lr, weight_decay=train_cfg.weight_decay,
                                  fused=device.type in ("cpu", "cuda"))
    start, history = 0, {"loss": [], "val": []}
    if ckpt is not None:
        optimizer.load_state_dict(ckpt["optimizer_state"])
        start, history = int(ckpt["iteration"]), ckpt["history"]
        rng = ckpt["rng"].get(f"rank{ctx.rank}")
        if rng is None:
            raise InputError(f"{out}: no generator state for rank {ctx.rank}; resume with the same number of "
                             f"processes as the run that wrote it")
        try:
            stream.load_state_dict(rng["stream"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{out} [rng]: its generator state does not fit the data {data} "
                                  f"({type(exc).__name__}: {exc})") from None
        for name, g in gens.items():
            if name in rng:  # checkpoints written before the critic existed hold no "critic" state
                g.set_state(rng[name])
    # Every process that trains this checkpoint adds a row: iterations, wall time, CPU, commit, command.
    history.setdefault("runs", []).append({"from_iteration": start, **provenance()})
    clock0 = time.perf_counter()
    net = model
    if ctx.world_size > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)

    val_frames = _validation_frames(data, val, train_cfg) if ctx.is_main and train_cfg.val_every else None
    loose = threshold_key(*THRESHOLDS[-1])

    def rng_states() -> dict:
        local = {"stream": stream.state_dict(), **{name: g.get_state() for name, g in gens.items()}}
        if ctx.world_size == 1:
            return {"rank0": local}
        gathered = [None] * ctx.world_size
        dist.all_gather_object(gathered, local)
        return {f"rank{r}": s for r, s in enumerate(gathered)}

    saved = {"iteration": start if ckpt is not None else None}  # the last good checkpoint in ``out``

    def kept() -> str:
        if saved["iteration"] is not None:
            return f"kept {out} from iteration {saved['iteration']} (--resume continues from it)"
        return f"no checkpoint written ({out} left as it was)" if existed else f"no checkpoint written to {out}"

    def checkpoint(iteration: int, precision: str = "fp32") -> None:
        bad = first_nonfinite(model.state_dict())
        if bad is not None:  # a step with finite loss but overflowing gradients
            raise TrainingDivergedError(f"training diverged: weight {bad} is non-finite at iteration {iteration} "
                                        f"(lr {optimizer.param_groups[0]['lr']:g}); {kept()}")
        if ctx.world_size > 1:
            # DDP broadcasts BatchNorm statistics from rank 0 before each forward; after the last step each
            # rank holds its own batch's update, so share rank 0's now (what the next forward would do).
            for buffer in model.buffers():
                dist.broadcast(buffer, src=0)
        states = rng_states()  # every rank takes part in the gather
        if ctx.is_main:
            save_checkpoint(out, model, train_cfg, sample_cfg, iteration=iteration, optimizer=optimizer, rng=states,
                            history=history, data=list(data), inference_precision=precision)
        saved["iteration"] = iteration

    def require_finite(it: int, lr: float, loss: torch.Tensor, terms: dict[str, torch.Tensor]) -> None:
        """Stop before the optimiser step at the first non-finite loss (every rank agrees, so none waits)."""
        ok = torch.isfinite(loss.detach())
        if ctx.world_size > 1:
            flag = (~ok).to(torch.float32).reshape(1)
            dist.all_reduce(flag)
            ok = flag.item() == 0
        if bool(ok):
            return
        values = {k: float(v.detach()) if isinstance(v, torch.Tensor) else float(v) for k, v in terms.items()}
        bad = {k: v for k, v in values.items() if not math.isfinite(v)}
        what = ", ".join(f"{k} {v}" for k, v in bad.items()) or "on another process"
        raise TrainingDivergedError(f"training diverged at iteration {it + 1}: non-finite loss ({what}) at "
                                    f"lr {lr:g}; {kept()}")

    # Only a model with an importance critic takes (and draws from) the critic's generator.
    has_critic = getattr(model, "critic", None) is not None
    extra = {"critic_generator": gens["critic"]} if has_critic else {}
    if train_cfg.critic_iters and not has_critic:
        raise InputError("train config [critic_iters]: a critic stage needs model.critic_depth > 0")
    total = train_cfg.iters + train_cfg.critic_iters
    bar = tqdm(total=total, initial=start, desc="train", unit="it",
               disable=not (progress and ctx.is_main), dynamic_ncols=True)
    postfix: dict[str, str] = {}
    pool = None
    for it in range(start, total):
        if it >= train_cfg.iters:  # the critic stage
            if pool is None and train_cfg.critic_pool:  # made again, identically, when a run resumes here
                pool = CriticPool(model, data, model_cfg, train_cfg, device, ctx)
            batch = pool.batch(train_cfg.batch_size, gens["critic"]) if pool else stream.next_batch()
            row = critic_step(model, batch, optimizer, train_cfg, it - train_cfg.iters, gens["critic"], device, ctx,
                              check=lambda lr, loss, it=it: require_finite(it, lr, loss, {"critic": loss}))
            done = it + 1
            if done % train_cfg.log_every == 0 or done == total:
                history["loss"].append({"iter": done, **row})
                postfix["critic"] = f"{row['critic']:.3g}"
                bar.set_postfix(postfix, refresh=False)
            bar.update(1)
            if done % train_cfg.ckpt_every == 0 and done < total:
                checkpoint(done)
            continue
        lr = train_cfg.lr_at(it)
        for group in optimizer.param_groups:
            group["lr"] = lr
        batch = stream.next_batch()
        x = augment(to_float(batch.images, device), train_cfg.augment, gens["augment"])
        x = x.contiguous(memory_format=torch.channels_last)
        loss, terms = net(x, batch.R_B33.to(device), batch.t_B3.to(device), step=it, cfg=train_cfg,
                          generator=gens["latent"], **extra)
        require_finite(it, lr, loss, {"loss": loss, **terms})
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        done = it + 1
        if done % train_cfg.log_every == 0 or done == train_cfg.iters:
            row = {"iter": done, "lr": lr, "loss": float(loss.detach()),
                   **{k: float(v) for k, v in terms.items()}}
            if "trans" in row:
                row["trans_m"] = row["trans"] * normalization.scale
            history["loss"].append(row)
            postfix.update({k: f"{row[k]:.3g}" for k in ("kl", "rot", "trans_m", "beta", "critic") if k in row})
            bar.set_postfix(postfix, refresh=False)
        if val_frames and done % train_cfg.val_every == 0:
            result = evaluate(model, val_frames, n=train_cfg.val_samples, gamma=train_cfg.val_gamma, seed=seed)
            model.train()
            history["val"].append({"iter": done, **result.to_dict()})
            postfix["val@" + loose] = f"{result.recall[loose]:.2f}"
            bar.set_postfix(postfix, refresh=False)
        bar.update(1)
        if done % train_cfg.ckpt_every == 0 and done < total:
            checkpoint(done)
    bar.close()

    precision = "fp32"
    if ctx.is_main and val_frames:
        precision, comparison = choose_precision(model, val_frames, train_cfg, device)
        history["precision"] = comparison
    history["runs"][-1].update(to_iteration=total, wall_seconds=time.perf_counter() - clock0)
    checkpoint(total, precision)
    model.features.autocast_dtype = None
    model.eval()
    model.inference_precision = precision
    model.data_specs = list(data)
    model.sample_config = sample_cfg
    model.train_config = train_cfg  # as load_checkpoint sets it
    return TrainResult(model, out, history, precision, ctx.is_main)


@dataclass
class PooledBatch:
    """A batch of the critic pool: the views' features, already computed."""

    features: torch.Tensor
    R_B33: torch.Tensor
    t_B3: torch.Tensor


class CriticPool:
    """``train_cfg.critic_pool`` training views for the critic stage, rendered or decoded once, with the frozen
    CVAE's eval-mode features. Its own stream and seed (``SOURCES["critic_pool"]``, per rank), so a run that
    resumes in the critic stage makes the same pool again. The images are not kept: features of 20 000 views take
    41 MB at 512 floats each."""

    CHUNK = 256

    def __init__(self, model: PosePosterior, data: list[str], model_cfg: ModelConfig, train_cfg: TrainConfig,
                 device: torch.device, ctx: DistContext):
        stream, _ = make_stream(data, model_cfg, self.CHUNK, seed=derived_seed(train_cfg.seed, ctx.rank, "critic_pool"),
                                rank=ctx.rank, world_size=ctx.world_size,
                                ambiguous_fraction=train_cfg.ambiguous_fraction)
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
