"""Drawing pose samples from a trained posterior, fast.

:func:`sample` computes the image features once per image and decodes all ``n`` latents in one batched
pass. Inference runs under ``torch.inference_mode`` with channels_last tensors, on a copy of the backbone
whose BatchNorm layers are folded into the convolutions. With ``precision="bf16"`` that copy holds bf16
weights (markedly faster on CPUs with AVX-512 BF16 / AMX; a
copy beats autocast, which re-casts every weight on every call); the small decoder MLP stays fp32 so
translations keep their precision. ``"auto"`` picks bf16 only where the hardware does bf16 natively *and*
the checkpoint records that bf16 matched fp32 recall within 0.01 on its validation set (the trainer
measures this at the end of training and stores the decision).

``importance_factor`` K > 1 (a model with an importance critic; the default its checkpoint stores) draws K x n
prior samples and keeps n by sampling-importance-resampling with the critic's weights.
"""

from __future__ import annotations

import copy
import weakref

import numpy as np
import torch

from reloc.config import (
    PRECISIONS,
    ModelConfig,
)
from reloc.data import images_to_batch, to_float
from reloc.device import bf16_is_fast
from reloc.errors import CheckpointError, InputError
from reloc.inference.engines import OnnxFeatures, resolve_engine
from reloc.models.base import PosePosterior
from reloc.models.resnet import fold_batchnorm

_inference_copies: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def resolve_precision(precision: str, model: PosePosterior) -> str:
    """``fp32``/``bf16`` as given; ``auto`` -> bf16 if native here and validated for this checkpoint."""
    if precision not in PRECISIONS:
        raise InputError(f"--precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    if precision != "auto":
        return precision
    device = next(model.parameters()).device
    validated = getattr(model, "inference_precision", "fp32") == "bf16"
    return "bf16" if validated and bf16_is_fast(device) else "fp32"


def _tensor_slots(module: torch.nn.Module) -> list[tuple[dict, str]]:
    """(the dict holding it, its name) for every parameter and buffer of ``module`` and its submodules."""
    return [(d, name) for m in module.modules() for d in (m._parameters, m._buffers)
            for name, t in d.items() if t is not None]


def _weights_key(slots: list[tuple[dict, str]]) -> tuple:
    # Identity, version counter and storage of every tensor: changes when a weight is modified in place
    # (optimizer step, load_state_dict, BatchNorm statistics), replaced by another tensor, or moved (.to()).
    return tuple((id(t), t._version, t.data_ptr()) for t in (d[name] for d, name in slots))


def _inference_features(model: PosePosterior, dtype: torch.dtype) -> torch.nn.Module:
    """An inference copy of the feature extractor in ``dtype``, BatchNorm folded into the convolutions.

    Rebuilt whenever the model's weights or BatchNorm statistics have changed. The check reads each tensor
    through its place in the module tree, found once per model: walking the tree on every call (``parameters()``
    / ``buffers()``) cost several times as much as this key (one call per frame in ``reloc localize``).
    A whole submodule swapped for another after the first call is not seen (the slots are the old one's).
    """
    copies = _inference_copies.setdefault(model, {})
    if "slots" not in copies:
        copies["slots"] = _tensor_slots(model.features)
    key = _weights_key(copies["slots"])
    cached = copies.get(dtype)
    if cached is None or cached[0] != key:
        features = copy.deepcopy(model.features).eval()
        fold_batchnorm(features.resnet)
        features = features.to(dtype, memory_format=torch.channels_last)
        cached = copies[dtype] = (key, features)
    return cached[1]


def prepare_images(images, cfg: ModelConfig, device: torch.device) -> torch.Tensor:
    """uint8 RGB image(s) -> centre-cropped float batch (B, 3, S, S) on ``device``.

    A float tensor is taken as already prepared and must have shape (B, 3, image_size, image_size).
    """
    if isinstance(images, torch.Tensor):
        s = cfg.image_size
        if images.ndim != 4 or tuple(images.shape[1:]) != (3, s, s) or not images.is_floating_point():
            raise InputError(f"image tensor: expected float (B, 3, {s}, {s}) in [0, 1], got "
                             f"{images.dtype} {tuple(images.shape)}")
        return images.to(device)
    if isinstance(images, np.ndarray) and images.ndim == 3:
        images = images[None]  # one (H, W, 3) image
    return to_float(images_to_batch(list(images), cfg), device)


def importance_factor_for(model: PosePosterior | None, factor: int | None = None) -> int:
    """``factor`` checked, or the model's own default (its checkpoint's ``sample_config``) where it is None."""
    if factor is None:
        sample_cfg = getattr(model, "sample_config", None)
        return sample_cfg.importance_factor if sample_cfg is not None else 1
    check_importance(factor, model)
    return int(factor)


def check_importance(factor: int, model: PosePosterior | None = None) -> None:
    if int(factor) != factor or factor < 1:
        raise InputError(f"--importance-factor must be a whole number >= 1 (1: off), got {factor}")
    if factor > 1 and model is not None and getattr(model, "critic", None) is None:
        raise InputError("--importance-factor needs a checkpoint trained with an importance critic "
                         "(model.critic_depth > 0)")


def systematic_indices(weights_BK: torch.Tensor, n: int, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
    """n indices per row drawn by systematic resampling from the rows' (unnormalised) weights, (B, n).

    Batched in torch on the samples' device; filter/'s resamplers take one numpy weight vector at a time.
    """
    cdf = torch.cumsum(weights_BK, dim=1)
    cdf = cdf / cdf[:, -1:]
    u = (torch.rand(weights_BK.shape[0], 1, device=weights_BK.device, generator=generator)
         + torch.arange(n, device=weights_BK.device)) / n
    return torch.searchsorted(cdf, u.to(cdf.dtype)).clamp_(max=weights_BK.shape[1] - 1)


def importance_resample(model: PosePosterior, feats_BF: torch.Tensor, R_BK33: torch.Tensor, t_n_BK3: torch.Tensor,
                        n: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """n of the K proposals per image, drawn in proportion to exp(critic logit) (sampling-importance-resampling).

    See ``CVAEPosePosterior.critic_logits``: the weights exp(s) estimate p(y | x) / q(y | x) for proposals drawn
    from the CVAE's prior, so the resampled set approximates the true posterior as K / n grows.
    """
    logits = model.critic_logits(model.critic_context(feats_BF), R_BK33, t_n_BK3)
    weights = torch.softmax(logits.double(), dim=1)  # float64: the cumulative sum of K weights stays exact
    idx = systematic_indices(weights, n, generator)
    rows = torch.arange(idx.shape[0], device=idx.device)[:, None]
    return R_BK33[rows, idx], t_n_BK3[rows, idx]


@torch.inference_mode()
def sample_tensors(model: PosePosterior, x: torch.Tensor, n: int, *, precision: str = "fp32",
                   generator: torch.Generator | None = None, features: torch.Tensor | None = None,
                   importance_factor: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Prepared batch (B, 3, S, S) -> R_BN33, t_BN3 (world units) as float32 tensors on the model's device.

    ``features``: the batch's :func:`image_features`, when the caller has them already.

    ``importance_factor`` K > 1 (a checkpoint with an importance critic) draws K * n samples that way and keeps
    n of them by sampling-importance-resampling with the critic's weights (:func:`importance_resample`);
    1 keeps the n samples as drawn; None takes the model's default (its checkpoint's ``sample_config``). Kept
    samples may repeat. The critic learned its weights for latents drawn from the prior N(0, I), so the
    proposals must be drawn that way.
    """
    if n < 1:
        raise InputError(f"number of samples must be positive, got {n}")
    importance_factor = importance_factor_for(model, importance_factor)
    feats = image_features(model, x, precision=precision) if features is None else features
    R, t_n = model.sample_from_features(feats, n * int(importance_factor), generator)
    if importance_factor > 1:
        R, t_n = importance_resample(model, feats.float(), R, t_n, n, generator)
    t = model.denormalize_t(t_n)
    require_finite_poses(model, R, t)
    return R, t


def require_finite_poses(model: PosePosterior, R_BN33: torch.Tensor, t_BN3: torch.Tensor) -> None:
    """Refuse samples holding NaN or inf (weights that overflow): nothing downstream can score or store them."""
    bad_B = ~(torch.isfinite(R_BN33).flatten(1).all(1) & torch.isfinite(t_BN3).flatten(1).all(1))
    if bool(bad_B.any()):
        where = getattr(model, "checkpoint_path", None) or f"the {model.method} model"
        raise CheckpointError(f"{where}: the model gives non-finite poses (NaN or inf) for {int(bad_B.sum())} of "
                              f"{len(bad_B)} image(s); its weights overflow on this input (a diverged training?)")


def _onnx_features(model: PosePosterior) -> OnnxFeatures:
    """An ONNX Runtime engine of the fp32 inference copy, rebuilt (like it) when the weights change; the weights
    key is read once per call (a frame's hot path), the torch copy built only to export it."""
    copies = _inference_copies.setdefault(model, {})
    if "slots" not in copies:
        copies["slots"] = _tensor_slots(model.features)
    key = _weights_key(copies["slots"])
    cached = copies.get("onnxruntime")
    if cached is None or cached[0] != key:
        features = _inference_features(model, torch.float32)
        cached = copies["onnxruntime"] = (key, OnnxFeatures(features, model.config.image_size))
    return cached[1]


@torch.inference_mode()
def image_features(model: PosePosterior, x: torch.Tensor, *, precision: str = "fp32",
                   engine: str | None = None) -> torch.Tensor:
    """Prepared batch (B, 3, S, S) -> float32 image features (B, F), through the fast inference copy.

    ``engine``: ``torch``, ``onnxruntime`` or ``auto`` (None: the process default, see ``engines``); ONNX Runtime
    runs only the fp32 CPU path."""
    if model.training:  # eval() walks every module: only when needed; the heads have no train-mode layers
        model.eval()
    if resolve_precision(precision, model) == "bf16":
        x = x.contiguous(memory_format=torch.channels_last)
        return _inference_features(model, torch.bfloat16)(x.to(torch.bfloat16)).float()
    if resolve_engine(engine, x.device, torch.float32) == "onnxruntime":
        return _onnx_features(model)(x)
    return _inference_features(model, torch.float32)(x.contiguous(memory_format=torch.channels_last))


def sample(model: PosePosterior, images, n: int = 1000, *, precision: str = "fp32",
           generator: torch.Generator | None = None, importance_factor: int | None = None):
    """n posterior samples of T_world_cam for each image.

    ``images``: one uint8 (H, W, 3) RGB image, a list or (B, H, W, 3) array of them, or a prepared float
    tensor (B, 3, S, S). Returns rotations (B, n, 3, 3) and translations (B, n, 3) in world units: float64
    numpy arrays for numpy input, float32 tensors on the model's device for tensor input.
    ``importance_factor``: see :func:`sample_tensors`.
    """
    device = next(model.parameters()).device
    x = prepare_images(images, model.config, device)
    R, t = sample_tensors(model, x, n, precision=precision, generator=generator,
                          importance_factor=importance_factor)
    if isinstance(images, torch.Tensor):
        return R, t
    return R.cpu().double().numpy(), t.cpu().double().numpy()


def save_samples(path, R_N33: np.ndarray, t_N3: np.ndarray, *, T_gt_44: np.ndarray | None = None,
                 true_modes_N44: np.ndarray | None = None) -> None:
    """Write samples (and the ground truth and true modes when known) to an .npz file, atomically."""
    from reloc_io import atomic_output

    arrays = {"R_N33": R_N33, "t_N3": t_N3}
    if T_gt_44 is not None:
        arrays["T_gt_44"] = T_gt_44
    if true_modes_N44 is not None:
        arrays["true_modes_N44"] = true_modes_N44
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
