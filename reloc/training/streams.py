"""Training batches: photometric augmentation and the streams of scenes and sequences.

View synthesis (``TrainConfig.synthesis``, reloc.training.synthesis) is for recorded sequences: each drawn frame
is, with probability ``fraction``, replaced by a view warped to a pose near its own (from its own generator). A
synthetic scene renders any pose exactly and training draws fresh poses every batch, so there it is refused rather
than silently ignored.

A stream makes no generator of its own: ``make_stream`` makes them in the run's registry (reloc.training.rng), which
saves and restores them with the run's other generators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from reloc.config import AugmentConfig, ModelConfig, SynthesisConfig
from reloc.data import (
    check_image,
    images_to_batch,
    is_synthetic,
    open_data,
    open_scene,
    require_ground_truth,
)
from reloc.errors import InputError
from reloc.models.base import PoseNormalization
from reloc.training.rng import RngRegistry
from reloc.training.synthesis import resize_frame, synthesize
from sequences.base import Sequence


def augment(x: torch.Tensor, cfg: AugmentConfig, generator: torch.Generator) -> torch.Tensor:
    """Photometric jitter and Gaussian blur on a float batch (B, 3, H, W) in [0, 1], all vectorised.

    Per image: brightness b and channel gains g (x_c -> b g_c x_c), contrast c (blend towards the image mean),
    saturation s (blend towards grey, weights w = 0.299, 0.587, 0.114), then a blur for a random subset, then
    a clamp to [0, 1]. The jitter steps are all affine in the pixel values, so they compose into ONE 3 x 3
    matrix and offset per image,

        y_i = c (s b g_i x_i + (1 - s) sum_j w_j b g_j x_j) + (1 - c) m,   m = mean over c, h, w of b g_c x_c,

    applied in one batched matmul over the channels (channels_last input needs no copy): one pass over the
    pixels instead of ten (the step-by-step version was a noticeable share of a training step at batch 32, 128 px).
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


class SceneStream:
    """Endless batches of a synthetic scene at fresh random poses, drawn from ``rng`` (one per rank)."""

    def __init__(self, scene, cfg: ModelConfig, batch_size: int, *, rng: np.random.Generator,
                 crop_generator: torch.Generator | None = None, ambiguous_fraction: float = 0.0):
        if ambiguous_fraction > 0 and not hasattr(scene, "landmark_fraction"):
            raise InputError(f"ambiguous_fraction: the {scene.name} scene has no landmarks; use 0")
        self.scene, self.cfg, self.batch_size = scene, cfg, batch_size
        self.rng = rng
        self.crop_generator = crop_generator
        self.ambiguous_fraction = ambiguous_fraction

    def _redraw_until(self, T: np.ndarray, accept) -> np.ndarray:
        for _ in range(1000):  # a scene without such views keeps its last draw
            if accept(self.scene.landmark_fraction(T)):
                break
            T = self.scene.sample_poses(1, self.rng)[0]
        return T

    def next_batch(self) -> Batch:
        poses = self.scene.sample_poses(self.batch_size, self.rng)
        if self.ambiguous_fraction > 0:
            # Each slot, with this probability, is redrawn until it shows no landmark (a multimodal view); the
            # rest stay uniform. This conditions on the image, so p(pose | image) stays the scene's own.
            u = self.rng.random(self.batch_size)
            for i in range(self.batch_size):
                if u[i] < self.ambiguous_fraction:
                    poses[i] = self._redraw_until(poses[i], lambda a: a == 0.0)
        images = [self.scene.render(T) for T in poses]
        return Batch(images_to_batch(images, self.cfg, crop_generator=self.crop_generator,
                                     where=f"{self.scene.name} render"), *_poses_to_tensors(poses))


@dataclass
class CachedFrame:
    image: np.ndarray  # uint8 (h, w, 3), resized to the shortest edge
    K_33: np.ndarray  # calibration of that resized image
    depth_m: np.ndarray | None  # float32 (h, w) resized by nearest neighbour, when kept; None otherwise


class FrameDataset(torch.utils.data.Dataset):
    """Frames of one or more sequences as (image resized to the shortest edge, T_world_cam), decoded once.

    ``keep_depth``: also keep each frame's depth at the image's new size (``frame(k).depth_m``; None where the
    frame has none), for view synthesis.
    """

    def __init__(self, sequences: list[Sequence], resize_size: int, cache_bytes: int = 2 << 30, *,
                 keep_depth: bool = False):
        self.sequences = sequences
        self.index = [(s, i) for s, seq in enumerate(sequences) for i in range(len(seq))]
        self.resize_size = resize_size
        self.keep_depth = keep_depth
        self.cache: dict[int, CachedFrame] = {}
        self.cache_left = cache_bytes
        self.poses_N44 = np.concatenate([np.asarray(seq.poses_N44).reshape(-1, 4, 4) for seq in sequences])

    def __len__(self) -> int:
        return len(self.index)

    def frame(self, k: int) -> CachedFrame:
        cached = self.cache.get(k)
        if cached is not None:
            return cached
        s, i = self.index[k]
        seq = self.sequences[s]
        frame = seq[i]
        image, depth, K_33 = resize_frame(check_image(frame.image, f"{seq.name} frame {i}"),
                                          frame.depth_m if self.keep_depth else None, frame.intrinsics,
                                          self.resize_size)
        cached = CachedFrame(image, K_33, depth)
        size = image.nbytes + (0 if depth is None else depth.nbytes)
        if size <= self.cache_left:
            self.cache[k] = cached
            self.cache_left -= size
        return cached

    def __getitem__(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.frame(k).image, self.poses_N44[k]


class SequenceStream:
    """Batches drawn epoch by epoch through a DistributedSampler (each rank sees its own share).

    The order is the sampler's permutation of epoch ``epoch`` (a function of ``seed`` and the epoch), so the
    stream's state (``state_dict``) is its place in that order; a run registers the stream as a random source.
    ``synthesis`` (mode not "off"): each drawn frame is replaced, with probability ``synthesis.fraction``, by a view
    synthesised at a nearby pose (reloc.training.synthesis.synthesize; a rejected view keeps the frame), drawn from
    ``synthesis_rng``.
    """

    def __init__(self, sequences: list[Sequence], cfg: ModelConfig, batch_size: int, *, seed: int,
                 rank: int = 0, world_size: int = 1, crop_generator: torch.Generator | None = None,
                 synthesis: SynthesisConfig | None = None, synthesis_rng: np.random.Generator | None = None):
        self.synthesis = synthesis if synthesis is not None and synthesis.mode != "off" else None
        if self.synthesis is not None and synthesis_rng is None:
            raise ValueError("view synthesis draws from synthesis_rng; none given")
        needs_depth = self.synthesis is not None and self.synthesis.mode == "depth"
        self.dataset = FrameDataset(sequences, cfg.resize_size, keep_depth=needs_depth)
        if len(self.dataset) < batch_size * world_size:
            raise InputError(f"{', '.join(s.name for s in sequences)}: {len(self.dataset)} frames are fewer "
                             f"than one batch ({batch_size} x {world_size} processes)")
        if needs_depth:
            self._require_depth()
        self.cfg, self.batch_size = cfg, batch_size
        self.sampler = torch.utils.data.DistributedSampler(self.dataset, num_replicas=world_size, rank=rank,
                                                           shuffle=True, seed=seed, drop_last=True)
        self.crop_generator = crop_generator
        self.synthesis_rng = synthesis_rng if self.synthesis is not None else None
        self.epoch, self.position = 0, 0
        self._order: list[int] = []
        self._start_epoch()

    def _require_depth(self) -> None:
        """Refuse, before training, a sequence whose first frame has no depth (a frame of it without depth later
        only keeps its recorded view)."""
        start = 0
        for seq in self.dataset.sequences:
            if self.dataset.frame(start).depth_m is None:
                raise InputError(f"train config [synthesis.mode]: mode depth needs depth images, and {seq.name} "
                                 f"({seq.format}) has no depth (frame 0 has none); use mode rotation or off")
            start += len(seq)

    def _start_epoch(self) -> None:
        self.sampler.set_epoch(self.epoch)
        self._order = list(self.sampler)

    def _item(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``k``'s image and pose, or (with synthesis) those of a view near it."""
        image, T_world_cam = self.dataset[k]
        if self.synthesis is None or self.synthesis_rng.random() >= self.synthesis.fraction:
            return image, T_world_cam
        frame = self.dataset.frame(k)
        view = synthesize(frame.image, frame.depth_m, frame.K_33, self.synthesis, self.synthesis_rng)
        if view is None:
            return image, T_world_cam
        return view.image, T_world_cam @ view.T_src_new

    def next_batch(self) -> Batch:
        if self.position + self.batch_size > len(self._order):
            self.epoch, self.position = self.epoch + 1, 0
            self._start_epoch()
        ids = self._order[self.position:self.position + self.batch_size]
        self.position += self.batch_size
        items = [self._item(k) for k in ids]
        images = images_to_batch([im for im, _ in items], self.cfg, crop_generator=self.crop_generator)
        return Batch(images, *_poses_to_tensors(np.stack([T for _, T in items])))

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "position": self.position}

    def load_state_dict(self, state: dict) -> None:
        self.epoch, self.position = int(state["epoch"]), int(state["position"])
        self._start_epoch()


def make_stream(specs: list[str], cfg: ModelConfig, batch_size: int, rngs: RngRegistry, *, source: str = "data",
                shared_seed: bool = True, world_size: int = 1, crop_generator: torch.Generator | None = None,
                ambiguous_fraction: float = 0.0, synthesis: SynthesisConfig | None = None):
    """Training specs -> (stream, normalisation). One synthetic scene, or one or more sequences (``synthesis``: see
    SequenceStream).

    Its randomness is made in ``rngs`` as ``source``, seeded by ``rngs.derive(source, shared=shared_seed)``: a
    scene's pose generator (that seed with the rank mixed in), or a sequence stream itself (its place in the
    sampler's order; a shared seed gives every rank the same permutation to take its share of), plus, with view
    synthesis, the generator "synthesis"."""
    if not specs:
        raise InputError("no training data given (--data)")
    if any(is_synthetic(s) for s in specs):
        if len(specs) != 1:
            raise InputError(f"a synthetic scene trains alone; got {len(specs)} data specs: {', '.join(specs)}")
        if synthesis is not None and synthesis.mode != "off":
            raise InputError(f"train config [synthesis.mode]: {specs[0]} renders every pose exactly and training "
                             f"draws fresh poses every batch; view synthesis is for recorded sequences: use off")
        scene = open_scene(specs[0])
        rng = rngs.numpy(source, entropy=[rngs.derive(source, shared=shared_seed), rngs.rank])
        stream = SceneStream(scene, cfg, batch_size, rng=rng, crop_generator=crop_generator,
                             ambiguous_fraction=ambiguous_fraction)
        return stream, PoseNormalization.from_bounds(scene.bounds_lo_3, scene.bounds_hi_3)
    if ambiguous_fraction > 0:
        raise InputError(f"ambiguous_fraction: only for a synthetic scene; use 0 with "
                         f"{', '.join(specs)}")
    sequences = [require_ground_truth(open_data(s), s, "training") for s in specs]
    for spec, seq in zip(specs, sequences, strict=True):
        if len(seq) == 0:
            raise InputError(f"{spec}: the dataset has no frames")
    synthesis_rng = rngs.numpy("synthesis") if synthesis is not None and synthesis.mode != "off" else None
    stream = SequenceStream(sequences, cfg, batch_size, seed=rngs.derive(source, shared=shared_seed), rank=rngs.rank,
                            world_size=world_size, crop_generator=crop_generator, synthesis=synthesis,
                            synthesis_rng=synthesis_rng)
    rngs.source(source, stream)
    return stream, PoseNormalization.from_positions(stream.dataset.poses_N44[:, :3, 3])
