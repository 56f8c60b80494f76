"""The CVAE of Zangeneh et al. (IROS 2024) and its importance critic."""

from __future__ import annotations

import math

import torch

from reloc.config import ModelConfig
from reloc.errors import InputError
from reloc.models.base import (
    CRITIC_FREQUENCIES,
    PoseNormalization,
    PosePosterior,
    decoder_outputs,
    matrix_to_rotation_6d,
    mlp,
    pose_distance,
    pose_from_output,
    positional_encoding,
    relu_linear,
    skew,
)

# --- the CVAE ----------------------------------------------------------------------------------------------

def kl_to_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag(exp(logvar))) || N(0, I)) per row, summed over the latent dimensions."""
    return kl_per_dim(mu, logvar).sum(-1)


def kl_per_dim(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag(exp(logvar))) || N(0, I)) of every latent dimension separately (same shape as mu)."""
    return 0.5 * (mu.square() + logvar.exp() - logvar - 1.0)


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
        first = self.critic[0][0]  # the Linear over [encoded pose, context]
        n_pose = first.in_features - context_BC.shape[-1]
        # The context is the same for all K poses of an image: its share of the first layer, W_c c + b, is taken
        # once per image instead of K times over a concatenated input (the same sum; a third of the layer's
        # work: 5 % of sampling at importance x8, archive: realtime-bench).
        bias_B1H = torch.addmm(first.bias, context_BC, first.weight[:, n_pose:].T).unsqueeze(1)
        y = positional_encoding(torch.cat([t_n_BK3, matrix_to_rotation_6d(R_BK33)], -1).float(), CRITIC_FREQUENCIES)
        h = torch.nn.functional.linear(y, first.weight[:, :n_pose])
        h += bias_B1H
        return self.critic[1:](h.relu_()).squeeze(-1)

    def sample_from_features(self, feats_BF, n, generator=None):
        z = torch.randn(feats_BF.shape[0], n, self.config.latent_dim, device=feats_BF.device,
                        generator=generator)
        return self.decode(feats_BF.float(), z)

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
        loss = beta * kl_Bd.mean(0).sum() + cfg.lambda_r * rot + cfg.lambda_t * trans
        terms = {"kl": kl.detach(), "rot": rot.detach(), "trans": trans.detach(),
                 "beta": torch.tensor(beta)}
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
