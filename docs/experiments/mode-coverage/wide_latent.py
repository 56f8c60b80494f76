"""Experiment (not an option of the package): draw the CVAE's latents from N(0, S^2 I) instead of N(0, I) and
correct the critic's importance weights by N(z; 0, I) / N(z; 0, S^2 I), a valid importance sampler of the same
target that reaches further into the prior's tails. Run from the repository root:

    .venv/bin/python docs/experiments/mode-coverage/wide_latent.py S benchmarks/ceiling_breakdown.py [its args]
"""
import runpy
import sys

import torch

from reloc.inference import sampling
from reloc.models import cvae

S = float(sys.argv[1])
script = sys.argv[2]
sys.argv = [script] + sys.argv[3:]


def sff(self, feats_BF, n, generator=None):
    eps = torch.randn(feats_BF.shape[0], n, self.config.latent_dim, device=feats_BF.device, generator=generator)
    self._eps = eps
    return self.decode(feats_BF.float(), S * eps)


def ir(model, feats_BF, R_BK33, t_n_BK3, n, generator=None):
    logits = model.critic_logits(model.critic_context(feats_BF), R_BK33, t_n_BK3)
    logits = logits - 0.5 * (S * S - 1.0) * (model._eps ** 2).sum(-1)
    weights = torch.softmax(logits.double(), dim=1)
    idx = sampling.systematic_indices(weights, n, generator)
    rows = torch.arange(idx.shape[0], device=idx.device)[:, None]
    return R_BK33[rows, idx], t_n_BK3[rows, idx]


cvae.CVAEPosePosterior.sample_from_features = sff
sampling.importance_resample = ir
sys.path.insert(0, "benchmarks")
runpy.run_path(script, run_name="__main__")
