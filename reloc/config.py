"""Typed configuration of the model, of training and of sampling; the recipes shipped with the package.

Defaults in code are the paper's values (Zangeneh et al., IROS 2024, Sec. IV). A recipe (``reloc/recipes/NAME.yaml``,
``--preset NAME``) is a complete set of overrides on them, with a one-line description, its hardware and what to
expect; a user's YAML (``--config``) overrides a recipe field by field: ``{model: {...}, train: {...},
sample: {...}}`` with the field names below. Every field that departs from the paper says why in its comment.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from reloc.errors import InputError

TRANSLATION_HEADS = ("world", "world+camera")  # ModelConfig.translation_head
SYNTHESIS_MODES = ("off", "rotation", "depth")  # SynthesisConfig.mode
PRECISIONS = ("fp32", "bf16", "auto")  # inference precision of the backbone, see reloc.inference.sampling


@dataclass(frozen=True)
class ModelConfig:
    backbone: str = "resnet18"  # resnet10 | resnet18 | resnet34 (torchvision layout; 10 = one block per stage)
    base_width: int = 64  # channels of the first stage (64 = torchvision); stages use 1x, 2x, 4x, 8x
    # How the last feature map becomes the image feature vector. "avg": global average pooling (the paper,
    # torchvision's ResNet). "flatten": flatten C x h x w and project linearly to ``feature_dim``; keeps where
    # in the image a seam or a light sits, which is what fixes the pose inside a lattice cell.
    pooling: str = "avg"
    coord_channels: bool = False  # CoordConv: append x, y pixel coordinates in [-1, 1] as input channels
    feature_dim: int = 512  # projection width of the "flatten" head ("avg" gives 8 x base_width = 512)
    latent_dim: int = 4  # d, the size of z
    embed_dim: int = 64  # image features and z are each mapped to this width, then added
    hidden_dim: int = 128  # width of the decoder and encoder MLPs
    decoder_depth: int = 5  # Linear+ReLU layers after the sum, before the 9-D output layer
    encoder_depth: int = 5  # Linear+ReLU layers of q(z|y) before the (mu, log sigma^2) output layer
    # What the encoder sees. "pose": q(z | y), the paper's. "pose+image": q(z | x, y), the recognition network
    # of Sohn et al.'s CVAE (2015), with its own Linear+ReLU(embed_dim) of the image features concatenated to
    # the pose (a variant of ours, not the paper's; see CVAEPosePosterior.encode).
    encoder_input: str = "pose"
    # Where the decoder's translation lives. "world": a 3-vector, the camera centre in the (normalised) world
    # frame (the paper). "world+camera" (not in the paper): two 3-vectors a, b and t = a + R_hat b, a world
    # part plus a camera-frame part turned by the decoded rotation (see CVAEPosePosterior.decode).
    translation_head: str = "world"
    # Importance critic (not in the paper; 0 = none): a classifier s(x, y) with this many Linear+ReLU(hidden_dim)
    # layers over the pose and its own Linear+ReLU(embed_dim) of the (detached) image features, trained beside
    # the CVAE to tell the true pose from the CVAE's own prior samples (TrainConfig.critic_weight). Its logit
    # estimates log p(y | x) / q(y | x) up to a constant per image, so prior samples resampled in proportion to
    # exp(s) (reloc.inference.sampling, ``importance_factor``) follow the true posterior more closely (see
    # CVAEPosePosterior.critic_logits).
    critic_depth: int = 0
    image_size: int = 224  # square crop fed to the network
    resize_size: int = 256  # images are first resized so that their shortest edge has this length

    def validate(self, where: str = "model config") -> None:
        checks = [
            (self.backbone in ("resnet10", "resnet18", "resnet34"), "backbone",
             "one of resnet10, resnet18, resnet34"),
            (self.pooling in ("avg", "flatten"), "pooling", '"avg" or "flatten"'),
            (self.encoder_input in ("pose", "pose+image"), "encoder_input", '"pose" or "pose+image"'),
            (self.translation_head in TRANSLATION_HEADS, "translation_head", '"world" or "world+camera"'),
            (self.resize_size >= self.image_size, "resize_size", f">= image_size ({self.image_size})"),
        ]
        for name in ("base_width", "feature_dim", "latent_dim", "embed_dim", "hidden_dim", "decoder_depth",
                     "encoder_depth", "image_size"):
            checks.append((getattr(self, name) >= 1, name, "a positive integer"))
        checks.append((self.critic_depth >= 0, "critic_depth", "a whole number >= 0 (0: no critic)"))
        for ok, name, expected in checks:
            if not ok:
                raise InputError(f"{where} [{name}]: expected {expected}, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class AugmentConfig:
    """Photometric jitter applied to training batches only (evaluation sees centre crops, no jitter)."""

    brightness: float = 0.3  # multiply by a factor in [1 - b, 1 + b]
    contrast: float = 0.3  # blend towards the image mean by a factor in [1 - c, 1 + c]
    saturation: float = 0.3  # blend towards grey by a factor in [1 - s, 1 + s]
    color_gain: float = 0.05  # per-channel gain in [1 - g, 1 + g] (a small colour cast)
    blur_prob: float = 0.5  # probability of a Gaussian blur per image
    blur_sigma_max: float = 1.5  # blur sigma drawn uniformly in [0.1, max] pixels
    random_crop: bool = True  # random crop of image_size in training (centre crop when False)


@dataclass(frozen=True)
class SynthesisConfig:
    """Training views synthesised around the recorded poses (reloc.training.synthesis): the paper renders them
    from a NeRF of the scene; here they are warps of the recorded frame itself. Recorded sequences only."""

    # "off"; "rotation": the camera turned about its centre, an exact homography of the frame (no depth needed);
    # "depth": turned and moved, the frame forward-warped with its depth (the data must have depth, Frame.depth_m).
    mode: str = "off"
    fraction: float = 0.5  # share of the training images replaced by a synthesised view
    sigma_t_m: float = 0.10  # std of the camera's displacement per axis, metres (the paper's 10 cm; "depth" only)
    sigma_deg: float = 10.0  # std of the camera's rotation per axis, degrees (the paper's 10 degrees)
    # A view with less than this fraction of valid pixels is rejected and the recorded frame kept; the invalid
    # pixels of an accepted view are filled from the valid ones. At the defaults, on 7-Scenes redkitchen at 171x128,
    # 92 % of rotation views and 75 % of depth views are accepted (depth also lacks what the Kinect did not measure).
    min_valid: float = 0.5

    def validate(self, where: str = "train config") -> None:
        if self.mode not in SYNTHESIS_MODES:
            raise InputError(f"{where} [synthesis.mode]: expected one of {', '.join(SYNTHESIS_MODES)}, got "
                             f"{self.mode!r}")
        for name in ("fraction", "min_valid"):
            if not 0 <= getattr(self, name) <= 1:
                raise InputError(f"{where} [synthesis.{name}]: expected a fraction in [0, 1], got "
                                 f"{getattr(self, name)!r}")
        for name in ("sigma_t_m", "sigma_deg"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise InputError(f"{where} [synthesis.{name}]: expected a number >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class TrainConfig:
    iters: int = 30_000  # optimisation steps (the paper does not state its count)
    batch_size: int = 16  # images per step per process
    lr: float = 1e-4  # AdamW learning rate
    # "constant" (the paper states no schedule) or "cosine": lr * (min_ratio + (1 - min_ratio) * (1 + cos(pi
    # * step / iters)) / 2), after a linear warm-up of lr_warmup_iters. A function of the step alone, so
    # --resume continues the same curve (as long as --iters is unchanged).
    lr_schedule: str = "constant"
    lr_min_ratio: float = 0.02
    lr_warmup_iters: int = 0
    weight_decay: float = 1e-3  # decoupled weight decay (AdamW)
    beta: float = 0.3  # weight of KL(q(z|y) || N(0, I)) after warm-up
    beta_warmup_start: int = 1000  # beta is 0 before this iteration ...
    beta_warmup_iters: int = 4000  # ... then rises linearly to ``beta`` over this many iterations
    # The warm-up above is meant for runs of at least this many iterations; shorter runs scale its start and
    # length by iters / schedule_reference_iters, so the schedule keeps its shape (see train.beta_at).
    schedule_reference_iters: int = 10_000
    lambda_r: float = 1.0  # weight of ||R_hat - R||_F
    # Weight of ||t_hat - t||_2 in the normalised scene frame (positions in [-1, 1], see reloc.models.base), so one
    # value serves every scene. The paper tunes it per scene and states no value; 4 balances the two terms
    # at the 0.3 m / 20 deg threshold of a room-sized scene (half-extent 2.4 m: 0.125 x 4 = 0.5, the
    # Frobenius distance of a 20 deg rotation is 0.49) and learned the colors modes far faster than 1.
    lambda_t: float = 4.0
    latent_samples: int = 1000  # M, reparameterised samples of z ~ q(z|y) per training image
    # Synthetic scenes with landmarks only (not in the paper): this fraction of the training views is drawn among
    # the views with no landmark in sight (the multimodal ones), on top of those a uniform draw gives anyway.
    ambiguous_fraction: float = 0.0
    # Importance critic (ModelConfig.critic_depth > 0; not in the paper): weight of its InfoNCE loss, where each
    # training image's true pose competes with ``critic_negatives`` poses decoded from prior latents. The
    # critic sees detached features and has its own parameters and random generator, so the CVAE trains
    # exactly as it would without it.
    critic_weight: float = 1.0
    critic_negatives: int = 64
    # Gaussian jitter of every candidate pose in the critic's loss (CVAEPosePosterior.critic_loss): translation
    # per axis in normalised units (0.0125 = 3 cm at the ceiling's scale of 2.4 m), rotation per axis in degrees.
    critic_jitter_t: float = 0.0125
    critic_jitter_deg: float = 3.0
    # A critic stage after the CVAE's ``iters`` (0 = none): this many more steps train the critic alone against
    # the finished, frozen CVAE, with features and negatives as at test time (eval mode, no augmentation) and
    # its own learning rate ``critic_lr``, cosine-decayed to lr_min_ratio over the stage (critic_lr_at). Why:
    # the critic estimates log p / q for the q it will resample from, the final CVAE's; beside a CVAE that is
    # still learning it chases a moving q at the CVAE's decaying learning rate. With ``critic_weight`` 0 the
    # critic trains in this stage only.
    critic_iters: int = 0
    critic_lr: float = 1e-3
    # Views the critic stage trains on: 0 = a fresh batch from the training stream at every step; N > 0 = N views
    # drawn once from a stream of their own, their features computed once, then batches drawn from that pool
    # (train.CriticPool). Why: with the CVAE frozen the features of a view never change, and rendering and the
    # backbone were most of a critic step (ceiling, cpu preset, one thread).
    critic_pool: int = 0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    synthesis: SynthesisConfig = field(default_factory=SynthesisConfig)  # views around the poses (off: none)
    # Precision of the ResNet during training: "fp32" (the paper), "bf16" (autocast; the MLPs and the loss
    # stay fp32), or "auto" (bf16 where the hardware does it natively, see reloc.device.bf16_is_fast).
    backbone_precision: str = "fp32"
    val_every: int = 1000  # iterations between validation recalls (0: never)
    val_size: int = 100  # held-out images used for validation
    val_samples: int = 200  # posterior samples per validation image
    val_gamma: float = 0.1  # recall's gamma during validation
    ckpt_every: int = 1000  # iterations between atomic checkpoints (one is always written at the end)
    log_every: int = 10  # iterations between progress-bar updates
    seed: int = 0  # seeds every random generator (poses, augmentation, latents, initialisation)

    def beta_at(self, step: int) -> float:
        """KL weight at iteration ``step`` (0-based): 0 until the warm-up starts, then linear up to ``beta``.

        Scaling rule: when ``iters < schedule_reference_iters`` the warm-up start and length are multiplied
        by ``iters / schedule_reference_iters`` (e.g. 2000 iterations: 0 until 200, full beta from 1000), so
        a short run spends the same fraction of its time in each phase as the paper's schedule would.
        """
        scale = min(1.0, self.iters / self.schedule_reference_iters)
        start, length = self.beta_warmup_start * scale, self.beta_warmup_iters * scale
        if step < start:
            return 0.0
        if length > 0 and step < start + length:
            return self.beta * (step - start) / length
        return self.beta

    def lr_at(self, step: int) -> float:
        """Learning rate of iteration ``step`` (0-based) under ``lr_schedule``."""
        factor = 1.0
        if self.lr_schedule == "cosine":
            factor = self.cosine_factor(step, self.iters)
        if step < self.lr_warmup_iters:
            factor *= (step + 1) / self.lr_warmup_iters
        return self.lr * factor

    def critic_lr_at(self, stage_step: int) -> float:
        """Learning rate of step ``stage_step`` (0-based) of the critic stage (``critic_iters``): cosine decay."""
        return self.critic_lr * self.cosine_factor(stage_step, self.critic_iters)

    def cosine_factor(self, step: int, length: int) -> float:
        """min_ratio + (1 - min_ratio) * (1 + cos(pi * step / length)) / 2: from 1 down to ``lr_min_ratio``."""
        progress = min(1.0, step / max(1, length))
        return self.lr_min_ratio + (1.0 - self.lr_min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))

    def validate(self, where: str = "train config") -> None:
        for name in ("iters", "batch_size", "latent_samples", "val_size", "val_samples", "ckpt_every",
                     "log_every", "schedule_reference_iters"):
            if getattr(self, name) < 1:
                raise InputError(f"{where} [{name}]: expected a positive integer, got {getattr(self, name)!r}")
        for name in ("lr", "beta", "lambda_r", "lambda_t"):
            if not getattr(self, name) > 0:
                raise InputError(f"{where} [{name}]: expected a positive number, got {getattr(self, name)!r}")
        if not 0 <= self.ambiguous_fraction < 1:
            raise InputError(f"{where} [ambiguous_fraction]: expected a fraction in [0, 1), got "
                             f"{self.ambiguous_fraction!r}")
        if not self.critic_weight >= 0:
            raise InputError(f"{where} [critic_weight]: expected >= 0, got {self.critic_weight!r}")
        for name in ("critic_jitter_t", "critic_jitter_deg"):
            if not getattr(self, name) >= 0:
                raise InputError(f"{where} [{name}]: expected >= 0, got {getattr(self, name)!r}")
        if self.critic_pool < 0:
            raise InputError(f"{where} [critic_pool]: expected a whole number >= 0, got {self.critic_pool!r}")
        if self.critic_iters < 0:
            raise InputError(f"{where} [critic_iters]: expected a whole number >= 0, got {self.critic_iters!r}")
        if not self.critic_lr > 0:
            raise InputError(f"{where} [critic_lr]: expected a positive number, got {self.critic_lr!r}")
        if self.critic_negatives < 1:
            raise InputError(f"{where} [critic_negatives]: expected a positive integer, got {self.critic_negatives!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise InputError(f"{where} [lr_schedule]: expected constant or cosine, got {self.lr_schedule!r}")
        if not 0 <= self.lr_min_ratio <= 1:
            raise InputError(f"{where} [lr_min_ratio]: expected a fraction in [0, 1], got {self.lr_min_ratio!r}")
        if self.lr_warmup_iters < 0:
            raise InputError(f"{where} [lr_warmup_iters]: expected >= 0, got {self.lr_warmup_iters!r}")
        if self.backbone_precision not in ("fp32", "bf16", "auto"):
            raise InputError(f"{where} [backbone_precision]: expected fp32, bf16 or auto, got "
                             f"{self.backbone_precision!r}")
        if not 0 < self.val_gamma <= 1:
            raise InputError(f"{where} [val_gamma]: expected a fraction in (0, 1], got {self.val_gamma!r}")
        self.synthesis.validate(where)


@dataclass(frozen=True)
class SampleConfig:
    """How a trained model is sampled by default; stored in its checkpoint, overridden by command-line flags."""

    # K > 1: draw K x n prior samples and keep n by resampling with the importance critic (reloc.inference.sampling);
    # needs ModelConfig.critic_depth > 0. 1: the paper's plain prior sampling.
    importance_factor: int = 1

    def validate(self, where: str = "sample config") -> None:
        if self.importance_factor < 1:
            raise InputError(f"{where} [importance_factor]: expected a positive integer, got "
                             f"{self.importance_factor!r}")


RECIPE_DIR = Path(__file__).parent / "recipes"
RECIPE_META = ("description", "hardware", "expected")


@dataclass(frozen=True)
class Recipe:
    """A named, complete training recipe shipped with the package (``reloc/recipes/NAME.yaml``)."""

    name: str
    description: str
    hardware: str
    expected: str
    model: ModelConfig
    train: TrainConfig
    sample: SampleConfig


def recipe_names() -> list[str]:
    return sorted(p.stem for p in RECIPE_DIR.glob("*.yaml"))


def load_recipe(name: str) -> Recipe:
    """The recipe ``name``; a ``base:`` key applies its overrides on top of another recipe."""
    path = RECIPE_DIR / f"{name}.yaml"
    if not path.is_file():
        raise InputError(f"--preset {name!r}: expected one of {', '.join(recipe_names())}")
    data = _read_yaml(path, "recipe")
    known = {"base", "model", "train", "sample", *RECIPE_META}
    if not isinstance(data, dict) or set(data) - known:
        raise InputError(f"{path}: expected keys among {', '.join(sorted(known))}")
    if "base" in data:
        base = load_recipe(data["base"])
        model, train, sample = base.model, base.train, base.sample
    else:
        model, train, sample = ModelConfig(), TrainConfig(), SampleConfig()
    model, train, sample = apply_overrides(data, model, train, sample, str(path))
    return Recipe(name, *(str(data.get(k, "")) for k in RECIPE_META), model, train, sample)


def default_recipe(device) -> tuple[str, str]:
    """The recipe for ``device`` and why, in a few words: ``paper`` on a GPU, ``cpu`` on a CPU."""
    if device.type == "cuda":
        return "paper", "a CUDA device runs the paper's ResNet-18 at 224x224 in reasonable time"
    return "cpu", "no GPU: the paper's recipe would take many hours on a CPU"


def apply_overrides(data: dict, model: ModelConfig, train: TrainConfig, sample: SampleConfig, where: str
                    ) -> tuple[ModelConfig, TrainConfig, SampleConfig]:
    """Sections ``model``, ``train`` and ``sample`` of ``data`` applied field by field, then validated."""
    model = from_dict(ModelConfig, data.get("model") or {}, f"{where}: model", model)
    train = from_dict(TrainConfig, data.get("train") or {}, f"{where}: train", train)
    sample = from_dict(SampleConfig, data.get("sample") or {}, f"{where}: sample", sample)
    model.validate(f"{where}: model")
    train.validate(f"{where}: train")
    sample.validate(f"{where}: sample")
    return model, train, sample


# --- dict / YAML round trip -------------------------------------------------------------------------------

def without_critic(model: ModelConfig, train: TrainConfig, sample: SampleConfig
                   ) -> tuple[ModelConfig, TrainConfig, SampleConfig]:
    """The three configs with the importance critic off: no critic, no critic stage, plain prior sampling (for a
    method that has none, or the paper's CVAE as written)."""
    return (dataclasses.replace(model, critic_depth=0), dataclasses.replace(train, critic_iters=0),
            dataclasses.replace(sample, importance_factor=1))


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(cls, data: dict, where: str, base=None):
    """Build ``cls`` from ``data`` (missing keys keep ``base``'s or the defaults); unknown keys are errors."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping, got {type(data).__name__}")
    base = base if base is not None else cls()
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; expected some of {', '.join(sorted(known))}")
    values = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            values[key] = from_dict(hint, value, f"{where}.{key}", getattr(base, key))
        else:
            values[key] = _coerce(value, hint, f"{where} [{key}]")
    return dataclasses.replace(base, **values)


def _coerce(value, hint, where: str):
    if isinstance(hint, types.UnionType):
        if value is None and type(None) in typing.get_args(hint):
            return None
        hint = next(h for h in typing.get_args(hint) if h is not type(None))
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
        if isinstance(value, bool):  # e.g. ``mode: off``
            raise InputError(f"{where}: expected text, got {value!r} (YAML reads an unquoted off, on, yes or no "
                             f"as a boolean: quote it, e.g. \"off\")")
    else:  # pragma: no cover - every field above is one of these
        return value
    raise InputError(f"{where}: expected {hint.__name__}, got {value!r}")


def _read_yaml(path: Path, what: str):
    """The YAML document in ``path`` ({} when empty); unreadable or invalid files are one-line InputErrors."""
    try:
        return yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from exc


def load_yaml(path: str | Path, model: ModelConfig, train: TrainConfig, sample: SampleConfig
              ) -> tuple[ModelConfig, TrainConfig, SampleConfig]:
    """Apply the overrides in ``path`` (sections ``model``, ``train``, ``sample``) on top of the given configs."""
    path = Path(path)
    data = _read_yaml(path, "config")
    sections = {"model", "train", "sample"}
    if not isinstance(data, dict) or set(data) - sections:
        extra = sorted(set(data) - sections) if isinstance(data, dict) else [type(data).__name__]
        raise InputError(f"{path}: expected top-level sections 'model', 'train' and/or 'sample', got {extra}")
    return apply_overrides(data, model, train, sample, str(path))


def load_filter_yaml(path: str | Path, base=None):
    """A FilterConfig from the overrides in ``path`` (its keys are FilterConfig fields, ``motion`` a mapping
    of MotionNoise fields), on top of ``base`` or the defaults."""
    from filter import FilterConfig, FilterError

    path = Path(path)
    data = _read_yaml(path, "filter config")
    try:
        return from_dict(FilterConfig, data, f"{path}: filter", base)
    except FilterError as exc:  # a value out of range, found by FilterConfig's own checks
        raise InputError(f"{path}: {exc}") from exc
