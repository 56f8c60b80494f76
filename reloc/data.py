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

import copy
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qsl

import cv2
import numpy as np
import torch

from sequences.base import Sequence

from .config import AugmentConfig, ModelConfig
from .errors import InputError
from .model import PoseNormalization

SYNTHETIC_PREFIX = "synthetic:"
EVAL_KEYS = {"n": 200, "seed": 1000}  # held-out set of a synthetic scene: how many views, which pose seed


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
    eval_opts = {k: int(options.pop(k, default)) for k, default in EVAL_KEYS.items()}
    return name, options, eval_opts


def is_synthetic(spec: str) -> bool:
    return str(spec).startswith(SYNTHETIC_PREFIX)


def open_scene(spec: str):
    from sequences.synthetic import make_scene  # imported lazily: the scenes live in another package

    name, overrides, _ = parse_synthetic_spec(spec)
    return make_scene(name, **overrides)


def open_data(spec: str):
    """A data spec -> a synthetic scene or a ``sequences.base.Sequence``.

    A path may carry reader options after ``?`` (``data/7scenes/redkitchen?split=train``) when no file of
    that literal name exists.
    """
    if is_synthetic(spec):
        return open_scene(spec)
    from sequences.factory import open_sequence  # imported lazily: the readers live in another package

    path, _, query = str(spec).partition("?")
    if not query or Path(spec).exists():
        return open_sequence(spec)
    return open_sequence(path, **{k: _parse_value(v) for k, v in parse_qsl(query, keep_blank_values=True)})


def open_eval_data(spec: str) -> Sequence:
    """A data spec -> a finite sequence to evaluate on (a synthetic scene gives a held-out view set)."""
    if is_synthetic(spec):
        _, _, opts = parse_synthetic_spec(spec)
        seq = open_scene(spec).training_set(opts["n"], seed=opts["seed"])  # frames carry their true modes
    else:
        seq = open_data(spec)
    if len(seq) == 0:
        raise InputError(f"{spec}: the dataset has no frames")
    return seq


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
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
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


def augment(x: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator) -> torch.Tensor:
    """Photometric jitter and Gaussian blur on a float batch (B, 3, H, W) in [0, 1], all vectorised.

    Per image: brightness b and channel gains g (x_c -> b g_c x_c), contrast c (blend towards the image mean),
    saturation s (blend towards grey, weights w = 0.299, 0.587, 0.114), then a blur for a random subset, then
    a clamp to [0, 1]. The jitter steps are all affine in the pixel values, so they compose into ONE 3 x 3
    matrix and offset per image,

        y_i = c (s b g_i x_i + (1 - s) sum_j w_j b g_j x_j) + (1 - c) m,   m = mean over c, h, w of b g_c x_c,

    applied in one batched matmul over the channels (channels_last input needs no copy): one pass over the
    pixels instead of ten (the step-by-step version took ~9 ms of a 95 ms training step at batch 32, 128 px).
    """
    b, n_ch, h, w = x.shape

    def uniform(half_width: float, *shape) -> torch.Tensor:
        r = torch.rand(b, *shape, generator=generator, device=x.device)
        return 1.0 + (2.0 * r - 1.0) * half_width

    gain = uniform(cfg.brightness, 1) * uniform(cfg.color_gain, 3)  # (B, 3); draws in the original order
    contrast = uniform(cfg.contrast, 1)[:, :, None]  # (B, 1, 1)
    sat = uniform(cfg.saturation, 1)[:, :, None]
    grey_w = x.new_tensor([0.299, 0.587, 0.114])
    mean = (gain * x.mean(dim=(2, 3))).mean(1)  # (B,)
    M = contrast * (sat * torch.diag_embed(gain) + (1.0 - sat) * (grey_w * gain)[:, None, :])  # (B, 3, 3)
    offset = ((1.0 - contrast[:, :, 0]) * mean[:, None])[:, :, None]  # (B, 1, 1)
    # (B, H*W, 3) rows of pixels (a view for channels_last), times M^T, plus the offset.
    pixels = x.permute(0, 2, 3, 1).reshape(b, h * w, n_ch)
    y = torch.baddbmm(offset, pixels, M.transpose(1, 2)).view(b, h, w, n_ch).permute(0, 3, 1, 2)
    if cfg.blur_prob > 0 and cfg.blur_sigma_max > 0:
        y = _random_blur(y, cfg, generator)
    return y.clamp_(0.0, 1.0)


def _random_blur(x: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator) -> torch.Tensor:
    """Separable Gaussian blur of the images drawn with probability blur_prob (the others untouched)."""
    b, c, h, w = x.shape
    radius = max(1, math.ceil(2 * cfg.blur_sigma_max))
    sigma = 0.1 + torch.rand(b, generator=generator, device=x.device) * max(cfg.blur_sigma_max - 0.1, 0.0)
    apply = torch.rand(b, generator=generator, device=x.device) < cfg.blur_prob
    idx = apply.nonzero().squeeze(1)
    if len(idx) == 0:
        return x
    n = len(idx)
    offsets = torch.arange(-radius, radius + 1, device=x.device, dtype=x.dtype)
    k = torch.exp(-0.5 * (offsets / sigma[idx, None]) ** 2)
    k = (k / k.sum(1, keepdim=True)).repeat_interleave(c, 0)  # one kernel per image channel
    y = torch.nn.functional.pad(x[idx].reshape(1, n * c, h, w), (radius, radius, radius, radius), mode="reflect")
    y = torch.nn.functional.conv2d(y, k.view(n * c, 1, 1, -1), groups=n * c)
    y = torch.nn.functional.conv2d(y, k.view(n * c, 1, -1, 1), groups=n * c)
    x[idx] = y.view(n, c, h, w)  # x is the caller's fresh jittered batch
    return x


# --- training streams --------------------------------------------------------------------------------------

@dataclass
class Batch:
    images: torch.Tensor  # uint8 (B, S, S, 3), cropped
    R_B33: torch.Tensor  # float32, rotation of T_world_cam
    t_B3: torch.Tensor  # float32, camera centre in the world (metres)


def _poses_to_tensors(T_B44: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    T = torch.as_tensor(np.asarray(T_B44), dtype=torch.float32)
    return T[:, :3, :3].contiguous(), T[:, :3, 3].contiguous()


FRAGMENT_MAX = 0.01  # a landmark under 1 % of the pixels is a "fragment" (benchmarks/ceiling_breakdown.py)


class SceneStream:
    """Endless batches of a synthetic scene at fresh random poses (one numpy generator per rank)."""

    def __init__(self, scene, cfg: ModelConfig, batch_size: int, *, seed: int, rank: int = 0,
                 crop_generator: torch.Generator | None = None, ambiguous_fraction: float = 0.0,
                 fragment_fraction: float = 0.0):
        if (ambiguous_fraction > 0 or fragment_fraction > 0) and not hasattr(scene, "landmark_fraction"):
            raise InputError(f"ambiguous_fraction / fragment_fraction: the {scene.name} scene has no landmarks; "
                             f"use 0")
        self.scene, self.cfg, self.batch_size = scene, cfg, batch_size
        self.rng = np.random.default_rng([seed, rank])
        self.crop_generator = crop_generator
        self.ambiguous_fraction, self.fragment_fraction = ambiguous_fraction, fragment_fraction

    def _redraw_until(self, T: np.ndarray, accept) -> np.ndarray:
        for _ in range(1000):  # a scene without such views keeps its last draw
            if accept(self.scene.landmark_fraction(T)):
                break
            T = self.scene.sample_poses(1, self.rng)[0]
        return T

    def next_batch(self) -> Batch:
        poses = self.scene.sample_poses(self.batch_size, self.rng)
        if self.ambiguous_fraction > 0 or self.fragment_fraction > 0:
            # Each slot, with these probabilities, is redrawn until it shows no landmark (a multimodal view) or
            # only a fragment of one (under FRAGMENT_MAX of the pixels); the rest stay uniform. This conditions
            # on the image, so p(pose | image) stays the scene's own.
            u = self.rng.random(self.batch_size)
            for i in range(self.batch_size):
                if u[i] < self.ambiguous_fraction:
                    poses[i] = self._redraw_until(poses[i], lambda a: a == 0.0)
                elif u[i] < self.ambiguous_fraction + self.fragment_fraction:
                    poses[i] = self._redraw_until(poses[i], lambda a: 0.0 < a < FRAGMENT_MAX)
        images = [self.scene.render(T) for T in poses]
        return Batch(images_to_batch(images, self.cfg, crop_generator=self.crop_generator,
                                     where=f"{self.scene.name} render"), *_poses_to_tensors(poses))

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]


class FrameDataset(torch.utils.data.Dataset):
    """Frames of one or more sequences as (image resized to the shortest edge, T_world_cam), decoded once."""

    def __init__(self, sequences: list[Sequence], resize_size: int, cache_bytes: int = 2 << 30):
        self.sequences = sequences
        self.index = [(s, i) for s, seq in enumerate(sequences) for i in range(len(seq))]
        self.resize_size = resize_size
        self.cache: dict[int, np.ndarray] = {}
        self.cache_left = cache_bytes
        self.poses_N44 = np.concatenate([np.asarray(seq.poses_N44).reshape(-1, 4, 4) for seq in sequences])

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        image = self.cache.get(k)
        if image is None:
            s, i = self.index[k]
            seq = self.sequences[s]
            image = resize_shortest(check_image(seq[i].image, f"{seq.name} frame {i}"), self.resize_size)
            if image.nbytes <= self.cache_left:
                self.cache[k] = image
                self.cache_left -= image.nbytes
        return image, self.poses_N44[k]


class SequenceStream:
    """Batches drawn epoch by epoch through a DistributedSampler (each rank sees its own share)."""

    def __init__(self, sequences: list[Sequence], cfg: ModelConfig, batch_size: int, *, seed: int,
                 rank: int = 0, world_size: int = 1, crop_generator: torch.Generator | None = None):
        self.dataset = FrameDataset(sequences, cfg.resize_size)
        if len(self.dataset) < batch_size * world_size:
            raise InputError(f"{', '.join(s.name for s in sequences)}: {len(self.dataset)} frames are fewer "
                             f"than one batch ({batch_size} x {world_size} processes)")
        self.cfg, self.batch_size = cfg, batch_size
        self.sampler = torch.utils.data.DistributedSampler(self.dataset, num_replicas=world_size, rank=rank,
                                                           shuffle=True, seed=seed, drop_last=True)
        self.crop_generator = crop_generator
        self.epoch, self.position = 0, 0
        self._order: list[int] = []
        self._start_epoch()

    def _start_epoch(self) -> None:
        self.sampler.set_epoch(self.epoch)
        self._order = list(self.sampler)

    def next_batch(self) -> Batch:
        if self.position + self.batch_size > len(self._order):
            self.epoch, self.position = self.epoch + 1, 0
            self._start_epoch()
        ids = self._order[self.position:self.position + self.batch_size]
        self.position += self.batch_size
        items = [self.dataset[k] for k in ids]
        images = images_to_batch([im for im, _ in items], self.cfg, crop_generator=self.crop_generator)
        return Batch(images, *_poses_to_tensors(np.stack([T for _, T in items])))

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "position": self.position}

    def load_state_dict(self, state: dict) -> None:
        self.epoch, self.position = int(state["epoch"]), int(state["position"])
        self._start_epoch()


def make_stream(specs: list[str], cfg: ModelConfig, batch_size: int, *, seed: int, rank: int = 0,
                world_size: int = 1, crop_generator: torch.Generator | None = None,
                ambiguous_fraction: float = 0.0, fragment_fraction: float = 0.0):
    """Training specs -> (stream, normalisation). One synthetic scene, or one or more sequences."""
    if not specs:
        raise InputError("no training data given (--data)")
    if any(is_synthetic(s) for s in specs):
        if len(specs) != 1:
            raise InputError(f"a synthetic scene trains alone; got {len(specs)} data specs: {', '.join(specs)}")
        scene = open_scene(specs[0])
        stream = SceneStream(scene, cfg, batch_size, seed=seed, rank=rank, crop_generator=crop_generator,
                             ambiguous_fraction=ambiguous_fraction, fragment_fraction=fragment_fraction)
        return stream, PoseNormalization.from_bounds(scene.bounds_lo_3, scene.bounds_hi_3)
    if ambiguous_fraction > 0 or fragment_fraction > 0:
        raise InputError(f"ambiguous_fraction / fragment_fraction: only for a synthetic scene; use 0 with "
                         f"{', '.join(specs)}")
    sequences = [open_data(s) for s in specs]
    for spec, seq in zip(specs, sequences, strict=True):
        if len(seq) == 0:
            raise InputError(f"{spec}: the dataset has no frames")
    stream = SequenceStream(sequences, cfg, batch_size, seed=seed, rank=rank, world_size=world_size,
                            crop_generator=crop_generator)
    return stream, PoseNormalization.from_positions(stream.dataset.poses_N44[:, :3, 3])


class Prefetcher:
    """Makes the next batch of a stream in a background thread while the caller trains on the current one.

    Why: on the CPU, rendering or decoding a batch (about 13 ms at batch 32, 128 px: cv2 warps and numpy, which
    release the GIL) and the training step (torch kernels, which release it too) can overlap instead of taking
    turns. The batches are exactly the stream's own, in order. ``state_dict()`` and ``generator_state(name)``
    give the stream's state and the given generators' states as they were right after the last batch handed
    out (not after the one being prepared), so a checkpoint resumes with the same batches.
    """

    def __init__(self, stream, generators: dict[str, torch.Generator] | None = None):
        self.stream = stream
        self.generators = dict(generators or {})
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reloc-prefetch")
        self._future = None
        self._snapshot = self._take()

    def _take(self) -> tuple[dict, dict]:
        return copy.deepcopy(self.stream.state_dict()), {k: g.get_state() for k, g in self.generators.items()}

    def _produce(self):
        batch = self.stream.next_batch()
        return batch, self._take()

    def next_batch(self) -> Batch:
        if self._future is None:
            self._future = self._pool.submit(self._produce)
        batch, self._snapshot = self._future.result()  # re-raises an error of the background thread here
        self._future = self._pool.submit(self._produce)
        return batch

    def state_dict(self) -> dict:
        return self._snapshot[0]

    def generator_state(self, name: str) -> torch.Tensor:
        return self._snapshot[1][name]

    def close(self) -> None:
        if self._future is not None:
            self._future.cancel()
            try:
                self._future.result()
            except Exception:  # noqa: BLE001 - the batch being prepared is discarded, so is its error
                pass
            self._future = None
        self._pool.shutdown(wait=True)
