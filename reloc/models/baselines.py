"""The baselines of the paper's Table I as pose posteriors behind the CVAE's interface.

Each is a :class:`reloc.models.base.PosePosterior` named in ``reloc.models.METHODS``, so ``reloc train --method
apr|mdn|wta``, checkpoints (the method name is stored), ``reloc.inference.sampling.sample``, ``reloc evaluate``,
``reloc localize`` and ``reloc kidnap`` treat them exactly as the CVAE:

- ``apr``: absolute pose regression, one pose per image (the PoseNet / MapNet family, "MN" in Table I).
- ``mdn``: a mixture density network trained winner-takes-all, after Deng et al.'s Bingham mixture ("BMDN") but
  with Gaussian rotations in the tangent space, not Bingham ones: named "Gaussian tangent-space mixture" in
  every table.
- ``wta``: a latent-sample decoder trained winners-take-all (Zangeneh et al. 2023, "VaPoR").

All three share the CVAE's feature extractor (``ModelConfig`` backbone and pooling), its translation
normalisation and its pose distance d_pose = lambda_r ||R_hat - R||_F + lambda_t ||t_hat - t||_2 with the
weights of ``TrainConfig``, so that a comparison at equal budget differs only in the posterior model.
Method hyperparameters that have no field in ``ModelConfig`` / ``TrainConfig`` (K, epsilon, alpha) are class
constants: set by the paper's experiments, not tuned per scene.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from reloc.models.base import (
    PosePosterior,
    decoder_outputs,
    mlp,
    pose_distance,
    relu_linear,
    rotation_6d_to_matrix,
    skew,
)
from reloc.models.cvae import CVAEPosePosterior

LOG_SIGMA_RANGE = (-7.0, 0.0)  # clamp on predicted log standard deviations (normalised units / radians)


# --- absolute pose regression ------------------------------------------------------------------------------

class APRPosePosterior(PosePosterior):
    """Absolute pose regression: image features -> one pose (a delta posterior).

    What it is: the single-pose regressors of PoseNet (Kendall et al.) and MapNet (Brahmbhatt et al., "MN" in
    the paper's Table I), the common form of absolute pose regression, included to show what a point
    estimate does among repetitive structure.

    What we chose: the CVAE's decoder with the latent branch removed, features -> Linear+ReLU(embed_dim) ->
    decoder_depth x Linear(hidden_dim)+ReLU -> 9 (3 translation + Zhou et al.'s 6-D rotation, Gram-Schmidt),
    so that its capacity matches the CVAE's; loss d_pose (the CVAE's reconstruction term, without a KL).
    MapNet's relative-pose terms between frames of a sequence and its log-quaternion parameterisation are
    left out: our training streams draw independent poses, and neither changes the point of the baseline,
    one pose per image. Because ||t_hat - t||_2 is not squared, an ambiguous image's optimum is the geometric
    median of its modes (for three modes on a line: the middle one) rather than their mean.

    Sampling returns the single prediction repeated n times: a delta posterior, so recall is 0 or 1 per
    image whatever gamma is, and the generator is not used.
    """

    method = "apr"

    def __init__(self, cfg, normalization):
        super().__init__(cfg, normalization)
        self.image_embed = relu_linear(self.features.out_dim, cfg.embed_dim)
        self.head = mlp(cfg.embed_dim, cfg.hidden_dim, cfg.decoder_depth, 9)

    def predict(self, feats_BF: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features (B, F) -> R (B, 3, 3), normalised t (B, 3)."""
        out = self.head(self.image_embed(feats_BF))
        return rotation_6d_to_matrix(out[..., 3:]), out[..., :3]

    def sample_from_features(self, feats_BF, n, generator=None):
        R, t_n = self.predict(feats_BF.float())
        b = feats_BF.shape[0]
        return (R.unsqueeze(1).expand(b, n, 3, 3).contiguous(), t_n.unsqueeze(1).expand(b, n, 3).contiguous())

    def forward(self, images, R_B33, t_B3, *, step, cfg, generator=None):
        R_hat, t_hat = self.predict(self.features(images))
        _, rot, trans = pose_distance(R_hat.unsqueeze(1), t_hat.unsqueeze(1), R_B33, self.normalize_t(t_B3), cfg)
        rot, trans = rot.mean(), trans.mean()
        loss = cfg.lambda_r * rot + cfg.lambda_t * trans
        return loss, {"rot": rot.detach(), "trans": trans.detach()}


# --- mixture density network -------------------------------------------------------------------------------

class MDNPosePosterior(PosePosterior):
    """Mixture density network over poses, trained winner-takes-all (after Deng et al.'s BMDN).

    What it is: Deng et al. (Deep Bingham Networks) predict K Gaussian-Bingham components per image (position
    Gaussian, orientation Bingham) and train them winner-takes-all, supervising mainly the component nearest
    the ground truth, so that components spread over the modes of an ambiguous image; the paper evaluates it
    with K = 10.

    What we chose:
    - Head: features -> Linear+ReLU(embed_dim) -> decoder_depth x Linear(hidden_dim)+ReLU (the trunk), then
      per component a translation (3), a 6-D rotation (6) and a mixture logit, and from the trunk's output
      detached, log sigma_t and log sigma_r (see :meth:`components`).
    - Means: relaxed winner-takes-all on d_pose (the relaxation of Rupprecht et al., 2017): the component
      with the smallest d_pose gets weight 1 - epsilon, every other epsilon / (K - 1), epsilon = 0.05. The
      small pull keeps components that never win near the data instead of stranded where the initialisation
      put them. Means follow d_pose, the CVAE's loss, so the comparison is about the model.
    - Mixture weights: cross-entropy of the logits towards the winner's index (the weights become each
      component's winning frequency: the posterior mass of its mode).
    - Spreads: translation is an isotropic Gaussian N(t_k, sigma_t^2 I) in the normalised frame; rotation an
      isotropic Gaussian in the tangent space, R = R_k exp([w]x), w ~ N(0, sigma_r^2 I) (instead of a Bingham:
      as concentrated and simpler to sample with a torch generator). Both sigmas are fit by the Gaussian
      negative log-likelihood of the winner's residual with the mean detached (the means are d_pose's job);
      the squared rotation angle is taken as ||R_k - R||_F^2 / 2 (= angle^2 - angle^4 / 12 + ..., and smooth
      where arccos is not).
    - Deng et al.'s second stage (fine-tuning on the full mixture likelihood) is left out: it needs a
      Bingham normaliser and the paper reports BMDN's weights as its weak point either way.

    Sampling: a component per sample from the mixture weights, then translation and rotation from its
    Gaussians, all drawn with the given generator.
    """

    method = "mdn"
    n_components = 10  # K, as the paper evaluates BMDN
    relaxed_epsilon = 0.05  # share of the WTA weight spread over the K - 1 losing components
    init_log_sigma = math.log(0.1)  # initial spreads: 0.1 normalised units, 0.1 rad

    def __init__(self, cfg, normalization):
        super().__init__(cfg, normalization)
        k, h = self.n_components, cfg.hidden_dim
        self.image_embed = relu_linear(self.features.out_dim, cfg.embed_dim)
        self.trunk = nn.Sequential(*[relu_linear(cfg.embed_dim if i == 0 else h, h) for i in range(cfg.decoder_depth)])
        width = h if cfg.decoder_depth else cfg.embed_dim
        self.pose_out = nn.Linear(width, k * 10)  # per component: translation, 6-D rotation, mixture logit
        self.spread_out = nn.Linear(width, k * 2)  # per component: log sigma_t, log sigma_r
        with torch.no_grad():  # start the spreads at a moderate width instead of e^0 = 1 (the whole scene)
            self.spread_out.bias.fill_(self.init_log_sigma)

    def components(self, feats_BF: torch.Tensor):
        """Features (B, F) -> R (B, K, 3, 3), normalised t (B, K, 3), logits (B, K), log sigma_t, log sigma_r
        (B, K) each.

        The spreads read the trunk's output detached: their likelihood, whose gradient grows as
        residual^2 / sigma^2, would otherwise jolt the layers the means share whenever a sharp component
        meets a far target.
        """
        hidden = self.trunk(self.image_embed(feats_BF))
        out = self.pose_out(hidden).unflatten(-1, (self.n_components, 10))
        log_sigma = self.spread_out(hidden.detach()).unflatten(-1, (self.n_components, 2)).clamp(*LOG_SIGMA_RANGE)
        return rotation_6d_to_matrix(out[..., 3:9]), out[..., :3], out[..., 9], log_sigma[..., 0], log_sigma[..., 1]

    def sample_from_features(self, feats_BF, n, generator=None):
        R_k, t_k, logits, log_st, log_sr = self.components(feats_BF.float())
        b, dev = feats_BF.shape[0], feats_BF.device
        idx = torch.multinomial(logits.softmax(-1), n, replacement=True, generator=generator)  # (B, n)
        R_c = torch.gather(R_k, 1, idx[..., None, None].expand(b, n, 3, 3))
        t_c = torch.gather(t_k, 1, idx[..., None].expand(b, n, 3))
        s_t, s_r = torch.gather(log_st, 1, idx).exp(), torch.gather(log_sr, 1, idx).exp()
        t = t_c + s_t[..., None] * torch.randn(b, n, 3, device=dev, generator=generator)
        w = s_r[..., None] * torch.randn(b, n, 3, device=dev, generator=generator)
        return R_c @ torch.linalg.matrix_exp(skew(w)), t  # perturbation in the component's own frame

    def forward(self, images, R_B33, t_B3, *, step, cfg, generator=None):
        t_n = self.normalize_t(t_B3)
        R_k, t_k, logits, log_st, log_sr = self.components(self.features(images))
        d, rot, trans = pose_distance(R_k, t_k, R_B33, t_n, cfg)  # (B, K)
        winner = d.detach().argmin(-1)  # (B,)
        k = self.n_components
        weights = torch.full_like(d, self.relaxed_epsilon / max(k - 1, 1))
        weights.scatter_(1, winner[:, None], 1.0 - self.relaxed_epsilon if k > 1 else 1.0)
        pose = (weights * d).sum(-1).mean()
        mix = nn.functional.cross_entropy(logits, winner)
        pick = winner[:, None]
        sq_t = trans.detach().gather(1, pick).squeeze(1).square()
        sq_angle = rot.detach().gather(1, pick).squeeze(1).square() / 2  # ||R_k - R||_F^2 = 2 angle^2 + O(angle^4)
        lt, lr = log_st.gather(1, pick).squeeze(1), log_sr.gather(1, pick).squeeze(1)
        # Isotropic 3-D Gaussian negative log-likelihoods, up to constants.
        nll = (sq_t / (2 * (2 * lt).exp()) + 3 * lt + sq_angle / (2 * (2 * lr).exp()) + 3 * lr).mean()
        loss = pose + mix + nll
        terms = {"rot": rot.gather(1, pick).mean().detach(), "trans": trans.gather(1, pick).mean().detach(),
                 "mix": mix.detach(), "nll": nll.detach()}
        return loss, terms


# --- winners-take-all over latent samples ------------------------------------------------------------------

class WTAPosePosterior(PosePosterior):
    """Decoder of latent samples trained winners-take-all (after VaPoR, Zangeneh et al. 2023).

    What it is: VaPoR maps samples of a latent variable, together with the image, to poses and trains them
    winners-take-all: of the M poses decoded for a training image only the best fraction alpha (the
    "winners") is supervised, so the samples can spread over all the poses an image is seen from; the paper
    (Sec. II, V-C) describes alpha as "the percentage of winners" and evaluates alpha = 0.05 with a decoder
    of depth 5.

    What we chose:
    - The CVAE's decoder f(z, x), the same modules and widths (features and z each -> Linear+ReLU(embed_dim),
      added, decoder_depth x Linear(hidden_dim)+ReLU, 9 out), and no encoder: z ~ N(0, I) in training as in
      sampling. VaPoR's image-predicted latent distribution (with its KL term) is folded into the decoder,
      which sees the image and so can shift and scale z per image itself.
    - Loss: for each image M = TrainConfig.latent_samples latents, M decoded poses, and the mean d_pose of
      the ceil(alpha M) best ones (alpha = 0.05: 4 of the CPU preset's 64, 50 of the paper's 1000). We read
      alpha as the fraction of winners, as the paper does, rather than as a weight on the losers; the
      losers get no gradient, so samples that never win stay where they are (the "wider spreads" the paper
      observes in VaPoR's posteriors).

    Sampling: decode n latents z ~ N(0, I) drawn with the given generator, as the CVAE does.
    """

    method = "wta"
    alpha = 0.05  # fraction of the M decoded samples that are winners and receive the loss

    def __init__(self, cfg, normalization):
        super().__init__(cfg, normalization)
        e, h = cfg.embed_dim, cfg.hidden_dim
        self.image_embed = relu_linear(self.features.out_dim, e)
        self.latent_embed = relu_linear(cfg.latent_dim, e)
        self.decoder = mlp(e, h, cfg.decoder_depth, decoder_outputs(cfg))

    decode = CVAEPosePosterior.decode  # the same decoder f(z, x) over the same three modules

    @classmethod
    def n_winners(cls, m: int) -> int:
        return max(1, math.ceil(cls.alpha * m - 1e-9))  # - 1e-9: alpha * M = 50.000000001 keeps 50 winners

    def sample_from_features(self, feats_BF, n, generator=None):
        z = torch.randn(feats_BF.shape[0], n, self.config.latent_dim, device=feats_BF.device, generator=generator)
        return self.decode(feats_BF.float(), z)

    def forward(self, images, R_B33, t_B3, *, step, cfg, generator=None):
        feats = self.features(images)
        z = torch.randn(feats.shape[0], cfg.latent_samples, self.config.latent_dim, device=feats.device,
                        generator=generator)
        R_hat, t_hat = self.decode(feats, z)
        d, rot, trans = pose_distance(R_hat, t_hat, R_B33, self.normalize_t(t_B3), cfg)  # (B, M)
        best, idx = d.topk(self.n_winners(cfg.latent_samples), dim=-1, largest=False)
        loss = best.mean()
        terms = {"rot": rot.gather(1, idx).mean().detach(), "trans": trans.gather(1, idx).mean().detach(),
                 "rot_all": rot.mean().detach(), "trans_all": trans.mean().detach()}
        return loss, terms
