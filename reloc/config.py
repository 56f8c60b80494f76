"""Typed configuration of the model, of training and of sampling; the recipes shipped with the package.

Defaults in code are the paper's values (Zangeneh et al., IROS 2024, Sec. IV). A recipe (``reloc/recipes/NAME.yaml``,
``--preset NAME``) is a complete set of overrides on them, with a one-line description, its hardware and what to
expect; a user's YAML (``--config``) overrides a recipe field by field: ``{model: {...}, train: {...},
sample: {...}}`` with the field names below. Every field that departs from the paper says why in its comment.

Each setting is declared once, as a field of a pydantic model (reloc_io.settings says how): type, default, range,
allowed values and a one-line description; ``reloc config --example`` prints them all as an annotated YAML file
(docs/settings.example.yaml). Out-of-range values are one-line InputErrors naming the file and the field.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import yaml
from pydantic import Field, model_validator

from reloc.errors import InputError
from reloc_io.settings import Fraction, Settings, expected_words, nested_settings, overlay, relation_error, updated

Precision = Literal["fp32", "bf16", "auto"]
PRECISIONS = typing.get_args(Precision)  # inference precision of the backbone, see reloc.inference.sampling


class RelocSettings(Settings):
    """A config of the reloc package: its errors are InputErrors."""

    settings_error: ClassVar[type[Exception]] = InputError


class ModelConfig(RelocSettings):
    """The pose posterior's network: backbone, image feature, latent, encoder, decoder, importance critic."""

    settings_where: ClassVar[str] = "model config"

    backbone: Literal["resnet10", "resnet18", "resnet34"] = Field(
        "resnet18", description="the ResNet (torchvision layout; resnet10: one block per stage)")
    base_width: int = Field(64, ge=1, description="channels of the first stage (64 = torchvision); stages use 1x, "
                            "2x, 4x, 8x")
    # How the last feature map becomes the image feature vector. "avg": global average pooling (the paper,
    # torchvision's ResNet). "flatten": flatten C x h x w and project linearly to ``feature_dim``; keeps where
    # in the image a seam or a light sits, which is what fixes the pose inside a lattice cell.
    pooling: Literal["avg", "flatten"] = Field("avg", description="last feature map to feature vector: global "
                                               "average, or flattened and projected")
    coord_channels: bool = Field(False, description="CoordConv: append x, y pixel coordinates in [-1, 1] as input "
                                 "channels")
    feature_dim: int = Field(512, ge=1, description="projection width of the \"flatten\" head (\"avg\" gives 8 x "
                             "base_width)")
    latent_dim: int = Field(4, ge=1, description="d, the size of z")
    embed_dim: int = Field(64, ge=1, description="image features and z are each mapped to this width, then added")
    hidden_dim: int = Field(128, ge=1, description="width of the decoder and encoder MLPs")
    decoder_depth: int = Field(5, ge=1, description="Linear+ReLU layers after the sum, before the 9-D output layer")
    encoder_depth: int = Field(5, ge=1, description="Linear+ReLU layers of q(z|y) before the (mu, log sigma^2) "
                               "output layer")
    # What the encoder sees. "pose": q(z | y), the paper's. "pose+image": q(z | x, y), the recognition network
    # of Sohn et al.'s CVAE (2015), with its own Linear+ReLU(embed_dim) of the image features concatenated to
    # the pose (a variant of ours, not the paper's; see CVAEPosePosterior.encode).
    encoder_input: Literal["pose", "pose+image"] = Field("pose", description="what the encoder sees: q(z | y) or "
                                                         "q(z | x, y)")
    # Where the decoder's translation lives. "world": a 3-vector, the camera centre in the (normalised) world
    # frame (the paper). "world+camera" (not in the paper): two 3-vectors a, b and t = a + R_hat b, a world
    # part plus a camera-frame part turned by the decoded rotation (see CVAEPosePosterior.decode).
    translation_head: Literal["world", "world+camera"] = Field("world", description="decoded translation: world "
                                                               "frame, or world plus camera-frame part")
    # Importance critic (not in the paper; 0 = none): a classifier s(x, y) with this many Linear+ReLU(hidden_dim)
    # layers over the pose and its own Linear+ReLU(embed_dim) of the (detached) image features, trained beside
    # the CVAE to tell the true pose from the CVAE's own prior samples (TrainConfig.critic_weight). Its logit
    # estimates log p(y | x) / q(y | x) up to a constant per image, so prior samples resampled in proportion to
    # exp(s) (reloc.inference.sampling, ``importance_factor``) follow the true posterior more closely (see
    # CVAEPosePosterior.critic_logits).
    critic_depth: int = Field(0, ge=0, description="layers of the importance critic (0: no critic)")
    image_size: int = Field(224, ge=1, description="square crop fed to the network")
    resize_size: int = Field(256, description="images are first resized so that their shortest edge has this "
                             "length (>= image_size)")

    @model_validator(mode="after")
    def _resize_covers_the_crop(self):
        if self.resize_size < self.image_size:
            raise relation_error("resize_size", f">= image_size ({self.image_size})", self.resize_size)
        return self


class AugmentConfig(RelocSettings):
    """Photometric jitter applied to training batches only (evaluation sees centre crops, no jitter)."""

    settings_where: ClassVar[str] = "train config [augment]"
    settings_field: ClassVar[str] = "train config [augment.{path}]"

    brightness: float = Field(0.3, description="multiply by a factor in [1 - b, 1 + b]")
    contrast: float = Field(0.3, description="blend towards the image mean by a factor in [1 - c, 1 + c]")
    saturation: float = Field(0.3, description="blend towards grey by a factor in [1 - s, 1 + s]")
    color_gain: float = Field(0.05, description="per-channel gain in [1 - g, 1 + g] (a small colour cast)")
    blur_prob: float = Field(0.5, description="probability of a Gaussian blur per image")
    blur_sigma_max: float = Field(1.5, description="blur sigma drawn uniformly in [0.1, max] pixels")
    random_crop: bool = Field(True, description="random crop of image_size in training (centre crop when false)")


class SynthesisConfig(RelocSettings):
    """Training views synthesised around the recorded poses (reloc.training.synthesis): the paper renders them
    from a NeRF of the scene; here they are warps of the recorded frame itself. Recorded sequences only."""

    settings_where: ClassVar[str] = "train config [synthesis]"
    settings_field: ClassVar[str] = "train config [synthesis.{path}]"

    # "off"; "rotation": the camera turned about its centre, an exact homography of the frame (no depth needed);
    # "depth": turned and moved, the frame forward-warped with its depth (the data must have depth, Frame.depth_m).
    mode: Literal["off", "rotation", "depth"] = Field("off", description="none; the camera turned about its centre; "
                                                      "or turned and moved (needs depth)")
    fraction: Fraction = Field(0.5, ge=0, le=1, description="share of the training images replaced by a "
                               "synthesised view")
    sigma_t_m: float = Field(0.10, ge=0, allow_inf_nan=False, description="std of the camera's displacement per "
                             "axis, m (the paper's 10 cm; \"depth\" only)")
    sigma_deg: float = Field(10.0, ge=0, allow_inf_nan=False, description="std of the camera's rotation per axis, "
                             "degrees (the paper's 10)")
    # A view with less than this fraction of valid pixels is rejected and the recorded frame kept; the invalid
    # pixels of an accepted view are filled from the valid ones. At the defaults, on 7-Scenes redkitchen at 171x128,
    # 92 % of rotation views and 75 % of depth views are accepted (depth also lacks what the Kinect did not measure).
    min_valid: Fraction = Field(0.5, ge=0, le=1, description="a view with fewer valid pixels is rejected (the "
                                "recorded frame kept)")


class TrainConfig(RelocSettings):
    """Optimisation, losses, the importance critic's training, augmentation, view synthesis, validation."""

    settings_where: ClassVar[str] = "train config"

    iters: int = Field(30_000, ge=1, description="optimisation steps (the paper does not state its count)")
    batch_size: int = Field(16, ge=1, description="images per step per process")
    lr: float = Field(1e-4, gt=0, description="AdamW learning rate")
    # "constant" (the paper states no schedule) or "cosine": lr * (min_ratio + (1 - min_ratio) * (1 + cos(pi
    # * step / iters)) / 2), after a linear warm-up of lr_warmup_iters. A function of the step alone, so
    # --resume continues the same curve (as long as --iters is unchanged).
    lr_schedule: Literal["constant", "cosine"] = Field("constant", description="learning-rate schedule (cosine: "
                                                       "down to lr_min_ratio * lr)")
    lr_min_ratio: Fraction = Field(0.02, ge=0, le=1, description="where the cosine schedule ends, relative to lr")
    lr_warmup_iters: int = Field(0, ge=0, description="linear learning-rate warm-up steps")
    weight_decay: float = Field(1e-3, description="decoupled weight decay (AdamW)")
    beta: float = Field(0.3, gt=0, description="weight of KL(q(z|y) || N(0, I)) after warm-up")
    beta_warmup_start: int = Field(1000, description="beta is 0 before this iteration ...")
    beta_warmup_iters: int = Field(4000, description="... then rises linearly to beta over this many iterations")
    # The warm-up above is meant for runs of at least this many iterations; shorter runs scale its start and
    # length by iters / schedule_reference_iters, so the schedule keeps its shape (see train.beta_at).
    schedule_reference_iters: int = Field(10_000, ge=1, description="shorter runs scale the beta warm-up by "
                                          "iters / this")
    lambda_r: float = Field(1.0, gt=0, description="weight of ||R_hat - R||_F")
    # Weight of ||t_hat - t||_2 in the normalised scene frame (positions in [-1, 1], see reloc.models.base), so one
    # value serves every scene. The paper tunes it per scene and states no value; 4 balances the two terms
    # at the 0.3 m / 20 deg threshold of a room-sized scene (half-extent 2.4 m: 0.125 x 4 = 0.5, the
    # Frobenius distance of a 20 deg rotation is 0.49) and learned the colors modes far faster than 1.
    lambda_t: float = Field(4.0, gt=0, description="weight of ||t_hat - t||_2 in the normalised scene frame")
    latent_samples: int = Field(1000, ge=1, description="M, reparameterised samples of z ~ q(z|y) per training "
                                "image")
    # Synthetic scenes with landmarks only (not in the paper): this fraction of the training views is drawn among
    # the views with no landmark in sight (the multimodal ones), on top of those a uniform draw gives anyway.
    ambiguous_fraction: Fraction = Field(0.0, ge=0, lt=1, description="share of training views drawn among those "
                                         "with no landmark in sight")
    # Importance critic (ModelConfig.critic_depth > 0; not in the paper): weight of its InfoNCE loss, where each
    # training image's true pose competes with ``critic_negatives`` poses decoded from prior latents. The
    # critic sees detached features and has its own parameters and random generator, so the CVAE trains
    # exactly as it would without it.
    critic_weight: float = Field(1.0, ge=0, description="weight of the importance critic's InfoNCE loss")
    critic_negatives: int = Field(64, ge=1, description="prior-decoded poses each true pose competes with")
    # Gaussian jitter of every candidate pose in the critic's loss (CVAEPosePosterior.critic_loss): translation
    # per axis in normalised units (0.0125 = 3 cm at the ceiling's scale of 2.4 m), rotation per axis in degrees.
    critic_jitter_t: float = Field(0.0125, ge=0, description="jitter of the critic's candidate poses, normalised "
                                   "units per axis")
    critic_jitter_deg: float = Field(3.0, ge=0, description="the same for rotation, degrees per axis")
    # A critic stage after the CVAE's ``iters`` (0 = none): this many more steps train the critic alone against
    # the finished, frozen CVAE, with features and negatives as at test time (eval mode, no augmentation) and
    # its own learning rate ``critic_lr``, cosine-decayed to lr_min_ratio over the stage (critic_lr_at). Why:
    # the critic estimates log p / q for the q it will resample from, the final CVAE's; beside a CVAE that is
    # still learning it chases a moving q at the CVAE's decaying learning rate. With ``critic_weight`` 0 the
    # critic trains in this stage only.
    critic_iters: int = Field(0, ge=0, description="steps of a critic-only stage after the CVAE's (0: none)")
    critic_lr: float = Field(1e-3, gt=0, description="learning rate of the critic stage (cosine-decayed)")
    # Views the critic stage trains on: 0 = a fresh batch from the training stream at every step; N > 0 = N views
    # drawn once from a stream of their own, their features computed once, then batches drawn from that pool
    # (train.CriticPool). Why: with the CVAE frozen the features of a view never change, and rendering and the
    # backbone were most of a critic step (ceiling, cpu preset, one thread).
    critic_pool: int = Field(0, ge=0, description="views the critic stage draws its batches from (0: a fresh "
                             "batch every step)")
    augment: AugmentConfig = Field(default_factory=AugmentConfig, strict=False, description="photometric jitter "
                                   "of training batches")
    synthesis: SynthesisConfig = Field(default_factory=SynthesisConfig, strict=False, description="views "
                                       "synthesised around the recorded poses (off: none)")
    # Precision of the ResNet during training: "fp32" (the paper), "bf16" (autocast; the MLPs and the loss
    # stay fp32), or "auto" (bf16 where the hardware does it natively, see reloc.device.bf16_is_fast).
    backbone_precision: Precision = Field("fp32", description="precision of the ResNet during training")
    val_every: int = Field(1000, description="iterations between validation recalls (0: never)")
    val_size: int = Field(100, ge=1, description="held-out images used for validation")
    val_samples: int = Field(200, ge=1, description="posterior samples per validation image")
    val_gamma: Fraction = Field(0.1, gt=0, le=1, description="recall's gamma during validation")
    ckpt_every: int = Field(1000, ge=1, description="iterations between atomic checkpoints (one is always written "
                            "at the end)")
    log_every: int = Field(10, ge=1, description="iterations between progress-bar updates")
    seed: int = Field(0, description="seeds every random generator (poses, augmentation, latents, initialisation)")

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


class SampleConfig(RelocSettings):
    """How a trained model is sampled by default; stored in its checkpoint, overridden by command-line flags."""

    settings_where: ClassVar[str] = "sample config"

    # K > 1: draw K x n prior samples and keep n by resampling with the importance critic (reloc.inference.sampling);
    # needs ModelConfig.critic_depth > 0. 1: the paper's plain prior sampling.
    importance_factor: int = Field(1, ge=1, description="K > 1: keep n of K x n prior samples by the importance "
                                   "critic; 1: plain")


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
    """Sections ``model``, ``train`` and ``sample`` of ``data`` applied field by field, validated."""
    return (overlay(model, data.get("model") or {}, f"{where}: model"),
            overlay(train, data.get("train") or {}, f"{where}: train"),
            overlay(sample, data.get("sample") or {}, f"{where}: sample"))


def without_critic(model: ModelConfig, train: TrainConfig, sample: SampleConfig
                   ) -> tuple[ModelConfig, TrainConfig, SampleConfig]:
    """The three configs with the importance critic off: no critic, no critic stage, plain prior sampling (for a
    method that has none, or the paper's CVAE as written)."""
    return updated(model, critic_depth=0), updated(train, critic_iters=0), updated(sample, importance_factor=1)


# --- YAML ---------------------------------------------------------------------------------------------------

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
        return overlay(base or FilterConfig(), data, f"{path}: FilterConfig")
    except FilterError as exc:  # a file the user gave: an input error, naming the file and the field
        raise InputError(str(exc)) from None


def _yaml_value(value) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=math.inf).strip()
    return text.removesuffix("...").strip()


def example_yaml(cls: type[Settings], *, indent: int = 0, skip: tuple[str, ...] = ()) -> list[str]:
    """The fields of ``cls`` at their defaults as YAML lines: each one's description as a comment above it, what it
    takes (type, range, choices) as a comment after it; nested configs as nested mappings."""
    pad = " " * indent
    lines = []
    for name, info in cls.model_fields.items():
        if name in skip:
            continue
        lines.append(f"{pad}# {info.description}")
        nested = nested_settings(info)
        default = info.get_default(call_default_factory=True)
        if nested is not None and default is not None:
            lines.append(f"{pad}{name}:")
            lines += example_yaml(nested, indent=indent + 2)
        else:
            lines.append(f"{pad}{name}: {_yaml_value(default)}  # {expected_words(info)}")
    return lines
