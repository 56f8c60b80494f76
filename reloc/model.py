"""Pose posteriors p(y | x): the interface every method implements, and the CVAE of Zangeneh et al.

A :class:`PosePosterior` maps images (float, [0, 1], (B, 3, H, W)) to samples of ``T_world_cam``:
``sample(images, n) -> (R_BN33, t_BN3)`` in world units, and its ``forward`` is the training loss (so
DistributedDataParallel can wrap it). Baselines (direct regression, mixture density, winner-takes-all) plug
in by subclassing it and registering under a method name with :func:`register_method`.

Translations are learned in a normalised scene frame, ``t_n = (t - center) / scale`` with ``center`` the
middle of the training positions' bounding box and ``scale`` its largest half-extent: positions then lie in
[-1, 1], the rotation term ||R_hat - R||_F lies in [0, 2 sqrt 2], and one ``lambda_t`` serves every scene.
The normalisation is fixed at construction (from the training set) and saved in the checkpoint.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .config import ModelConfig, TrainConfig
from .errors import CheckpointError, InputError
from .resnet import FeatureExtractor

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
        cfg.validate()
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

    def refine(self, feats_BF: torch.Tensor, R_BN33: torch.Tensor, t_n_BN3: torch.Tensor, steps: int,
               temperature: float, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent refinement of samples (see CVAEPosePosterior.refine); only a CVAE has the encoder it needs."""
        raise InputError(f"latent refinement needs a cvae checkpoint; this one is {self.method!r}")

    def pose_log_likelihood(self, feats_1F: torch.Tensor, R_N33: torch.Tensor, t_n_N3: torch.Tensor, *,
                            samples: int, temperature: float, cfg: TrainConfig,
                            generator: torch.Generator | None = None) -> torch.Tensor:
        """The model's own log p(pose | image) (see CVAEPosePosterior); only a CVAE has the encoder it needs."""
        raise InputError(f"the CVAE's own likelihood needs a cvae checkpoint; this one is {self.method!r}")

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


def register_method(cls: type[PosePosterior]) -> type[PosePosterior]:
    METHODS[cls.method] = cls
    return cls


def build_model(method: str, cfg: ModelConfig, normalization: PoseNormalization) -> PosePosterior:
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(sorted(METHODS))}")
    return METHODS[method](cfg, normalization)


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


# --- the CVAE ----------------------------------------------------------------------------------------------

def kl_to_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag(exp(logvar))) || N(0, I)) per row, summed over the latent dimensions."""
    return kl_per_dim(mu, logvar).sum(-1)


def kl_per_dim(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag(exp(logvar))) || N(0, I)) of every latent dimension separately (same shape as mu)."""
    return 0.5 * (mu.square() + logvar.exp() - logvar - 1.0)


def kl_penalty(kl_Bd: torch.Tensor, free_nats_per_dim: float = 0.0) -> torch.Tensor:
    """The KL term of the loss from per-dimension KLs (B, d): sum over d of max(free_nats_per_dim, batch mean).

    With ``free_nats_per_dim`` 0 this is the plain batch-mean KL (the paper's loss). A positive value is the
    "free bits" of Kingma et al. 2016 (IAF paper, section 4): the first nats of every dimension cost nothing,
    so z can carry the few nats that name one of several identical-looking modes even at a beta high enough
    to stop it from carrying the whole pose (the decoder then has to read the fine pose from the image).
    """
    kl_d = kl_Bd.mean(0)
    return kl_d.clamp(min=free_nats_per_dim).sum() if free_nats_per_dim > 0 else kl_d.sum()


@register_method
class CVAEPosePosterior(PosePosterior):
    """Decoder f(z, x): features -> Linear+ReLU(64), z -> Linear+ReLU(64), added, 5 x Linear(128)+ReLU, 9 out
    (3 translation + 6-D rotation). Encoder q(z | y), training only: 9-D pose -> 5 x Linear(128)+ReLU ->
    (mu, log sigma^2)."""

    method = "cvae"

    def __init__(self, cfg: ModelConfig, normalization: PoseNormalization):
        super().__init__(cfg, normalization)
        e, h = cfg.embed_dim, cfg.hidden_dim
        self.image_embed = relu_linear(self.features.out_dim, e)
        self.latent_embed = relu_linear(cfg.latent_dim, e)
        self.decoder = mlp(e, h, cfg.decoder_depth, decoder_outputs(cfg))
        if cfg.encoder_input == "pose+image":
            self.encoder_image_embed = relu_linear(self.features.out_dim, e)
            self.encoder = mlp(9 + e, h, cfg.encoder_depth, 2 * cfg.latent_dim)
        else:
            self.encoder = mlp(9, h, cfg.encoder_depth, 2 * cfg.latent_dim)
        self.critic_image_embed = self.critic = None
        if cfg.critic_depth > 0:  # built last, so the layers above draw the same initial weights with or without it
            self.critic_image_embed = relu_linear(self.features.out_dim, e)
            self.critic = mlp(9 * (1 + 2 * CRITIC_FREQUENCIES) + e, h, cfg.critic_depth, 1)

    def decode(self, feats_BF: torch.Tensor, z_BMd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features (B, F) and latents (B, M, d) -> R (B, M, 3, 3), normalised t (B, M, 3).

        The output layer gives the translation, then the 6-D rotation; with ``translation_head``
        "world+camera" three more numbers b follow and t = a + R b. Why that option: in a repetitive scene the
        image fixes where the camera is relative to what it sees, in the camera's own frame (b), and the latent
        picks which of the identical-looking places it is (a, and the rotation). A camera turned by a symmetry
        of the scene (half a turn on the ceiling) has its offset b turned with it; the paper's world-frame
        output has to learn that product of a z-dependent rotation and an image-dependent offset in its ReLU
        layers, and on the ceiling's views without a landmark it had not after 10 500 steps (held-out
        reconstruction from q(z | x, y) 0.39 m median error, against 0.07-0.09 m for views with a landmark;
        benchmarks/ceiling_misses.py).
        """
        hidden = self.image_embed(feats_BF).unsqueeze(1) + self.latent_embed(z_BMd.to(feats_BF.dtype))
        return pose_from_output(self.decoder(hidden))

    def encode(self, R_B33: torch.Tensor, t_n_B3: torch.Tensor, feats_BF: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """q(z | y) (the paper), or q(z | x, y) with ``encoder_input`` "pose+image": poses (..., 3, 3), (..., 3)
        and, for the latter, image features (B, F) broadcast over the poses' middle axes (or (..., F)).

        Why the image variant: q(z | y) sees only the pose, so it gives every copy of a look-alike view its own
        region of latent space, including the copies where THIS image could not be seen (a landmark would be in
        view there). The decoder is never trained on those regions for this image, and prior draws that land
        in them decode to poses off every true mode. q(z | x, y) can share the prior among the image's own
        true modes only, which is the CVAE of Sohn et al. (2015) with a fixed N(0, I) prior.
        """
        y = torch.cat([t_n_B3, matrix_to_rotation_6d(R_B33)], -1)
        if self.config.encoder_input == "pose+image":
            if feats_BF is None:
                raise InputError("this CVAE's encoder q(z | x, y) needs the image features")
            f = self.encoder_image_embed(feats_BF.to(y.dtype))
            while f.dim() < y.dim():
                f = f.unsqueeze(1)
            y = torch.cat([y, f.expand(*y.shape[:-1], f.shape[-1])], -1)
        mu, logvar = self.encoder(y).chunk(2, dim=-1)
        return mu, logvar.clamp(-30.0, 20.0)  # keeps exp() finite; never active in normal training

    def critic_context(self, feats_BF: torch.Tensor) -> torch.Tensor:
        """What the importance critic knows of each image (B, E): its own Linear+ReLU of the detached features,
        computed once per image for all the poses it scores."""
        if self.critic is None:
            raise InputError("this checkpoint has no importance critic (model.critic_depth is 0)")
        return self.critic_image_embed(feats_BF.detach().float())

    def critic_logits(self, context_BC: torch.Tensor, R_BK33: torch.Tensor, t_n_BK3: torch.Tensor) -> torch.Tensor:
        """The importance critic's logits s(x, y) (B, K) for K poses of each of B images (``critic_context``).

        Trained by InfoNCE (``critic_loss``): among the true pose and K prior samples of the CVAE for the same
        image, the softmax of s should pick the true one. The optimal critic is s(x, y) = log p(y | x) / q(y | x)
        + c(x) (Oord et al. 2018, sec. 2.2; Ma & Collins 2018), with q the CVAE's distribution of prior samples,
        so resampling prior samples in proportion to exp(s) is sampling-importance-resampling towards p(y | x)
        without knowing q's density (which a CVAE does not give). What it corrects on the ceiling: on a view
        with no landmark in sight most prior draws land between the symmetric copies or on copies where a
        landmark would be in view (benchmarks/ceiling_misses.py); the critic, which sees the pose, learns that
        those are never the true one for such an image.
        """
        y = positional_encoding(torch.cat([t_n_BK3, matrix_to_rotation_6d(R_BK33)], -1).float(), CRITIC_FREQUENCIES)
        c = context_BC.unsqueeze(1)
        return self.critic(torch.cat([y, c.expand(-1, y.shape[1], -1)], -1)).squeeze(-1)

    def sample_from_features(self, feats_BF, n, generator=None):
        z = torch.randn(feats_BF.shape[0], n, self.config.latent_dim, device=feats_BF.device,
                        generator=generator)
        return self.decode(feats_BF.float(), z)

    def refine(self, feats_BF, R_BN33, t_n_BN3, steps, temperature, generator=None):
        """``steps`` rounds of z ~ q(z | y) (its spread scaled by ``temperature``), then y = f(z, x).

        Sampling z from the N(0, I) prior reaches latents that training never decoded for this image: the
        encoder q(z | y) sees only the pose, so for a view with K true modes it trains K blobs of latent
        space, and a prior draw between them decodes to a blend of modes (on the ceiling's no-landmark
        views, 80-90 % of plain samples lie off every mode). Passing each sample back through the encoder
        and decoding again is the Markov chain of Rezende et al. (2014, sec. 5) for a VAE's missing data:
        it moves the latents into the regions training filled. ``temperature`` 1 is that chain; lower
        values sharpen the modes, 0 iterates the encoder's mean.
        """
        R, t_n = R_BN33, t_n_BN3
        for _ in range(steps):
            mu, logvar = self.encode(R, t_n, feats_BF)
            z = mu
            if temperature > 0:
                eps = torch.randn(mu.shape, device=mu.device, dtype=mu.dtype, generator=generator)
                z = mu + temperature * (0.5 * logvar).exp() * eps
            R, t_n = self.decode(feats_BF, z)
        return R, t_n

    def pose_log_likelihood(self, feats_1F, R_N33, t_n_N3, *, samples, temperature, cfg, generator=None):
        """Importance-sampling estimate of log p(y | x) for N poses y of ONE image x (features (1, F)):

            log p(y | x) ~ log (1/S) sum_s p(y | z_s, x) p(z_s) / q(z_s | y),   z_s ~ q(z | y),

        with the decoder likelihood the training loss implies, p(y | z, x) ∝ exp(-d_pose(f(z, x), y) / T)
        (``pose_distance`` with the weights of ``cfg``, the training config; T = ``temperature``, T = 1 is the
        loss itself), up to a constant shared by every pose of the image. Unlike a density estimate of prior
        samples, it scores a pose where the prior draws happen to miss it: the encoder names that pose's own
        region of latent space, and the decoder says whether the image supports it.
        Cost: N encoder and N * S decoder rows (S = 1: ~6 ms for N = 2000 on 2 CPU threads).
        """
        mu, logvar = self.encode(R_N33, t_n_N3, feats_1F)  # encode broadcasts the one image over the poses
        N, d = mu.shape
        eps = torch.randn(N, samples, d, device=mu.device, dtype=mu.dtype, generator=generator)
        z = mu.unsqueeze(1) + (0.5 * logvar).exp().unsqueeze(1) * eps
        R_hat, t_hat = self.decode(feats_1F.float(), z.reshape(1, N * samples, d))
        dist, _, _ = pose_distance(R_hat.reshape(N, samples, 3, 3), t_hat.reshape(N, samples, 3), R_N33, t_n_N3, cfg)
        # log p(z) - log q(z | y) for z = mu + sigma eps; the (2 pi)^(-d/2) factors cancel.
        log_ratio = -0.5 * z.square().sum(-1) + 0.5 * eps.square().sum(-1) + 0.5 * logvar.sum(-1, keepdim=True)
        return torch.logsumexp(log_ratio - dist / temperature, dim=1) - math.log(samples)

    def forward(self, images, R_B33, t_B3, *, step, cfg, generator=None, critic_generator=None):
        t_n = self.normalize_t(t_B3)
        feats = self.features(images)
        mu, logvar = self.encode(R_B33, t_n, feats)
        eps = torch.randn(mu.shape[0], cfg.latent_samples, mu.shape[1], device=mu.device, generator=generator)
        z = mu.unsqueeze(1) + (0.5 * logvar).exp().unsqueeze(1) * eps  # reparameterised z ~ q(z | y)
        R_hat, t_hat = self.decode(feats, z)
        _, rot_BM, trans_BM = pose_distance(R_hat, t_hat, R_B33, t_n, cfg)
        rot, trans = rot_BM.mean(), trans_BM.mean()  # Frobenius and Euclidean, mean over B and M
        kl_Bd = kl_per_dim(mu, logvar)
        kl = kl_Bd.sum(-1).mean()
        beta = cfg.beta_at(step)
        loss = beta * kl_penalty(kl_Bd, cfg.kl_free_nats_per_dim) + cfg.lambda_r * rot + cfg.lambda_t * trans
        terms = {"kl": kl.detach(), "rot": rot.detach(), "trans": trans.detach(),
                 "beta": torch.tensor(beta)}
        if cfg.prior_wta_weight > 0:  # see TrainConfig.prior_wta_weight
            z_prior = torch.randn(mu.shape[0], cfg.prior_wta_samples, mu.shape[1], device=mu.device,
                                  generator=generator)
            d, _, _ = pose_distance(*self.decode(feats, z_prior), R_B33, t_n, cfg)  # (B, K)
            wta = d.min(dim=1).values.mean()
            loss = loss + cfg.prior_wta_weight * wta
            terms["wta"] = wta.detach()
        if self.critic is not None and cfg.critic_weight > 0:
            critic = self.critic_loss(feats.detach(), R_B33, t_n, cfg.critic_negatives, critic_generator,
                                      cfg.critic_jitter_t, cfg.critic_jitter_deg)
            loss = loss + cfg.critic_weight * critic
            terms["critic"] = critic.detach()
        return loss, terms

    def critic_loss(self, feats_BF: torch.Tensor, R_B33: torch.Tensor, t_n_B3: torch.Tensor, negatives: int,
                    generator: torch.Generator | None = None, jitter_t: float = 0.0, jitter_deg: float = 0.0
                    ) -> torch.Tensor:
        """InfoNCE of the importance critic: the true pose (index 0) against ``negatives`` prior samples.

        The negatives are decoded without gradients and the features come detached, so this loss trains the
        critic's own layers only. ``generator`` draws the negatives' latents (its own stream in training) and
        the jitter: every candidate, true or decoded, is moved by Gaussian noise of ``jitter_t`` (normalised
        units, per axis) and ``jitter_deg`` (rotation vector, per axis), so the critic compares poses at that
        resolution instead of telling an exact ground truth (zero tilt, exact height) from a decoded one.
        """
        with torch.no_grad():
            z = torch.randn(feats_BF.shape[0], negatives, self.config.latent_dim, device=feats_BF.device,
                            generator=generator)
            R_neg, t_neg = self.decode(feats_BF, z)
            R_all = torch.cat([R_B33.unsqueeze(1).to(R_neg.dtype), R_neg], 1)
            t_all = torch.cat([t_n_B3.unsqueeze(1).to(t_neg.dtype), t_neg], 1)
            if jitter_t > 0:
                t_all = t_all + jitter_t * torch.randn(t_all.shape, device=t_all.device, generator=generator)
            if jitter_deg > 0:
                w = math.radians(jitter_deg) * torch.randn(t_all.shape, device=t_all.device, generator=generator)
                R_all = R_all @ torch.linalg.matrix_exp(skew(w))
        logits = self.critic_logits(self.critic_context(feats_BF), R_all, t_all)
        return -torch.log_softmax(logits, dim=1)[:, 0].mean()

from . import baselines as _baselines  # noqa: E402,F401  (registers apr, mdn, wta; imports from this module)
