"""Checkpoints: everything needed to rebuild a model (and to resume its training) from the file alone.

A checkpoint is a ``torch.save`` dict: ``format``, ``format_version``, ``method``, ``model_config``,
``train_config``, ``sample_config`` (how it samples by default), ``normalization`` (plain numbers),
``model_state``, and for resuming ``optimizer_state``,
``iteration``, ``rng`` (every generator's state), ``history`` (logged losses and validation recalls);
plus ``inference_precision`` (the bf16 decision, see reloc.inference.sampling), ``data`` (the training specs) and,
once ``reloc calibrate`` has run, ``confidence`` (how familiar an image is, reloc.inference.confidence) and,
calibrated on held-out frames, ``measurement_noise`` (how wrong its samples are, reloc.inference.measurement_noise).
It is written atomically, with the configuration also as YAML beside it (``CKPT.yaml``); a failed write
(no space, no permission) leaves the previous file as it was and raises OutputError naming the path.
Loading uses ``weights_only=True``: a checkpoint can hold tensors and plain data, never code. Weights holding
NaN or inf are refused both ways: never written, and never loaded.
"""

from __future__ import annotations

from pathlib import Path

import torch
import yaml

from reloc.config import ModelConfig, SampleConfig, TrainConfig
from reloc.errors import CheckpointError, RelocError
from reloc.models import METHODS, build_model
from reloc.models.base import PoseNormalization, PosePosterior
from reloc_io import OutputError, atomic_output, likely_write_failure

FORMAT = "cvae-reloc-checkpoint"
FORMAT_VERSION = 1


def yaml_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".yaml")


def first_nonfinite(state: dict[str, torch.Tensor]) -> str | None:
    """The name of the first floating-point tensor of ``state`` holding NaN or inf, or None."""
    for name, t in state.items():
        if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            return name
    return None


def save_checkpoint(path: str | Path, model: PosePosterior, train_cfg: TrainConfig,
                    sample_cfg: SampleConfig | None = None, *, iteration: int,
                    optimizer: torch.optim.Optimizer | None = None, rng: dict | None = None,
                    history: dict | None = None, data: list[str] | None = None,
                    inference_precision: str = "fp32", yaml_to: str | Path | None = None,
                    label: str | None = None, confidence: dict | None = None,
                    measurement_noise: dict | None = None) -> Path:
    """Write ``path`` (and ``path.yaml``, or ``yaml_to``, with the configuration) atomically; refuses
    non-finite weights. ``label``: how errors name the file (when ``path`` is a run's temporary name)."""
    path = Path(path)
    label = label or str(path)
    bad = first_nonfinite(model.state_dict())
    if bad is not None:
        raise CheckpointError(f"{label}: not written: weight {bad} holds NaN or inf")
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "method": model.method,
        "model_config": model.config.model_dump(),
        "train_config": train_cfg.model_dump(),
        "sample_config": (sample_cfg or SampleConfig()).model_dump(),
        "normalization": model.normalization.to_dict(),
        "inference_precision": inference_precision,
        "iteration": int(iteration),
        "data": list(data or []),
    }
    payload = dict(meta, model_state={k: v.detach().cpu() for k, v in model.state_dict().items()},
                   optimizer_state=optimizer.state_dict() if optimizer is not None else None,
                   rng=rng or {}, history=history or {}, confidence=confidence,
                   measurement_noise=measurement_noise)
    with atomic_output(path) as tmp:
        try:
            torch.save(payload, tmp)
        except RuntimeError as exc:  # torch's zip writer reports a failed write (e.g. a full disk) this way
            raise OutputError(f"{label}: cannot write: {likely_write_failure(tmp)}; the previous file, if any, "
                              "is left as it was") from exc
    with atomic_output(yaml_to or yaml_path(path)) as tmp:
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
    if isinstance(ckpt["model_state"], dict):
        bad = first_nonfinite(ckpt["model_state"])
        if bad is not None:
            raise CheckpointError(f"{path} [model_state.{bad}]: weights hold NaN or inf (the training that wrote "
                                  "them diverged); use an earlier checkpoint")
    return ckpt


# Training options removed after their experiments lost (docs/experiments/README.md), each with the value that
# meant "off" and the last commit that has it. A checkpoint that holds one at its "off" value loads as before; any
# other value is refused, naming that commit.
RETIRED_TRAIN_FIELDS = {"beta_end": (None, "9be9cc4"), "kl_free_nats_per_dim": (0.0, "9be9cc4"),
                        "prior_wta_weight": (0.0, "9be9cc4"), "fragment_fraction": (0.0, "9be9cc4"),
                        "prior_best_of": (0, "8901692")}
# Without effect on the result: prior_wta_samples while prior_wta_weight is off, prior_best_of_weight while
# prior_best_of is; prefetch gave the same batches.
RETIRED_ANY_VALUE = {"prior_wta_samples", "prefetch", "prior_best_of_weight"}


def without_retired(train_config, path: str | Path):
    if not isinstance(train_config, dict):
        return train_config  # model_validate says what is wrong with it
    kept = dict(train_config)
    for name, (off, commit) in RETIRED_TRAIN_FIELDS.items():
        if name in kept and kept.pop(name) != off:
            raise CheckpointError(f"{path} [train_config.{name}]: trained with the retired option {name} = "
                                  f"{train_config[name]!r}; load it with commit {commit} or earlier")
    for name in RETIRED_ANY_VALUE:
        kept.pop(name, None)
    return kept


def configs_from(ckpt: dict, path: str | Path) -> tuple[ModelConfig, TrainConfig, PoseNormalization]:
    try:
        model_cfg = ModelConfig.model_validate(ckpt["model_config"], where=f"{path} [model_config]")
        train_cfg = TrainConfig.model_validate(without_retired(ckpt["train_config"], path),
                                               where=f"{path} [train_config]")
    except RelocError as exc:
        raise CheckpointError(f"incompatible config: {exc}") from exc
    return model_cfg, train_cfg, PoseNormalization.from_dict(ckpt["normalization"], f"{path} [normalization]")


def sample_config_from(ckpt: dict, path: str | Path) -> SampleConfig:
    """The checkpoint's sampling defaults (plain sampling where it stores none)."""
    try:
        cfg = SampleConfig.model_validate(ckpt.get("sample_config") or {}, where=f"{path} [sample_config]")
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
    model.train_config = train_cfg  # how it was trained (benchmarks/fit_critic.py continues from it)
    model.checkpoint_path = Path(path)  # named in errors about what the model computes
    model.familiarity = None  # reloc.inference.confidence.Familiarity, where the checkpoint was calibrated
    if ckpt.get("confidence") is not None:
        from reloc.inference.confidence import Familiarity

        try:
            model.familiarity = Familiarity.from_dict(ckpt["confidence"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CheckpointError(f"{path} [confidence]: unreadable calibration ({exc})") from None
    model.measurement_noise = None  # reloc.inference.measurement_noise.MeasurementNoise, where calibrated
    if ckpt.get("measurement_noise") is not None:
        from reloc.inference.measurement_noise import MeasurementNoise

        try:
            model.measurement_noise = MeasurementNoise.from_dict(ckpt["measurement_noise"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path} [measurement_noise]: unreadable calibration ({exc})") from None
    return model


def load_checkpoint(path: str | Path, device: torch.device | str = "cpu") -> PosePosterior:
    """Rebuild the model stored in ``path`` from the file alone, in eval mode on ``device``."""
    return model_from(read_checkpoint(path), path).to(device).eval()


def write_with_confidence(src: str | Path, tmp: str | Path, familiarity, *, label: str,
                          measurement_noise=None) -> None:
    """Checkpoint ``src`` with its ``confidence`` calibration set to ``familiarity`` (and its
    ``measurement_noise`` to ``measurement_noise`` where given), written to ``tmp`` (a run's temporary output;
    everything else in the file is kept as it was)."""
    ckpt = read_checkpoint(src)
    ckpt["confidence"] = familiarity.to_dict()
    if measurement_noise is not None:
        ckpt["measurement_noise"] = measurement_noise.to_dict()
    try:
        torch.save(ckpt, tmp)
    except RuntimeError as exc:
        raise OutputError(f"{label}: cannot write: {likely_write_failure(Path(tmp))}") from exc


def export_inference(src: str | Path, dst: str | Path, *, outputs=None) -> Path:
    """A copy of checkpoint ``src`` with what inference needs only: configs, normalisation and weights (no
    optimiser state, generator states or history), in the same format (it loads like any checkpoint, and cannot
    be resumed). Retired training options are dropped on the way, as at every load.

    ``outputs``: a ``reloc_io.OutputSet`` holding ``--out`` and ``--out (config)`` (the CLI's): the two
    files appear together, or neither."""
    ckpt = read_checkpoint(src)
    model = model_from(ckpt, src)
    kwargs = dict(iteration=int(ckpt.get("iteration", 0)), data=model.data_specs,
                  inference_precision=model.inference_precision, confidence=ckpt.get("confidence"),
                  measurement_noise=ckpt.get("measurement_noise"))
    if outputs is None:
        return save_checkpoint(dst, model, model.train_config, model.sample_config, **kwargs)
    with outputs:
        save_checkpoint(outputs.tmp("--out"), model, model.train_config, model.sample_config,
                        yaml_to=outputs.tmp("--out (config)"), label=f"--out {dst}", **kwargs)
        outputs.commit()
    return Path(dst)
