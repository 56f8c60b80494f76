"""Where training and evaluation images come from, and how they become network input.

Data specs (``--data``): a path that ``sequences.factory.open_sequence`` reads, or a synthetic scene
``synthetic:NAME[?key=value&...]``, e.g. ``synthetic:ceiling``, ``synthetic:ceiling?layout_seed=3``,
``synthetic:colors``. Keys are passed to ``sequences.synthetic.make_scene`` except two that pick the
evaluation set of a synthetic scene (``scene.training_set(n, seed)``, random views with their true modes):
``n`` (default 200) and ``seed`` (default 1000; training draws its poses from its own generator, so any
fixed seed is held out). Training on a scene renders fresh random poses every batch.

Image policy: images must be uint8 RGB arrays (H, W, 3); anything else (grayscale, RGBA, float) raises
InputError: convert explicitly before calling (the CLI reads files with OpenCV in colour mode, which does).
Images of any size are accepted: the shortest edge is resized to ``ModelConfig.resize_size`` and a square
of ``image_size`` is cropped (randomly in training when augmentation asks for it, centred otherwise).
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import parse_qsl

import cv2
import numpy as np
import torch

from reloc.config import ModelConfig, SampleConfig, TrainConfig, updated, without_critic
from reloc.errors import InputError
from sequences.base import Sequence

SYNTHETIC_PREFIX = "synthetic:"
EVAL_KEYS = {"n": 200, "seed": 1000}  # held-out set of a synthetic scene: how many views, which pose seed
# What the evaluation keys take (sequences._common.checked_number's kind / lo / hi).
EVAL_RULES = {"n": {"kind": int, "lo": 1, "hi": 1_000_000}, "seed": {"kind": int, "lo": 0, "hi": 2**63 - 1}}


# --- specs -------------------------------------------------------------------------------------------------

def _parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def parse_synthetic_spec(spec: str) -> tuple[str, dict, dict]:
    """``synthetic:NAME?k=v&...`` -> (name, make_scene overrides, evaluation-set options)."""
    body = spec[len(SYNTHETIC_PREFIX):]
    name, _, query = body.partition("?")
    if not name:
        raise InputError(f"{spec!r}: expected synthetic:NAME, e.g. synthetic:ceiling or synthetic:colors")
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError as exc:
        raise InputError(f"{spec!r}: options must read key=value&key=value") from exc
    options = {k: _parse_value(v) for k, v in pairs}
    eval_opts = {k: spec_option(spec, k, options.pop(k, default), **EVAL_RULES[k]) for k, default in EVAL_KEYS.items()}
    return name, options, eval_opts


def spec_option(spec: str, key: str, value, **rule):
    """A number option of a spec checked by ``sequences._common.checked_number(value, **rule)``; InputError
    naming the spec and the option otherwise."""
    from sequences._common import checked_number

    try:
        return checked_number(value, **rule)
    except ValueError as exc:
        raise InputError(f"{spec!r}: option {key}: {exc}") from None


def make_spec_scene(spec: str, name: str, overrides: dict):
    """``make_scene(name, **overrides)``, a bad config field reported as an option of ``spec``."""
    from sequences.synthetic import ConfigFieldError, make_scene  # lazily: the scenes live in another package

    try:
        return make_scene(name, **overrides)
    except ConfigFieldError as exc:
        raise InputError(f"{spec!r}: option {exc.field}: {exc.reason}") from None


def is_synthetic(spec: str) -> bool:
    return str(spec).startswith(SYNTHETIC_PREFIX)


def open_scene(spec: str):
    name, overrides, _ = parse_synthetic_spec(spec)
    return make_spec_scene(spec, name, overrides)


def open_data(spec: str, **options):
    """A data spec -> a synthetic scene or a ``sequences.base.Sequence``.

    A path may carry reader options after ``?`` (``data/7scenes/redkitchen?split=train``) when no file of
    that literal name exists; ``options`` add to them (``reloc info -o KEY=VALUE``; one given both ways is an
    error).
    """
    if is_synthetic(spec):
        if options:
            raise InputError(f"{spec}: a synthetic scene takes its options in the spec (synthetic:NAME?key=value)")
        return open_scene(spec)
    from sequences.factory import open_sequence  # imported lazily: the readers live in another package

    path, _, query = str(spec).partition("?")
    if not query or Path(spec).exists():
        return open_sequence(spec, **options)
    in_spec = {k: _parse_value(v) for k, v in parse_qsl(query, keep_blank_values=True)}
    twice = sorted(set(in_spec) & set(options))
    if twice:
        raise InputError(f"{spec}: option {', '.join(twice)} given twice (in the spec and as a flag)")
    options = {**in_spec, **options}
    frames = options.pop("frames", None)
    seq = open_sequence(path, **options)
    return seq if frames is None else _frame_range(seq, str(frames), spec)


def _frame_range(seq: Sequence, text: str, spec: str) -> Sequence:
    """``frames=A:B`` (any reader): frames A to B - 1 of the sequence, e.g. a training split of one recording."""
    from sequences.splice import SplicedSequence

    a, sep, b = text.partition(":")
    try:
        start, stop = int(a or 0), int(b) if b else len(seq)
    except ValueError:
        start, stop = -1, -1
    if not sep or not 0 <= start < stop <= len(seq):
        raise InputError(f"{spec}: option frames: expected START:STOP within the sequence's {len(seq)} frames "
                         f"(e.g. frames=0:250), got {text!r}")
    return SplicedSequence(seq, [range(start, stop)], name=f"{seq.name}[{start}:{stop}]")


def require_ground_truth(seq: Sequence, spec: str, what: str) -> Sequence:
    """``seq`` if every frame has a ground-truth pose; else InputError saying ``what`` needs it."""
    from sequences.base import ground_truth_summary

    has = seq.has_ground_truth_N
    if not has.all():
        first = int(np.flatnonzero(~has)[0])
        raise InputError(f"{spec}: {what} needs a ground-truth pose for every frame; ground truth: "
                         f"{ground_truth_summary(seq)} (first without: frame {first}); `reloc localize` runs "
                         "without it")
    return seq


def open_eval_data(spec: str, *, ground_truth: bool = True) -> Sequence:
    """A data spec -> a finite sequence to evaluate on (a synthetic scene gives a held-out view set).

    ``ground_truth``: refuse (InputError) a sequence with frames that have none.
    """
    if is_synthetic(spec):
        _, _, opts = parse_synthetic_spec(spec)
        seq = open_scene(spec).training_set(opts["n"], seed=opts["seed"])  # frames carry their true modes
    else:
        seq = open_data(spec)
    if len(seq) == 0:
        raise InputError(f"{spec}: the dataset has no frames")
    return require_ground_truth(seq, spec, "evaluation") if ground_truth else seq


def fit_recipe(name: str, model: ModelConfig, train: TrainConfig, sample: SampleConfig, data: list[str],
               method: str) -> tuple[ModelConfig, TrainConfig, SampleConfig, list[str]]:
    """The recipe's settings that do not apply to this data or method, turned off, with one note for each (a
    ``--config`` given on top may still set them, and is then refused where they cannot apply)."""
    notes = []
    if train.ambiguous_fraction > 0:
        landmarks = len(data) == 1 and is_synthetic(data[0]) and hasattr(open_scene(data[0]), "landmark_fraction")
        if not landmarks:
            notes.append(f"{name}'s ambiguous_fraction {train.ambiguous_fraction:g} is for synthetic scenes with "
                         f"landmarks; 0 for {', '.join(data)}")
            train = updated(train, ambiguous_fraction=0.0)
    if method != "cvae" and (model.critic_depth or train.critic_iters):
        notes.append(f"{name}'s importance critic is the CVAE's; none for --method {method}")
        model, train, sample = without_critic(model, train, sample)
    return model, train, sample, notes


# --- images ------------------------------------------------------------------------------------------------

def check_image(image, where: str = "image") -> np.ndarray:
    """Accept only uint8 RGB (H, W, 3); say what was received otherwise."""
    if not isinstance(image, np.ndarray):
        raise InputError(f"{where}: expected a numpy uint8 array (H, W, 3), got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InputError(f"{where}: expected dtype uint8 (0-255 RGB), got {image.dtype}; convert explicitly")
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{where}: expected shape (H, W, 3) RGB, got {image.shape} "
                         "(grayscale and RGBA are not converted implicitly)")
    if min(image.shape[:2]) < 8:
        raise InputError(f"{where}: image of {image.shape[1]}x{image.shape[0]} pixels is too small")
    return image


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as uint8 RGB. OpenCV's colour mode converts explicitly: grayscale is replicated to
    three channels, an alpha channel is dropped, 16-bit depth is scaled to 8 bits."""
    from sequences._common import imdecode_bgr  # bytes read here: imread prints its own warnings to stderr

    try:
        image = imdecode_bgr(np.fromfile(path, dtype=np.uint8))
    except OSError:
        image = None
    if image is None:
        raise InputError(f"{path}: not found or not an image OpenCV can read")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)  # OpenCV decodes to BGR, the model wants RGB


def resize_shortest(image: np.ndarray, size: int) -> np.ndarray:
    """Resize so the shortest edge is ``size`` (area averaging when shrinking); a no-op if it already is."""
    h, w = image.shape[:2]
    if min(h, w) == size:
        return image
    s = size / min(h, w)
    new_w, new_h = max(size, round(w * s)), max(size, round(h * s))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    return cv2.resize(image, (new_w, new_h), interpolation=interp)


def crop_offsets(h: int, w: int, size: int, generator: torch.Generator | None) -> tuple[int, int]:
    """Top-left corner of a ``size`` square: uniform when a generator is given, centred otherwise."""
    if generator is None:
        return (h - size) // 2, (w - size) // 2
    y, x = (torch.randint(0, d - size + 1, (1,), generator=generator).item() for d in (h, w))
    return y, x


def images_to_batch(images, cfg: ModelConfig, *, crop_generator: torch.Generator | None = None,
                    where: str = "image") -> torch.Tensor:
    """uint8 RGB images (list or (B, H, W, 3) array) -> uint8 tensor (B, S, S, 3), resized and cropped."""
    out = []
    for i, image in enumerate(images):
        image = resize_shortest(check_image(image, f"{where} {i}" if len(images) > 1 else where),
                                cfg.resize_size)
        y, x = crop_offsets(*image.shape[:2], cfg.image_size, crop_generator)
        out.append(torch.from_numpy(np.ascontiguousarray(image[y:y + cfg.image_size, x:x + cfg.image_size])))
    if not out:
        raise InputError(f"{where}: no images given")
    return torch.stack(out)


def to_float(batch_BHW3: torch.Tensor, device: torch.device | None = None) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [0, 1], channels_last in memory (no copy of the layout)."""
    x = batch_BHW3.to(device) if device is not None else batch_BHW3
    return x.permute(0, 3, 1, 2).float().div_(255.0)
