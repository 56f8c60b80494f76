"""What every synthetic scene shares: the sequence type and frame-level nuisances."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from .._common import checked_number
from ..base import Frame, Intrinsics, Sequence
from ..errors import SequenceError
from ..odometry import OdometryNoise, odometry_from_poses


class ConfigFieldError(SequenceError):
    """A scene config field has an unusable value: ``field`` names it, ``reason`` says what was expected
    and what came (the CLI's ``--set`` turns it into a message about the flag)."""

    def __init__(self, scene: str, field: str, reason: str):
        super().__init__(f"{scene} config: {field}: {reason}")
        self.scene, self.field, self.reason = scene, field, reason


def check_fields(scene: str, config, rules: dict[str, dict]) -> None:
    """Every field named in ``rules`` passes ``checked_number(value, **rule)`` (kind, lo, hi, lo_open)."""
    for name, rule in rules.items():
        try:
            checked_number(getattr(config, name), **rule)
        except ValueError as exc:
            raise ConfigFieldError(scene, name, str(exc)) from None


@dataclass
class Nuisances:
    """Image nuisances for sequences (training augmentation is the model's job, not the scene's).

    They break the pixel identity of symmetric views on purpose, as a real camera does; scenes render
    without them unless asked.
    """

    exposure_std: float = 0.0  # std of a per-frame log-gain (0.1 = about +-10 % brightness)
    noise_std: float = 0.0  # std of additive Gaussian sensor noise, in grey levels
    blur_prob: float = 0.0  # probability that a frame gets a Gaussian motion-like blur
    blur_sigma_px: float = 1.0
    vignetting: float = 0.0  # 0 = none; 0.3 = corners 30 % darker (a fixed camera property)

    @staticmethod
    def realistic() -> Nuisances:
        return Nuisances(exposure_std=0.08, noise_std=2.0, blur_prob=0.2, blur_sigma_px=0.8, vignetting=0.25)

    @property
    def active(self) -> bool:
        return any(v > 0 for v in (self.exposure_std, self.noise_std, self.blur_prob, self.vignetting))

    def apply(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if not self.active:
            return image
        img = image.astype(np.float32)
        if self.blur_prob > 0 and rng.random() < self.blur_prob:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px)
        if self.vignetting > 0:
            h, w = img.shape[:2]
            yy, xx = np.mgrid[0:h, 0:w]
            r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2
            img *= (1.0 - self.vignetting * r2 / 2.0)[..., None]
        if self.exposure_std > 0:
            img *= float(np.exp(rng.normal(0.0, self.exposure_std)))
        if self.noise_std > 0:
            img += rng.normal(0.0, self.noise_std, img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


class SceneSequence(Sequence):
    """Frames of a synthetic scene at given poses, rendered on demand, with their exact modes."""

    format = "synthetic"

    def __init__(self, scene, poses_N44: np.ndarray, timestamps_N: np.ndarray, *, name: str,
                 odometry: list[np.ndarray | None] | None = None, kidnapped_N: np.ndarray | None = None,
                 nuisances: Nuisances | None = None, nuisance_seed: int = 0, with_modes: bool = True,
                 meta: dict | None = None):
        self.scene = scene
        self._poses = np.asarray(poses_N44, dtype=float)
        self._stamps = np.asarray(timestamps_N, dtype=float)
        # The increments as one (N, 4, 4) array, NaN where a frame has none: 128 B a frame, where a list of
        # arrays takes twice that.
        self._odometry = None if odometry is None else np.stack(
            [np.full((4, 4), np.nan) if T is None else np.asarray(T, float) for T in odometry]).reshape(-1, 4, 4)
        self._kidnapped = (np.zeros(len(self._poses), bool) if kidnapped_N is None
                           else np.asarray(kidnapped_N, bool))
        self.nuisances = nuisances or Nuisances()
        self._nuisance_seed = nuisance_seed
        self.with_modes = with_modes
        self.name = name
        self.meta = meta or {}

    @property
    def intrinsics(self) -> Intrinsics:
        return self.scene.intrinsics

    @property
    def recall_gamma(self) -> float:
        return self.scene.recall_gamma

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def poses_N44(self) -> np.ndarray:
        return self._poses

    @property
    def timestamps_N(self) -> np.ndarray:
        return self._stamps

    @property
    def kidnapped_N(self) -> np.ndarray:
        return self._kidnapped

    def _load(self, i: int) -> Frame:
        T = self._poses[i]
        image = self.scene.render(T)
        if self.nuisances.active:
            # One generator per frame, keyed by (seed, index): random access gives the same image.
            rng = np.random.default_rng([self._nuisance_seed, i])
            image = self.nuisances.apply(image, rng)
        return Frame(
            image=image, T_world_cam=T.copy(), timestamp=float(self._stamps[i]), intrinsics=self.intrinsics,
            index=i, T_prev_cur=None if self._odometry is None or np.isnan(self._odometry[i, 0, 0])
            else self._odometry[i].copy(),
            kidnapped=bool(self._kidnapped[i]),
            true_modes_N44=self.scene.modes(T) if self.with_modes else None,
        )

    def info(self) -> dict:
        return {"scene": self.scene.name, "config": self.scene.config_dict(), **self.meta,
                "kidnap_frames": np.flatnonzero(self._kidnapped).tolist()}


class SyntheticScene:
    """What scenes share: a training set of random poses covering the scene, rendered on demand.

    Subclasses provide ``name``, ``config`` (with ``layout_seed``), ``sample_poses`` and ``render``/``modes``.
    """

    name = "scene"
    recall_gamma = 0.1  # the evaluation protocol's fraction of samples that must be near the truth

    def config_dict(self) -> dict:
        return asdict(self.config)

    @staticmethod
    def check_kidnap_at(kidnap_at: int | None, n_frames: int) -> None:
        if kidnap_at is not None and not 0 < kidnap_at < n_frames:
            raise SequenceError(f"kidnap_at must be in 1..{n_frames - 1}, got {kidnap_at}")

    def trajectory_sequence(self, poses_N44: np.ndarray, kidnapped_N: np.ndarray, *, seed: int, rate_hz: float,
                            noise: OdometryNoise | None, nuisances: Nuisances | None,
                            odo_rng: np.random.Generator) -> SceneSequence:
        """A driven sequence: noisy odometry from the poses, blind to the kidnapping (if any)."""
        noise = noise or OdometryNoise()
        odometry = odometry_from_poses(poses_N44, noise, odo_rng)
        kidnap_frames = np.flatnonzero(kidnapped_N)
        for k in kidnap_frames:
            # The wheels did not see the carry: odometry reports the motion of the frame before.
            odometry[k] = odometry[k - 1].copy()
        n = len(poses_N44)
        return SceneSequence(self, poses_N44, np.arange(n) / rate_hz,
                             name=f"{self.name}-L{self.config.layout_seed}-S{seed}", odometry=odometry,
                             kidnapped_N=kidnapped_N, nuisances=nuisances, nuisance_seed=seed,
                             meta={"kind": "trajectory", "seed": seed, "rate_hz": rate_hz,
                                   "kidnap_at": int(kidnap_frames[0]) if len(kidnap_frames) else None,
                                   "odometry_noise": asdict(noise)})

    def training_set(self, n: int, seed: int = 0, *, with_modes: bool = True) -> SceneSequence:
        rng = np.random.default_rng([seed, 7])
        return SceneSequence(self, self.sample_poses(n, rng), np.arange(n, dtype=float),
                             name=f"{self.name}-train-L{self.config.layout_seed}-S{seed}", with_modes=with_modes,
                             meta={"kind": "training", "seed": seed})
