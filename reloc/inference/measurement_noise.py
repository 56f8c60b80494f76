"""How wrong the model's samples are where it was not trained, measured, so that the filter trusts them by as much.

The filter's measurement model is a kernel density of the frame's pose samples, tempered by ``likelihood_power``
(filter/measurement.py). Both numbers say how far the truth may lie from the samples and how much one frame's
samples tell that the next frame's do not; both are properties of the model, not of the filter. A model that is
exact on a synthetic ceiling and one that is 0.2 m off on a kitchen it saw from a different path need different
ones, and no single setting serves both (docs/filter.md, "Measurement noise").

Calibration (``fit``) on held-out frames with ground truth, in path order (stretches of a recording the model
was not trained on):

- **Kernel widths** ``trans_m``, ``rot_deg``: the Gaussian kernel widths that maximise the held-out frames'
  log density of their true pose under the samples' kernel density (maximum-likelihood bandwidth, on a grid).
  The worst ``trim`` share of frames is left out of the mean: there the model missed the true place altogether,
  which the filter's outlier term handles, not the kernel.
- **Correlation** ``correlation_frames``: the integrated autocorrelation time of the error of the samples near
  the truth (the kernel-weighted mean of the samples, minus the true translation), uncentred, within each
  stretch: 1 for errors independent from frame to frame, the stretch's length for a bias that stays. T frames
  carry about T / tau independent measurements.

Applied to a filter (``apply``): the kernel is widened to the calibrated width (never narrowed below the
filter's own, which also smooths a finite sample set), and the likelihood power is lowered to 1 / tau where that
is below the filter's (never raised). A model measured as exact leaves the filter as configured.

A measurement weakened that way cannot relocalize a kidnapped robot by Augmented MCL: one frame's likelihood,
raised to 1 / tau, hardly drops when the robot is carried away, so the averages never part. Where the power was
lowered and the filter does not configure the evidence rule itself (``injection_evidence_frames`` 0), the rule
runs besides Augmented MCL (filter/evidence.py): particles are injected where the proposal has named one place,
moved by the odometry, on ``EVIDENCE_FRAMES`` consecutive frames, farther from the belief than
``EVIDENCE_GATE_ERRORS`` times the model's measured median error (at least ``EVIDENCE_GATE_MIN_M``): a place
nearer than the model's own error is no evidence of a kidnapping (archive: initial-pose).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from reloc.errors import InputError
from reloc_io.settings import updated

_TRANS_GRID_M = np.geomspace(0.01, 2.0, 48)
# The evidence rule of a weakened measurement (module doc): chosen on the shared kitchen's bags (archive:
# initial-pose); 3 frames and 0.5 m are the rule's tuned values there (archive: filter-evidence).
EVIDENCE_FRAMES, EVIDENCE_INJECTION = 3, 0.5
EVIDENCE_GATE_MIN_M, EVIDENCE_GATE_ERRORS = 0.5, 2.0
_ROT_GRID_DEG = np.geomspace(0.5, 45.0, 40)


@dataclass(frozen=True)
class MeasurementNoise:
    """A model's measured single-frame error, stored in its checkpoint (``measurement_noise``)."""

    trans_m: float  # maximum-likelihood translation kernel width (std per axis)
    rot_deg: float  # ... rotation kernel width
    correlation_frames: float  # integrated autocorrelation time of the error, frames (>= 1)
    frames: int  # held-out frames it was measured on
    stretches: int  # ... in this many stretches
    median_error_m: float  # the held-out frames' median error of the samples near the truth (for reports)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> MeasurementNoise:
        return MeasurementNoise(**{k: type_(d[k]) for k, type_ in
                                   (("trans_m", float), ("rot_deg", float), ("correlation_frames", float),
                                    ("frames", int), ("stretches", int), ("median_error_m", float))})

    def apply(self, cfg):
        """``cfg`` (a filter.FilterConfig) with its kernel widened and its likelihood tempered to this noise, and
        where that weakened it, the evidence rule besides Augmented MCL (module doc)."""
        power = 1.0 / max(1.0, self.correlation_frames)
        out = updated(cfg, bandwidth_trans_m=max(cfg.bandwidth_trans_m, self.trans_m),
                      bandwidth_rot_deg=max(cfg.bandwidth_rot_deg, self.rot_deg),
                      likelihood_power=min(cfg.likelihood_power, power))
        if power < cfg.likelihood_power and cfg.injection_evidence_frames == 0:
            out = updated(out, injection_evidence_frames=EVIDENCE_FRAMES, augmented_needs_evidence=False,
                          evidence_injection=EVIDENCE_INJECTION,
                          belief_gate_m=max(EVIDENCE_GATE_MIN_M, EVIDENCE_GATE_ERRORS * self.median_error_m))
        return out

    def summary(self) -> str:
        return (f"kernel {self.trans_m:.3f} m / {self.rot_deg:.1f} deg, errors correlated over "
                f"{self.correlation_frames:.1f} frames ({self.frames} held-out frames in {self.stretches} "
                f"stretches; median error {self.median_error_m:.3f} m)")


def _geometry(samples_R_FM33, samples_t_FM3, T_true_F44):
    """Squared translation distances (F, M) and 1 - cos(angle) (F, M) of every sample to its frame's truth."""
    d2 = np.sum((samples_t_FM3 - T_true_F44[:, None, :3, 3]) ** 2, axis=-1)
    # tr(R_true^T R_j) = sum of the elementwise product
    tr = np.einsum("fij,fmij->fm", T_true_F44[:, :3, :3], samples_R_FM33)
    return d2, np.clip((3.0 - tr) / 2.0, 0.0, 2.0)


def _log_density(d2_FM, c_FM, h, s):
    """Per frame, log of the samples' kernel density at the truth (translation std h m, rotation std s rad),
    with the kernels' normalising constants (Gaussian in 3-D translation and, for small angles, 3-D rotation)."""
    a = -d2_FM / (2 * h * h) - c_FM / (s * s)
    m = a.max(axis=1, keepdims=True)
    lse = m[:, 0] + np.log(np.mean(np.exp(a - m), axis=1))
    return lse - 3 * math.log(h) - 3 * math.log(s)


def _autocorrelation_time(errors_F3: np.ndarray, stretch_F: np.ndarray) -> float:
    """Integrated autocorrelation time of the error vectors (uncentred), pooled over the stretches; the sum stops
    at the first lag whose correlation falls under 0.05, or at half the shortest stretch."""
    stretches = [errors_F3[stretch_F == i] for i in np.unique(stretch_F)]  # each in path order
    lengths = [len(e) for e in stretches]
    max_lag = max(1, min(lengths) // 2)
    if sum(float(np.sum(e ** 2)) for e in stretches) <= 0:
        return 1.0
    tau = 1.0
    for k in range(1, max_lag + 1):
        pairs = [e for e in stretches if len(e) > k]
        num = sum(float(np.sum(e[:-k] * e[k:])) for e in pairs)
        den = sum(float(np.sum(e[:-k] ** 2)) for e in pairs)
        rho = num / den if den > 0 else 0.0
        if rho < 0.05:
            break
        tau += 2 * rho
    return min(tau, float(max(lengths)))


def fit(samples_R_FM33: np.ndarray, samples_t_FM3: np.ndarray, T_true_F44: np.ndarray, stretch_F: np.ndarray,
        *, trim: float = 0.1) -> MeasurementNoise:
    """The measurement noise of held-out frames' samples (see the module doc). ``stretch_F``: which stretch of
    consecutive frames each frame belongs to (frames in path order within a stretch)."""
    R = np.asarray(samples_R_FM33, float)
    t = np.asarray(samples_t_FM3, float)
    T = np.asarray(T_true_F44, float)
    stretch_F = np.asarray(stretch_F)
    F = len(T)
    if F < 10 or R.shape[:1] != (F,) or t.shape[:1] != (F,) or len(stretch_F) != F:
        raise InputError(f"measurement noise: needs at least 10 held-out frames with samples and ground truth, "
                         f"one stretch id each; got {F} frames")
    if not np.all(np.isfinite(T)):
        raise InputError("measurement noise: every held-out frame needs its ground-truth pose")
    d2, c = _geometry(R, t, T)
    keep = max(1, int(round(F * (1 - trim))))
    best = (-np.inf, None, None)
    # The density separates into translation and rotation only per sample, not after the sum: a full grid.
    for h in _TRANS_GRID_M:
        for s_deg in _ROT_GRID_DEG:
            ll = np.sort(_log_density(d2, c, h, math.radians(s_deg)))[::-1][:keep].mean()
            if ll > best[0]:
                best = (ll, float(h), float(s_deg))
    _, h, s_deg = best
    # The samples near the truth: weighted by the fitted kernel at the true pose.
    a = -d2 / (2 * h * h) - c / math.radians(s_deg) ** 2
    w = np.exp(a - a.max(axis=1, keepdims=True))
    w /= w.sum(axis=1, keepdims=True)
    errors = np.einsum("fm,fmk->fk", w, t) - T[:, :3, 3]
    return MeasurementNoise(trans_m=h, rot_deg=s_deg,
                            correlation_frames=_autocorrelation_time(errors, stretch_F), frames=F,
                            stretches=len(np.unique(stretch_F)),
                            median_error_m=float(np.median(np.linalg.norm(errors, axis=1))))


def heldout_noise(model, seqs, *, n: int = 1000, seed: int = 0, names=None, max_frames: int = 400):
    """``fit`` on the samples ``model`` draws for every frame of ``seqs`` (each one stretch of consecutive frames
    with ground truth, at most ``max_frames`` of them in all, taken from the start of each)."""
    import torch

    from reloc.inference.sampling import prepare_images, sample_tensors
    from sequences.base import ground_truth_summary

    names = names or [s.name for s in seqs]
    device = next(model.parameters()).device
    generator = torch.Generator(device=device).manual_seed(seed)
    Rs, ts, Ts, ids = [], [], [], []
    per = max(10, max_frames // max(1, len(seqs)))
    for k, (seq, name) in enumerate(zip(seqs, names, strict=True)):
        gt = np.asarray(seq.poses_N44, float)
        if len(seq) < 2 or not np.all(np.isfinite(gt)):
            raise InputError(f"{name}: a held-out stretch needs at least 2 frames, every one with ground truth; "
                             f"got {len(seq)} frames, ground truth on {ground_truth_summary(seq)}")
        for i in range(min(len(seq), per)):
            x = prepare_images(seq[i].image, model.config, device)
            with torch.no_grad():
                R, t = sample_tensors(model, x, n, generator=generator)
            Rs.append(R[0].double().cpu().numpy())
            ts.append(t[0].double().cpu().numpy())
            Ts.append(gt[i])
            ids.append(k)
    return fit(np.stack(Rs), np.stack(ts), np.stack(Ts), np.asarray(ids))
