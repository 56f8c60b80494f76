"""Checkpoints: everything needed to rebuild a model (and to resume its training) from the file alone.

A checkpoint is a ``torch.save`` dict: ``format``, ``format_version``, ``method``, ``model_config``,
``train_config``, ``sample_config`` (how it samples by default), ``normalization`` (plain numbers),
``model_state``, and for resuming ``optimizer_state``,
``iteration``, ``rng`` (every generator's state), ``history`` (logged losses and validation recalls);
plus ``inference_precision`` (the bf16 decision, see reloc.sampling) and ``data`` (the training specs).
It is written atomically, with the configuration also as YAML beside it (``CKPT.yaml``).
Loading uses ``weights_only=True``: a checkpoint can hold tensors and plain data, never code.
"""

from __future__ import annotations

from pathlib import Path

import torch
import yaml

from sequences.atomic import atomic_output

from .config import ModelConfig, SampleConfig, TrainConfig, from_dict, to_dict
from .errors import CheckpointError, RelocError
from .model import METHODS, PoseNormalization, PosePosterior, build_model

FORMAT = "cvae-reloc-checkpoint"
FORMAT_VERSION = 1


def yaml_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".yaml")


def save_checkpoint(path: str | Path, model: PosePosterior, train_cfg: TrainConfig,
                    sample_cfg: SampleConfig | None = None, *, iteration: int,
                    optimizer: torch.optim.Optimizer | None = None, rng: dict | None = None,
                    history: dict | None = None, data: list[str] | None = None,
                    inference_precision: str = "fp32") -> Path:
    """Write ``path`` (and ``path.yaml`` with the configuration) atomically."""
    path = Path(path)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "method": model.method,
        "model_config": to_dict(model.config),
        "train_config": to_dict(train_cfg),
        "sample_config": to_dict(sample_cfg or SampleConfig()),
        "normalization": model.normalization.to_dict(),
        "inference_precision": inference_precision,
        "iteration": int(iteration),
        "data": list(data or []),
    }
    payload = dict(meta, model_state={k: v.detach().cpu() for k, v in model.state_dict().items()},
                   optimizer_state=optimizer.state_dict() if optimizer is not None else None,
                   rng=rng or {}, history=history or {})
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)
    with atomic_output(yaml_path(path)) as tmp:
        tmp.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


def read_checkpoint(path: str | Path) -> dict:
    """Load and check a checkpoint file; CheckpointError says what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises zip, pickle and unpickler errors of many kinds for a bad file
        raise CheckpointError(f"{path}: not a torch checkpoint ({type(exc).__name__})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a cvae-reloc checkpoint (no format field {FORMAT!r})")
    version = ckpt.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path} [format_version]: checkpoint has version {version!r}, this code reads "
                              f"version {FORMAT_VERSION}; retrain or use a matching release")
    missing = [k for k in ("method", "model_config", "train_config", "normalization", "model_state")
               if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks field(s) {', '.join(missing)}")
    if ckpt["method"] not in METHODS:
        raise CheckpointError(f"{path} [method]: unknown method {ckpt['method']!r}; this code knows "
                              f"{', '.join(sorted(METHODS))}")
    return ckpt


def configs_from(ckpt: dict, path: str | Path) -> tuple[ModelConfig, TrainConfig, PoseNormalization]:
    try:
        model_cfg = from_dict(ModelConfig, ckpt["model_config"], f"{path} [model_config]")
        model_cfg.validate(f"{path} [model_config]")
        train_cfg = from_dict(TrainConfig, ckpt["train_config"], f"{path} [train_config]")
    except RelocError as exc:
        raise CheckpointError(f"incompatible config: {exc}") from exc
    return model_cfg, train_cfg, PoseNormalization.from_dict(ckpt["normalization"], f"{path} [normalization]")


def sample_config_from(ckpt: dict, path: str | Path) -> SampleConfig:
    """The checkpoint's sampling defaults (plain sampling where it stores none)."""
    try:
        cfg = from_dict(SampleConfig, ckpt.get("sample_config") or {}, f"{path} [sample_config]")
        cfg.validate(f"{path} [sample_config]")
    except RelocError as exc:
        raise CheckpointError(f"incompatible config: {exc}") from exc
    return cfg


def model_from(ckpt: dict, path: str | Path) -> PosePosterior:
    model_cfg, train_cfg, normalization = configs_from(ckpt, path)
    model = build_model(ckpt["method"], model_cfg, normalization)
    try:
        model.load_state_dict(ckpt["model_state"], strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if len(str(exc).splitlines()) > 1 else str(exc)
        raise CheckpointError(f"{path} [model_state]: weights do not fit the stored model config ({first})") \
            from exc
    model.inference_precision = ckpt.get("inference_precision", "fp32")
    model.data_specs = list(ckpt.get("data", []))  # what it was trained on (e.g. a synthetic scene's spec)
    model.sample_config = sample_config_from(ckpt, path)
    model.train_config = train_cfg  # its d_pose weights score poses in its own likelihood (reloc.sampling)
    return model


def load_checkpoint(path: str | Path, device: torch.device | str = "cpu") -> PosePosterior:
    """Rebuild the model stored in ``path`` from the file alone, in eval mode on ``device``."""
    return model_from(read_checkpoint(path), path).to(device).eval()
