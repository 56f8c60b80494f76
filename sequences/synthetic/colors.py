"""The paper's synthetic scenario: solid-colour images of three colours, repeated along a line.

The camera moves along the world x axis at a steady rate, looking at a wall (+y), one view per
``spacing_m``; view k shows colour ``k % n_colors``. Every view of a colour is identical, so an image's
modes are the same pose shifted by whole colour periods (``n_colors * spacing_m``). Poses between
views show the colour of the nearest view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base import Intrinsics
from ..odometry import OdometryNoise
from .common import Nuisances, SceneSequence, SyntheticScene, check_fields

PALETTE = [(220, 40, 40), (40, 180, 60), (40, 70, 220), (230, 200, 40), (150, 60, 190), (40, 190, 200)]

# Camera looking along world +y with world z up: x_cam = +x, y_cam = -z, z_cam = +y.
R_WORLD_CAM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass
class ColorsConfig:
    layout_seed: int = 0  # permutes the palette
    n_colors: int = 3
    repeats: int = 3  # the colour sequence appears this many times along the line
    spacing_m: float = 1.0  # distance between consecutive views
    image_size: int = 32


# Ranges of the config fields (checked_number's kind, lo, hi).
FIELD_RULES = {"layout_seed": {"kind": int, "lo": 0}, "n_colors": {"kind": int, "lo": 1, "hi": len(PALETTE)},
               "repeats": {"kind": int, "lo": 1, "hi": 10_000}, "spacing_m": {"lo": 0, "lo_open": True},
               "image_size": {"kind": int, "lo": 8, "hi": 2048}}


class ColorsScene(SyntheticScene):
    name = "colors"

    def __init__(self, config: ColorsConfig | None = None):
        self.config = cfg = config or ColorsConfig()
        check_fields("colors", cfg, FIELD_RULES)
        rng = np.random.default_rng([cfg.layout_seed, 202])
        self.colors = [PALETTE[i] for i in rng.permutation(len(PALETTE))[: cfg.n_colors]]
        self.n_views = cfg.n_colors * cfg.repeats
        n = cfg.image_size
        self.intrinsics = Intrinsics(n, n, (n - 1) / 2, (n - 1) / 2, n, n)
        self.bounds_lo_3 = np.zeros(3)
        self.bounds_hi_3 = np.array([(self.n_views - 1) * cfg.spacing_m, 0.0, 0.0])

    def view_pose(self, k) -> np.ndarray:
        k = np.atleast_1d(k)
        T = np.tile(np.eye(4), (len(k), 1, 1))
        T[:, :3, :3] = R_WORLD_CAM
        T[:, 0, 3] = k * self.config.spacing_m
        return T

    def _view_index(self, T: np.ndarray) -> int:
        k = int(np.rint(T[0, 3] / self.config.spacing_m))
        return min(max(k, 0), self.n_views - 1)

    def render(self, T_world_cam: np.ndarray) -> np.ndarray:
        n = self.config.image_size
        img = np.empty((n, n, 3), np.uint8)
        img[:] = self.colors[self._view_index(T_world_cam) % self.config.n_colors]
        return img

    def modes(self, T_world_cam: np.ndarray) -> np.ndarray:
        T = np.asarray(T_world_cam, float)
        period = self.config.n_colors * self.config.spacing_m
        shifts = [j * period for j in range(-self.n_views, self.n_views + 1)]
        out = [T]
        for s in shifts:
            x = T[0, 3] + s
            if s != 0 and -1e-9 <= x <= self.bounds_hi_3[0] + 1e-9:
                c = T.copy()
                c[0, 3] = x
                out.append(c)
        return np.array(out)

    def sample_poses(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.view_pose(rng.integers(0, self.n_views, n))

    def sequence(self, n_frames: int = 60, seed: int = 0, *, rate_hz: float = 10.0,
                 kidnap_at: int | None = None, noise: OdometryNoise | None = None,
                 nuisances: Nuisances | None = None, trajectory=None) -> SceneSequence:
        """A steady back-and-forth pass along the line (ping-pong over the views)."""
        odo_rng, kid_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        period = 2 * (self.n_views - 1) if self.n_views > 1 else 1
        start = int(np.random.default_rng([seed, 3]).integers(0, period))
        phase = (start + np.arange(n_frames)) % period
        k = np.where(phase < self.n_views, phase, period - phase)
        self.check_kidnap_at(kidnap_at, n_frames)
        kidnapped = np.zeros(n_frames, bool)
        if kidnap_at is not None:
            jump = int(kid_rng.integers(2, max(3, self.n_views - 1)))
            k = k.copy()
            k[kidnap_at:] = (k[kidnap_at:] + jump) % self.n_views
            kidnapped[kidnap_at] = True
        return self.trajectory_sequence(self.view_pose(k), kidnapped, seed=seed, rate_hz=rate_hz, noise=noise,
                                        nuisances=nuisances, odo_rng=odo_rng)
