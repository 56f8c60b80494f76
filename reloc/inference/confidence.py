"""How familiar an image is to the model: a per-frame confidence, calibrated on held-back training frames.

A regressor's samples are confidently wrong on a view it has not learned (a viewpoint off the training path):
nothing in the samples themselves says so. What does is the image feature's distance to the features of the
training views: the backbone maps familiar views near the training set and unfamiliar ones away from it.

Calibration (``calibrate``): the training frames' features are split into a bank and held-back blocks of
consecutive frames (whole stretches of the path, not single frames, whose neighbours a frame apart would make
every distance look tiny). Each held-back frame's distance to its ``k``-th nearest bank feature (cosine distance
of L2-normalised features) gives the distribution of distances a familiar view from elsewhere on the path has.
A frame's confidence is then ``min(1, S(d) / quantile)`` with ``S(d)`` the share of held-back distances at least
``d``: 1 for a view as close to the training set as the nearest ``1 - quantile`` of held-back views, falling to 0
for one farther than every held-back view. Stored in the checkpoint (``confidence``), it travels with the model.

The filter tempers the frame's likelihood by it (``ParticleFilter.step(confidence=...)``), so an unfamiliar view
moves the belief less and cannot make the filter look lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from reloc.errors import InputError


@dataclass
class Familiarity:
    """The calibration: bank features, held-back distances, and how they map to a confidence."""

    bank_KF: np.ndarray  # float32 (K, F), L2-normalised training features
    heldback_sorted_H: np.ndarray  # float64 (H,), held-back frames' k-NN distances, ascending
    k: int = 5  # the k-th nearest bank feature gives a frame's distance
    quantile: float = 0.1  # held-back share beyond which confidence starts to fall below 1
    bank_T_K44: np.ndarray | None = None  # the bank frames' T_world_cam (what the nearest features looked at)

    def nearest(self, feat_F: np.ndarray, m: int = 5) -> np.ndarray:
        """Indices of the ``m`` bank frames whose features are nearest ``feat_F``, nearest first."""
        sim = self.bank_KF @ _normalised(np.asarray(feat_F, np.float32)[None])[0]
        return np.argsort(-sim)[:m]

    def distances(self, feats_BF: np.ndarray) -> np.ndarray:
        """Cosine distance of each feature to its k-th nearest bank feature."""
        f = _normalised(np.asarray(feats_BF, np.float32))
        sim = f @ self.bank_KF.T  # (B, K)
        k = min(self.k, sim.shape[1])
        kth = -np.partition(-sim, k - 1, axis=1)[:, k - 1]
        return 1.0 - kth.astype(np.float64)

    def confidence(self, feats_BF: np.ndarray) -> np.ndarray:
        """Per feature, in [0, 1] (see the module doc)."""
        d = self.distances(feats_BF)
        H = len(self.heldback_sorted_H)
        survival = (H - np.searchsorted(self.heldback_sorted_H, d, side="left")) / H
        return np.clip(survival / self.quantile, 0.0, 1.0)

    def to_dict(self) -> dict:
        out = {"bank_KF": torch.from_numpy(self.bank_KF.astype(np.float16)),
               "heldback_sorted_H": torch.from_numpy(self.heldback_sorted_H.astype(np.float64)),
               "k": int(self.k), "quantile": float(self.quantile)}
        if self.bank_T_K44 is not None:
            out["bank_T_K44"] = torch.from_numpy(self.bank_T_K44.astype(np.float32))
        return out

    @staticmethod
    def from_dict(d: dict) -> Familiarity:
        poses = d.get("bank_T_K44")
        return Familiarity(bank_KF=d["bank_KF"].float().numpy(), heldback_sorted_H=d["heldback_sorted_H"].numpy(),
                           k=int(d["k"]), quantile=float(d["quantile"]),
                           bank_T_K44=None if poses is None else poses.double().numpy())


def _normalised(f_BF: np.ndarray) -> np.ndarray:
    return f_BF / np.maximum(np.linalg.norm(f_BF, axis=1, keepdims=True), 1e-12)


def calibrate(feats_NF: np.ndarray, *, poses_N44: np.ndarray | None = None, blocks: int = 10,
              heldback_blocks: int = 2, k: int = 5, quantile: float = 0.1, max_bank: int = 2000,
              seed: int = 0) -> Familiarity:
    """A ``Familiarity`` from the training frames' features in path order (see the module doc); ``poses_N44``
    (their T_world_cam) are kept for the bank frames.

    The frames are cut into ``blocks`` stretches; ``heldback_blocks`` of them, chosen at random with ``seed``,
    are held back, the rest (at most ``max_bank`` evenly spaced) form the bank.
    """
    feats = _normalised(np.asarray(feats_NF, np.float32))
    n = len(feats)
    if n < blocks or not 0 < heldback_blocks < blocks:
        raise InputError(f"confidence calibration: needs at least {blocks} frames and 0 < held-back blocks < "
                         f"{blocks}; got {n} frames, {heldback_blocks} held back")
    edges = np.linspace(0, n, blocks + 1).astype(int)
    held = np.random.default_rng(seed).choice(blocks, heldback_blocks, replace=False)
    mask = np.zeros(n, bool)
    for b in held:
        mask[edges[b]:edges[b + 1]] = True
    keep = np.flatnonzero(~mask)
    if len(keep) > max_bank:
        keep = keep[np.linspace(0, len(keep) - 1, max_bank).astype(int)]
    fam = Familiarity(bank_KF=feats[keep], heldback_sorted_H=np.zeros(1), k=k, quantile=quantile,
                      bank_T_K44=None if poses_N44 is None else np.asarray(poses_N44, float)[keep])
    fam.heldback_sorted_H = np.sort(fam.distances(feats[mask]))
    return fam


def sequence_features(model, seq, *, max_frames: int = 1000, batch: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Image features (N, F) of up to ``max_frames`` frames of ``seq``, evenly spaced, in path order, with the
    evaluation's preprocessing (centre crop, no augmentation), and their ground-truth poses (N, 4, 4)."""
    from reloc.inference.sampling import image_features, prepare_images

    device = next(model.parameters()).device
    idx = np.unique(np.linspace(0, len(seq) - 1, min(max_frames, len(seq))).astype(int))
    out = []
    with torch.no_grad():
        for start in range(0, len(idx), batch):
            images = np.stack([seq[int(i)].image for i in idx[start:start + batch]])
            out.append(image_features(model, prepare_images(images, model.config, device)).cpu().numpy())
    return np.concatenate(out).astype(np.float32), np.asarray(seq.poses_N44, float)[idx]
