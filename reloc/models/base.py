"""The interface every pose posterior p(y | x) implements, and the layers the methods share.

A :class:`PosePosterior` maps images (float, [0, 1], (B, 3, H, W)) to samples of ``T_world_cam``:
``sample(images, n) -> (R_BN33, t_BN3)`` in world units, and its ``forward`` is the training loss (so
DistributedDataParallel can wrap it). Baselines (direct regression, mixture density, winner-takes-all) plug
in by subclassing it; ``reloc.models.METHODS`` names them.

Translations are learned in a normalised scene frame, ``t_n = (t - center) / scale`` with ``center`` the
middle of the training positions' bounding box and ``scale`` its largest half-extent: positions then lie in
[-1, 1], the rotation term ||R_hat - R||_F lies in [0, 2 sqrt 2], and one ``lambda_t`` serves every scene.
The normalisation is fixed at construction (from the training set) and saved in the checkpoint.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from reloc.config import ModelConfig, TrainConfig
from reloc.errors import CheckpointError, InputError
from reloc.models.resnet import FeatureExtractor

MIN_SCALE_M = 0.1  # floor on the normalisation scale, so a tiny or degenerate training set stays well-posed


# --- rotations ---------------------------------------------------------------------------------------------

def rotation_6d_to_matrix(x6: torch.Tensor) -> torch.Tensor:
    """Zhou et al.'s 6-D representation (..., 6) -> rotation matrices (..., 3, 3) by Gram-Schmidt.

    The 6 numbers are the first two *columns* of R (a1 = x[..., :3], a2 = x[..., 3:]).
    """
    a1, a2 = x6[..., :3], x6[..., 3:]
    b1 = nn.functional.normalize(a1, dim=-1, eps=1e-8)
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)  # stacked as columns


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> their first two columns, concatenated (..., 6)."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


# --- translation normalisation -----------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseNormalization:
    center: tuple[float, float, float]  # metres, world frame
    scale: float  # metres per normalised unit

    @staticmethod
    def from_bounds(lo_3, hi_3) -> PoseNormalization:
        lo, hi = np.asarray(lo_3, dtype=float), np.asarray(hi_3, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InputError(f"pose bounds must be two finite 3-vectors, got {lo!r} and {hi!r}")
        center = (lo + hi) / 2
        scale = max(float(np.max(hi - lo)) / 2, MIN_SCALE_M)
        return PoseNormalization(tuple(float(c) for c in center), scale)

    @staticmethod
    def from_positions(t_N3: np.ndarray) -> PoseNormalization:
        t = np.asarray(t_N3, dtype=float).reshape(-1, 3)
        if len(t) == 0:
            raise InputError("cannot normalise translations of an empty training set")
        return PoseNormalization.from_bounds(t.min(0), t.max(0))

    def to_dict(self) -> dict:
        return {"center": list(self.center), "scale": self.scale}

    @staticmethod
    def from_dict(d: dict, where: str = "normalization") -> PoseNormalization:
        try:
            center = tuple(float(c) for c in d["center"])
            scale = float(d["scale"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{where}: expected {{center: [x, y, z], scale: s}}, got {d!r}") from exc
        if len(center) != 3 or not scale > 0:
            raise CheckpointError(f"{where}: expected a 3-vector center and a positive scale, got {d!r}")
        return PoseNormalization(center, scale)


# --- the interface -----------------------------------------------------------------------------------------

class PosePosterior(nn.Module):
    """Base class: a ResNet feature extractor plus a method-specific head over normalised poses.

    Subclasses implement ``sample_from_features`` (normalised translations) and ``forward`` (the training
    loss, returning ``(loss, terms)`` where ``terms`` maps names such as "rot" to detached scalars).
    """

    method: str = ""

    def __init__(self, cfg: ModelConfig, normalization: PoseNormalization):
        super().__init__()
        self.config = cfg
        self.normalization = normalization
        self.features = FeatureExtractor(cfg)
        # Not in the state dict: the checkpoint stores the normalisation as plain numbers beside it.
        self.register_buffer("t_center", torch.tensor(normalization.center, dtype=torch.float32), persistent=False)
        self.register_buffer("t_scale", torch.tensor(normalization.scale, dtype=torch.float32), persistent=False)

    def normalize_t(self, t_B3: torch.Tensor) -> torch.Tensor:
        return (t_B3 - self.t_center) / self.t_scale

    def denormalize_t(self, t_n: torch.Tensor) -> torch.Tensor:
        return t_n * self.t_scale + self.t_center

    @abstractmethod
    def sample_from_features(self, feats_BF: torch.Tensor, n: int, generator: torch.Generator | None = None
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, F) features -> (R_BN33, t_BN3) with translations in the *normalised* frame."""

    def sample(self, images: torch.Tensor, n: int, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Images (B, 3, H, W) in [0, 1] -> n posterior samples each: R_BN33, t_BN3 in world units."""
        R, t_n = self.sample_from_features(self.features(images), n, generator)
        return R, self.denormalize_t(t_n.float())

    @abstractmethod
    def forward(self, images: torch.Tensor, R_B33: torch.Tensor, t_B3: torch.Tensor, *, step: int,
                cfg: TrainConfig, generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Training loss for a batch with ground-truth world poses ``R_B33``, ``t_B3``."""


METHODS: dict[str, type[PosePosterior]] = {}



def relu_linear(in_dim: int, out_dim: int) -> nn.Sequential:
    """Linear + ReLU with He initialisation.

    PyTorch's default Linear init shrinks the activations' variance about threefold per ReLU layer, so a
    5-layer MLP starts with outputs ~100x less sensitive to its input and the CVAE spends its first
    hundreds of steps before the decoder "hears" z; He init keeps the variance (the paper does not say).
    """
    linear = nn.Linear(in_dim, out_dim)
    nn.init.kaiming_normal_(linear.weight, nonlinearity="relu")
    nn.init.zeros_(linear.bias)
    return nn.Sequential(linear, nn.ReLU(inplace=True))


def mlp(in_dim: int, hidden: int, depth: int, out_dim: int) -> nn.Sequential:
    """``depth`` x (Linear(hidden) + ReLU), then a linear output layer."""
    layers = [relu_linear(in_dim if i == 0 else hidden, hidden) for i in range(depth)]
    return nn.Sequential(*layers, nn.Linear(hidden if depth else in_dim, out_dim))


def decoder_outputs(cfg: ModelConfig) -> int:
    """Width of a decoder's output layer: translation (3, or 6 for "world+camera") and 6-D rotation."""
    return 12 if cfg.translation_head == "world+camera" else 9


def pose_from_output(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A decoder's output (..., 9 or 12) -> R (..., 3, 3), normalised t (..., 3) (see CVAEPosePosterior.decode)."""
    R = rotation_6d_to_matrix(out[..., 3:9])
    t = out[..., :3]
    if out.shape[-1] == 12:
        t = t + (R @ out[..., 9:12].unsqueeze(-1)).squeeze(-1)
    return R, t


def pose_distance(R_hat: torch.Tensor, t_hat: torch.Tensor, R: torch.Tensor, t_n: torch.Tensor, cfg
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """d_pose of hypotheses (B, K, 3, 3), (B, K, 3) against ground truth (B, 3, 3), normalised (B, 3).

    Returns (d, rot, trans), each (B, K): d = lambda_r rot + lambda_t trans.
    """
    rot = torch.linalg.matrix_norm(R_hat - R.unsqueeze(1))  # Frobenius
    trans = torch.linalg.vector_norm(t_hat - t_n.unsqueeze(1), dim=-1)
    return cfg.lambda_r * rot + cfg.lambda_t * trans, rot, trans


def skew(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> the cross-product matrices (..., 3, 3)."""
    zero = torch.zeros_like(w[..., 0])
    x, y, z = w.unbind(-1)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*w.shape[:-1], 3, 3)


CRITIC_FREQUENCIES = 6  # positional encoding of the critic's pose input: sin, cos of 2^k pi y, k = 0..5


def positional_encoding(y: torch.Tensor, frequencies: int) -> torch.Tensor:
    """y (..., D) -> (..., D (1 + 2 L)): y, then sin and cos of 2^k pi y for k < L (NeRF's encoding).

    Why the critic needs it: whether a pose fits an image of a repetitive scene is a periodic function of the
    position (one lattice period is 0.5 normalised units on the ceiling), which a ReLU MLP on the raw coordinates
    builds only from many pieces; the same bank of frequencies serves any scene (positions lie in [-1, 1]).
    """
    scales = torch.pi * 2.0 ** torch.arange(frequencies, device=y.device, dtype=y.dtype)
    angles = (y.unsqueeze(-1) * scales).flatten(-2)
    return torch.cat([y, torch.sin(angles), torch.cos(angles)], -1)
