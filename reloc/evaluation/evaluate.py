"""Evaluate a pose posterior on a set of frames (the protocol of Zangeneh et al. Sec. V-B)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from reloc.errors import InputError
from reloc.evaluation import metrics
from reloc.inference.sampling import prepare_images, sample_tensors
from reloc.models.base import PosePosterior
from sequences.base import Frame


@dataclass
class EvalResult:
    recall: dict[str, float]  # threshold key ("0.1m_10deg", ...) -> fraction of queries
    gamma: float
    median_translation_m: float  # of the point estimate (mean translation, chordal mean rotation)
    median_rotation_deg: float
    n_images: int
    mode_coverage: float | None = None  # only where frames carry their true modes
    mode_precision: float | None = None

    def to_dict(self) -> dict:
        d = {"recall": dict(self.recall), "gamma": self.gamma, "median_translation_m": self.median_translation_m,
             "median_rotation_deg": self.median_rotation_deg, "n_images": self.n_images}
        if self.mode_coverage is not None:
            d["mode_coverage"] = self.mode_coverage
            d["mode_precision"] = self.mode_precision
        return d


def _batches(frames: Iterable[Frame], size: int):
    batch = []
    for frame in frames:
        batch.append(frame)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


DEFAULT_GAMMA = 0.1


def protocol_gamma(frames) -> float:
    """The recall's gamma a data set's protocol uses: its synthetic scene's own (ceiling 0.05, also once the scene
    is written to a folder), else 0.1."""
    gamma = getattr(frames, "recall_gamma", None)
    return DEFAULT_GAMMA if gamma is None else float(gamma)


def evaluate(model: PosePosterior, frames: Iterable[Frame], *, n: int = 1000, gamma: float = 0.1,
             batch_size: int = 16, precision: str = "fp32", seed: int = 0, progress: bool = False,
             total: int | None = None, importance_factor: int | None = None) -> EvalResult:
    """Draw ``n`` samples per frame and score them against the frame's ground truth (and true modes)."""
    if not 0 < gamma <= 1:
        raise InputError(f"gamma must be a fraction in (0, 1], got {gamma}")
    device = next(model.parameters()).device
    generator = torch.Generator(device=device).manual_seed(seed)
    hits: list[dict[str, bool]] = []
    t_errs, r_errs, coverage, precision_scores = [], [], [], []
    bar = tqdm(total=total, desc="evaluate", unit="img", disable=not progress, leave=False)
    for batch in _batches(frames, batch_size):
        x = prepare_images([f.image for f in batch], model.config, device)
        R, t = sample_tensors(model, x, n, precision=precision, generator=generator,
                              importance_factor=importance_factor)
        R, t = R.cpu().double().numpy(), t.cpu().double().numpy()
        for frame, R_N33, t_N3 in zip(batch, R, t, strict=True):
            R_gt, t_gt = frame.T_world_cam[:3, :3], frame.T_world_cam[:3, 3]
            hits.append(metrics.query_hits(R_N33, t_N3, R_gt, t_gt, gamma))
            t_err, r_err = metrics.point_errors(R_N33, t_N3, R_gt, t_gt)
            t_errs.append(t_err)
            r_errs.append(r_err)
            if frame.true_modes_N44 is not None:
                c, p = metrics.mode_scores(R_N33, t_N3, frame.true_modes_N44)
                coverage.append(c)
                precision_scores.append(p)
        bar.update(len(batch))
    bar.close()
    if not hits:
        raise InputError("the evaluation set has no frames")
    recall = {k: float(np.mean([h[k] for h in hits])) for k in hits[0]}
    return EvalResult(recall, gamma, float(np.median(t_errs)), float(np.median(r_errs)), len(hits),
                      float(np.mean(coverage)) if coverage else None,
                      float(np.mean(precision_scores)) if coverage else None)


def format_table(result: EvalResult) -> str:
    lines = [f"{'metric':<28}{'value':>10}"]
    for key, value in result.recall.items():
        lines.append(f"{'recall@' + key + f' (g={result.gamma:g})':<28}{value:>10.3f}")
    lines.append(f"{'median translation (m)':<28}{result.median_translation_m:>10.3f}")
    lines.append(f"{'median rotation (deg)':<28}{result.median_rotation_deg:>10.2f}")
    if result.mode_coverage is not None:
        lines.append(f"{'mode coverage':<28}{result.mode_coverage:>10.3f}")
        lines.append(f"{'mode precision':<28}{result.mode_precision:>10.3f}")
    lines.append(f"{'images':<28}{result.n_images:>10d}")
    return "\n".join(lines)
