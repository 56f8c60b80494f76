"""An office ceiling seen by a robot's upward-looking camera: periodic panels and lights, a few landmarks.

World frame: z up, the ceiling is the plane z = ``ceiling_height_m``; the camera rides at
``camera_height_m`` with its optical axis (OpenCV z) pointing up, so with no tilt
``R_world_cam = Rz(yaw)``. Cell centres of the ceiling lattice sit at ``(i, j) * cell_m``.

Exact symmetry is the point of this scene. The background texture is ONE cell image, made exactly
invariant under a rotation by 360/``symmetry_order`` degrees in integer arithmetic, tiled by whole
pixels; and every pose is reduced to a canonical representative (yaw in [0, step), position in the
central cell) by exact +-1 rotation matrices before rendering, so two poses related by a symmetry of
the ceiling give bit-identical images instead of images that differ by interpolation round-off.
Landmarks are drawn on a separate layer rendered from the true pose and composited on top. A pose's
modes are then every symmetric copy of it inside the room whose view holds no landmark pixel,
or the pose alone when a landmark is in view (landmarks are unique and asymmetric).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..base import Intrinsics
from ..odometry import OdometryNoise
from .common import ConfigFieldError, Nuisances, SceneSequence, SyntheticScene, check_fields
from .trajectory import TrajectoryConfig, kidnap, unicycle_trajectory


@dataclass
class CeilingConfig:
    layout_seed: int = 0  # places the landmarks and the tiles' speckle
    image_size: int = 128  # square images, pixels
    hfov_deg: float = 90.0  # horizontal field of view
    ceiling_height_m: float = 2.7
    camera_height_m: float = 1.5
    room_x_m: float = 4.8  # camera positions lie in [0, room_x] x [0, room_y]
    room_y_m: float = 3.6
    cell_m: float = 1.2  # symmetry lattice period (2 x 2 ceiling tiles of 0.6 m)
    px_per_m: int = 100  # texture resolution; cell_m * px_per_m must be an integer
    symmetry_order: int = 2  # rotational symmetry of a cell: 1, 2 or 4
    n_landmarks: int = 4  # unique landmarks (at most len(LANDMARKS)); 4 in this room: ~80 % of views see one
    tilt_std_deg: float = 0.0  # roll/pitch jitter of sampled poses (0 = camera exactly vertical)
    max_tilt_deg: float = 3.0  # bound used to size the textures


def _rz_exact(k: int, order: int) -> np.ndarray:
    """Rotation by k * 360/order degrees about z with exact 0/+-1 entries (order 1, 2 or 4)."""
    quarter = (k * 4 // order) % 4
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter]
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def _yaw(R_33: np.ndarray) -> float:
    """Heading of the camera x axis in the world xy plane, radians."""
    return math.atan2(R_33[1, 0], R_33[0, 0])


def pose_from_xy_yaw(x: float, y: float, yaw: float, z: float, roll: float = 0.0,
                     pitch: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() @ Rotation.from_euler("xy", [roll, pitch]).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


# ---------------------------------------------------------------------------------------------------------
# Landmarks: each draws an asymmetric shape on an RGB canvas and its alpha on a mask, centred, in pixels.

def _lm_smoke_detector(rgb, a, c, s):
    cv2.circle(rgb, c, int(0.07 * s), (245, 245, 240), -1, cv2.LINE_AA)
    cv2.circle(a, c, int(0.07 * s), 255, -1, cv2.LINE_AA)
    cv2.circle(rgb, c, int(0.04 * s), (205, 205, 200), 1, cv2.LINE_AA)
    cv2.circle(rgb, (c[0] + int(0.045 * s), c[1]), max(1, int(0.012 * s)), (220, 30, 30), -1)


def _lm_wifi_router(rgb, a, c, s):
    w, h = int(0.14 * s), int(0.09 * s)
    cv2.rectangle(rgb, (c[0] - w, c[1] - h), (c[0] + w, c[1] + h), (40, 42, 48), -1)
    cv2.rectangle(a, (c[0] - w, c[1] - h), (c[0] + w, c[1] + h), 255, -1)
    for i in range(3):
        cv2.circle(rgb, (c[0] - w + 5 + 6 * i, c[1] + h - 4), 1, (40, 230, 60), -1)
    for dx in (-w + 2, w - 2):
        cv2.line(rgb, (c[0] + dx, c[1] - h), (c[0] + dx, c[1] - h - int(0.08 * s)), (30, 30, 30), 2)
        cv2.line(a, (c[0] + dx, c[1] - h), (c[0] + dx, c[1] - h - int(0.08 * s)), 255, 2)


def _lm_vent(rgb, a, c, s):
    r = int(0.2 * s)
    cv2.rectangle(rgb, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), (170, 172, 176), -1)
    cv2.rectangle(a, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), 255, -1)
    for y in range(c[1] - r + 4, c[1] + r - 2, 5):
        cv2.line(rgb, (c[0] - r + 3, y), (c[0] + r - 3, y), (90, 92, 96), 1)
    cv2.rectangle(rgb, (c[0] - r, c[1] - r), (c[0] - r + 8, c[1] - r + 8), (60, 60, 160), -1)


def _lm_exit_sign(rgb, a, c, s):
    w, h = int(0.16 * s), int(0.07 * s)
    cv2.rectangle(rgb, (c[0] - w, c[1] - h), (c[0] + w, c[1] + h), (20, 150, 60), -1)
    cv2.rectangle(a, (c[0] - w, c[1] - h), (c[0] + w, c[1] + h), 255, -1)
    pts = np.array([[c[0] - w + 4, c[1]], [c[0] - 2, c[1] - h + 2], [c[0] - 2, c[1] + h - 2]], np.int32)
    cv2.fillPoly(rgb, [pts], (250, 250, 250))
    cv2.rectangle(rgb, (c[0] - 2, c[1] - 2), (c[0] + w - 4, c[1] + 2), (250, 250, 250), -1)


def _lm_sprinkler_pair(rgb, a, c, s):
    for dx, col in ((-int(0.1 * s), (200, 40, 40)), (int(0.06 * s), (200, 170, 40))):
        cv2.circle(rgb, (c[0] + dx, c[1]), int(0.035 * s), col, -1, cv2.LINE_AA)
        cv2.circle(a, (c[0] + dx, c[1]), int(0.035 * s), 255, -1, cv2.LINE_AA)


def _lm_speaker(rgb, a, c, s):
    r = int(0.1 * s)
    cv2.circle(rgb, c, r, (120, 120, 125), -1, cv2.LINE_AA)
    cv2.circle(a, c, r, 255, -1, cv2.LINE_AA)
    for k in range(-r + 3, r - 2, 4):
        cv2.line(rgb, (c[0] + k, c[1] - r + 3), (c[0] + k, c[1] + r - 3), (80, 80, 85), 1)
    cv2.rectangle(rgb, (c[0] + r - 2, c[1] - 3), (c[0] + r + 8, c[1] + 3), (120, 120, 125), -1)
    cv2.rectangle(a, (c[0] + r - 2, c[1] - 3), (c[0] + r + 8, c[1] + 3), 255, -1)


def _lm_camera_dome(rgb, a, c, s):
    r = int(0.08 * s)
    cv2.circle(rgb, c, r, (25, 25, 30), -1, cv2.LINE_AA)
    cv2.circle(a, c, r, 255, -1, cv2.LINE_AA)
    cv2.circle(rgb, (c[0] - r // 3, c[1] + r // 3), max(2, r // 3), (70, 90, 160), -1, cv2.LINE_AA)


def _lm_access_panel(rgb, a, c, s):
    r = int(0.22 * s)
    cv2.rectangle(rgb, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), (196, 180, 150), -1)
    cv2.rectangle(a, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), 255, -1)
    cv2.line(rgb, (c[0] - r + 3, c[1] - r + 2), (c[0] - r + 3, c[1] + r - 2), (120, 100, 80), 2)
    cv2.circle(rgb, (c[0] + r - 6, c[1]), 2, (60, 50, 40), -1)


LANDMARKS = {
    "smoke_detector": _lm_smoke_detector, "wifi_router": _lm_wifi_router, "vent": _lm_vent,
    "exit_sign": _lm_exit_sign, "sprinklers": _lm_sprinkler_pair, "speaker": _lm_speaker,
    "camera_dome": _lm_camera_dome, "access_panel": _lm_access_panel,
}

# Ranges of the config fields (checked_number's kind, lo, hi); symmetry_order and the heights are checked
# in CeilingScene. The textures grow with the room and px_per_m: MAX_TEXTURE_PIXELS (about 1.2 GB while the
# landmark layer is built in float32) bounds them.
# Ranges of the config fields (checked_number's kind, lo, hi); symmetry_order and the heights are checked
# in CeilingScene. The textures grow with the room and px_per_m: MAX_TEXTURE_PIXELS (about 1.2 GB while the
# landmark layer is built in float32) bounds them.
FIELD_RULES = {
    "layout_seed": {"kind": int, "lo": 0}, "image_size": {"kind": int, "lo": 8, "hi": 2048},
    "hfov_deg": {"lo": 0, "hi": 170, "lo_open": True}, "ceiling_height_m": {}, "camera_height_m": {},
    "room_x_m": {"lo": 0, "lo_open": True}, "room_y_m": {"lo": 0, "lo_open": True},
    "cell_m": {"lo": 0, "lo_open": True}, "px_per_m": {"kind": int, "lo": 1, "hi": 1000},
    "symmetry_order": {"kind": int}, "n_landmarks": {"kind": int, "lo": 0, "hi": len(LANDMARKS)},
    "tilt_std_deg": {"lo": 0}, "max_tilt_deg": {"lo": 0, "hi": 45},
}
MAX_TEXTURE_PIXELS = 50_000_000


class CeilingScene(SyntheticScene):
    name = "ceiling"
    recall_gamma = 0.05  # the CVAE paper's protocol for its ceiling scene

    def __init__(self, config: CeilingConfig | None = None):
        self.config = cfg = config or CeilingConfig()
        check_fields("ceiling", cfg, FIELD_RULES)
        self.cell_px = round(cfg.cell_m * cfg.px_per_m)
        if abs(self.cell_px - cfg.cell_m * cfg.px_per_m) > 1e-9:
            raise ConfigFieldError("ceiling", "cell_m", f"expected cell_m * px_per_m ({cfg.px_per_m}) to be an "
                                   f"integer, got {cfg.cell_m * cfg.px_per_m:g}")
        if cfg.symmetry_order not in (1, 2, 4):
            raise ConfigFieldError("ceiling", "symmetry_order", f"expected 1, 2 or 4, got {cfg.symmetry_order!r}")
        if not cfg.ceiling_height_m > cfg.camera_height_m:
            raise ConfigFieldError("ceiling", "ceiling_height_m", f"expected a number above camera_height_m "
                                   f"({cfg.camera_height_m}), got {cfg.ceiling_height_m!r}")
        n = cfg.image_size
        f = (n / 2) / math.tan(math.radians(cfg.hfov_deg) / 2)
        self.intrinsics = Intrinsics(f, f, (n - 1) / 2, (n - 1) / 2, n, n)
        self.depth_m = cfg.ceiling_height_m - cfg.camera_height_m
        self.bounds_lo_3 = np.array([0.0, 0.0, cfg.camera_height_m])
        self.bounds_hi_3 = np.array([cfg.room_x_m, cfg.room_y_m, cfg.camera_height_m])
        # Radius of the ceiling patch in view, around the point above the camera, at the largest tilt.
        half_diag = math.atan(math.hypot((n / 2) / f, (n / 2) / f)) + math.radians(cfg.max_tilt_deg)
        if half_diag >= math.radians(85):
            raise ConfigFieldError("ceiling", "hfov_deg", f"with max_tilt_deg {cfg.max_tilt_deg} the view's "
                                   f"corners reach {math.degrees(half_diag):.0f} degrees from the vertical; "
                                   f"expected under 85 (hfov_deg {cfg.hfov_deg})")
        self.footprint_m = self.depth_m * math.tan(half_diag) + 0.05
        self._check_texture_size()
        self._rots = [_rz_exact(k, cfg.symmetry_order) for k in range(cfg.symmetry_order)]
        self._step = 2 * math.pi / cfg.symmetry_order
        rng = np.random.default_rng([cfg.layout_seed, 101])
        self._build_background(rng)
        self._build_landmarks(rng)

    # ---- textures ------------------------------------------------------------------------------------------
    def make_cell(self, rng: np.random.Generator) -> np.ndarray:
        """One lattice cell, exactly invariant under the scene's rotational symmetry."""
        n, ppm = self.cell_px, self.config.px_per_m
        cell = np.empty((n, n, 3), np.int16)
        cell[:] = (218, 216, 208)
        cell += rng.integers(-3, 4, size=(n, n, 1), dtype=np.int16)  # acoustic-tile speckle
        seam = (190, 188, 182)
        tile = n // 2
        for k in (0, tile, n):  # T-bar seams on the 0.6 m tile grid, 4 px wide once tiled
            lo, hi = max(0, k - 2), min(n, k + 2)
            cell[lo:hi, :] = seam
            cell[:, lo:hi] = seam
        # A 0.9 x 0.3 m light troffer centred in the cell, elongated along x (breaks 90-degree symmetry).
        hw, hh = round(0.45 * ppm), round(0.15 * ppm)
        c0, c1 = n // 2 - hw, n - (n // 2 - hw)
        r0, r1 = n // 2 - hh, n - (n // 2 - hh)
        cell[r0:r1, c0:c1] = (200, 200, 204)
        cell[r0 + 3:r1 - 3, c0 + 3:c1 - 3] = (246, 247, 252)
        for rr in (r0 + (r1 - r0) // 4, r1 - 1 - (r1 - r0) // 4):  # two lamp tubes, symmetric
            cell[rr - 2:rr + 2, c0 + 6:c1 - 6] = (255, 255, 250)
        # Enforce the symmetry exactly: average the rotated copies in integer arithmetic.
        order = self.config.symmetry_order
        acc = sum(np.rot90(cell, k * 4 // order).astype(np.int32) for k in range(order))
        return (acc // order).astype(np.uint8)

    def _background_tiles(self) -> int:
        """Cells per side of the background texture: odd, so the origin is the centre of the middle cell."""
        cfg = self.config
        extent = 2 * (cfg.cell_m / 2 * math.sqrt(2) + self.footprint_m) + 0.1
        return 2 * math.ceil(extent / cfg.cell_m / 2) + 1

    def _landmark_texture_shape(self) -> tuple[int, int]:
        cfg = self.config
        margin = self.footprint_m + 0.5
        return round((cfg.room_y_m + 2 * margin) * cfg.px_per_m), round((cfg.room_x_m + 2 * margin) * cfg.px_per_m)

    def _check_texture_size(self) -> None:
        """Refuse a room, resolution or view that would need textures too large to hold (before any is made)."""
        h, w = self._landmark_texture_shape()
        pixels = h * w + (self._background_tiles() * self.cell_px) ** 2
        if pixels > MAX_TEXTURE_PIXELS:
            raise ConfigFieldError("ceiling", "room_x_m, room_y_m, px_per_m", f"the textures would hold "
                                   f"{pixels / 1e6:.0f} megapixels; expected at most {MAX_TEXTURE_PIXELS / 1e6:.0f} "
                                   f"(room {self.config.room_x_m} x {self.config.room_y_m} m at "
                                   f"{self.config.px_per_m} px/m)")

    def _build_background(self, rng):
        cell = self.make_cell(rng)
        self.cell_rgb = cell
        m = self._background_tiles()
        self._bg = np.ascontiguousarray(np.tile(cell, (m, m, 1)))
        self._bg_origin_m = -m * self.config.cell_m / 2  # world coordinate of the texture's outer edge

    def _build_landmarks(self, rng):
        cfg = self.config
        ppm = cfg.px_per_m
        margin = self.footprint_m + 0.5
        self._lm_origin = np.array([-margin, -margin])
        h, w = self._landmark_texture_shape()
        rgb = np.zeros((h, w, 3), np.float32)
        alpha = np.zeros((h, w), np.float32)
        names = list(LANDMARKS)
        order = rng.permutation(len(names))[: cfg.n_landmarks]
        placed: list[np.ndarray] = []
        self.landmarks: list[dict] = []
        for idx in order:
            for _ in range(1000):
                p = rng.uniform([0.2, 0.2], [cfg.room_x_m - 0.2, cfg.room_y_m - 0.2])
                if all(np.linalg.norm(p - q) > 1.0 for q in placed):
                    break
            placed.append(p)
            angle = float(rng.uniform(0, 360))
            s = 64  # canvas of 0.64 m at 100 px/m, scaled with the texture resolution
            size = round(s * ppm / 100)
            c_rgb = np.zeros((size, size, 3), np.uint8)
            c_a = np.zeros((size, size), np.uint8)
            LANDMARKS[names[idx]](c_rgb, c_a, (size // 2, size // 2), size)
            M = cv2.getRotationMatrix2D(((size - 1) / 2, (size - 1) / 2), angle, 1.0)
            c_rgb = cv2.warpAffine(c_rgb, M, (size, size), flags=cv2.INTER_LINEAR)
            c_a = cv2.warpAffine(c_a, M, (size, size), flags=cv2.INTER_LINEAR)
            u = round((p[0] - self._lm_origin[0]) * ppm) - size // 2
            v = round((p[1] - self._lm_origin[1]) * ppm) - size // 2
            a = c_a.astype(np.float32) / 255.0
            region = (slice(v, v + size), slice(u, u + size))
            rgb[region] = rgb[region] * (1 - a[..., None]) + c_rgb * a[..., None]
            alpha[region] = np.maximum(alpha[region], a)
            radius = math.sqrt(2) * size / 2 / ppm
            self.landmarks.append({"name": names[idx], "xy": p.tolist(), "angle_deg": angle, "radius_m": radius})
        premul = np.rint(rgb * alpha[..., None]).astype(np.uint8)
        self._lm_rgba = np.ascontiguousarray(np.dstack([premul, np.rint(alpha * 255).astype(np.uint8)]))
        self._lm_alpha = np.ascontiguousarray(self._lm_rgba[..., 3])
        self._lm_xy = np.array([lm["xy"] for lm in self.landmarks]).reshape(-1, 2)
        self._lm_r = np.array([lm["radius_m"] for lm in self.landmarks])

    # ---- rendering -----------------------------------------------------------------------------------------
    def _homography(self, T: np.ndarray, origin_xy) -> np.ndarray:
        """Texture pixel (u, v) -> image pixel, for a texture whose pixel (0, 0) centre is origin + 0.5 px."""
        ppm = self.config.px_per_m
        R, t = T[:3, :3], T[:3, 3]
        A = np.array([
            [1.0 / ppm, 0.0, origin_xy[0] + 0.5 / ppm - t[0]],
            [0.0, 1.0 / ppm, origin_xy[1] + 0.5 / ppm - t[1]],
            [0.0, 0.0, self.config.ceiling_height_m - t[2]],
        ])
        return self.intrinsics.K @ R.T @ A

    def canonical_pose(self, T_world_cam: np.ndarray) -> np.ndarray:
        """The symmetric copy of a pose with yaw in [0, step) and position in the central cell."""
        R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
        k = int(math.floor((_yaw(R) % (2 * math.pi)) / self._step)) % self.config.symmetry_order
        G = self._rots[(-k) % self.config.symmetry_order]
        R_c, t_c = G @ R, G @ t
        P = self.config.cell_m
        t_c[:2] -= P * np.round(t_c[:2] / P)
        out = np.eye(4)
        # Rounding absorbs the last-bit differences between symmetric copies computed in floating point.
        out[:3, :3] = np.round(R_c, 12)
        out[:3, 3] = np.round(t_c, 9)
        return out

    def render(self, T_world_cam: np.ndarray) -> np.ndarray:
        n = self.config.image_size
        H_bg = self._homography(self.canonical_pose(T_world_cam), (self._bg_origin_m, self._bg_origin_m))
        img = cv2.warpPerspective(self._bg, H_bg, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if not self._maybe_sees_landmark(T_world_cam):
            return img
        lm = cv2.warpPerspective(self._lm_rgba, self._homography(T_world_cam, self._lm_origin), (n, n),
                                 flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        a = lm[..., 3:4].astype(np.uint16)
        out = (img.astype(np.uint16) * (255 - a) + 127) // 255 + lm[..., :3]
        return np.minimum(out, 255).astype(np.uint8)

    def _maybe_sees_landmark(self, T: np.ndarray) -> bool:
        if len(self._lm_xy) == 0:
            return False
        # Point of the ceiling on the optical axis, then a conservative radius test.
        z_axis = T[:3, 2]
        centre = T[:2, 3] + z_axis[:2] * (self.depth_m / max(z_axis[2], 1e-6))
        d = np.linalg.norm(self._lm_xy - centre, axis=1)
        return bool(np.any(d < self.footprint_m + self._lm_r))

    def _landmark_alpha(self, T_world_cam: np.ndarray) -> np.ndarray | None:
        if not self._maybe_sees_landmark(T_world_cam):
            return None
        n = self.config.image_size
        return cv2.warpPerspective(self._lm_alpha, self._homography(T_world_cam, self._lm_origin), (n, n),
                                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def sees_landmark(self, T_world_cam: np.ndarray) -> bool:
        """True when at least one landmark pixel is in the image (exactly as render composites it)."""
        a = self._landmark_alpha(T_world_cam)
        return a is not None and bool(a.any())

    def landmark_fraction(self, T_world_cam: np.ndarray) -> float:
        """Fraction of the image's pixels that show some landmark (0 when none is in view)."""
        a = self._landmark_alpha(T_world_cam)
        return 0.0 if a is None else float(np.count_nonzero(a)) / a.size

    # ---- ground truth --------------------------------------------------------------------------------------
    def symmetric_copies(self, T_world_cam: np.ndarray) -> np.ndarray:
        """Every image of the pose under the ceiling's symmetry group whose position lies in the room."""
        P = self.config.cell_m
        lo, hi = self.bounds_lo_3[:2] - 1e-9, self.bounds_hi_3[:2] + 1e-9
        out = []
        for G in self._rots:
            R_g, t_g = G @ T_world_cam[:3, :3], G @ T_world_cam[:3, 3]
            i_range = range(math.ceil((lo[0] - t_g[0]) / P), math.floor((hi[0] - t_g[0]) / P) + 1)
            j_range = range(math.ceil((lo[1] - t_g[1]) / P), math.floor((hi[1] - t_g[1]) / P) + 1)
            for i in i_range:
                for j in j_range:
                    T = np.eye(4)
                    T[:3, :3] = R_g
                    T[:3, 3] = t_g + (i * P, j * P, 0.0)
                    out.append(T)
        return np.array(out).reshape(-1, 4, 4)

    def modes(self, T_world_cam: np.ndarray) -> np.ndarray:
        T = np.asarray(T_world_cam, dtype=float)
        if self.sees_landmark(T):
            return T[None].copy()
        copies = [c for c in self.symmetric_copies(T) if not self.sees_landmark(c)]
        # The pose itself first, exactly as given.
        others = [c for c in copies if np.abs(c - T).max() > 1e-6]
        return np.array([T] + others)

    # ---- poses, training sets, sequences -------------------------------------------------------------------
    def sample_poses(self, n: int, rng: np.random.Generator) -> np.ndarray:
        cfg = self.config
        xy = rng.uniform(self.bounds_lo_3[:2], self.bounds_hi_3[:2], size=(n, 2))
        yaw = rng.uniform(-math.pi, math.pi, n)
        tilt = np.zeros((n, 2))
        if cfg.tilt_std_deg > 0:
            tilt = np.clip(rng.normal(0, math.radians(cfg.tilt_std_deg), (n, 2)),
                           -math.radians(cfg.max_tilt_deg), math.radians(cfg.max_tilt_deg))
        return self.poses_from_xy_yaw(xy, yaw, tilt)

    def poses_from_xy_yaw(self, xy_N2: np.ndarray, yaw_N: np.ndarray, tilt_N2: np.ndarray | None = None):
        n = len(yaw_N)
        T = np.tile(np.eye(4), (n, 1, 1))
        R = Rotation.from_euler("z", np.asarray(yaw_N)[:, None]).as_matrix()
        if tilt_N2 is not None and np.any(tilt_N2):
            R = R @ Rotation.from_euler("xy", tilt_N2).as_matrix()
        T[:, :3, :3] = R
        T[:, :2, 3] = xy_N2
        T[:, 2, 3] = self.config.camera_height_m
        return T

    def sequence(self, n_frames: int = 300, seed: int = 0, *, rate_hz: float = 15.0,
                 kidnap_at: int | None = None, noise: OdometryNoise | None = None,
                 nuisances: Nuisances | None = None, trajectory: TrajectoryConfig | None = None) -> SceneSequence:
        traj_rng, odo_rng, kid_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
        tcfg = trajectory or TrajectoryConfig()
        xy, yaw = unicycle_trajectory(n_frames, rate_hz, self.bounds_lo_3[:2], self.bounds_hi_3[:2], tcfg,
                                      traj_rng)
        self.check_kidnap_at(kidnap_at, n_frames)
        kidnapped = np.zeros(n_frames, bool)
        if kidnap_at is not None:
            xy, yaw = kidnap(xy, yaw, kidnap_at, self.bounds_lo_3[:2], self.bounds_hi_3[:2], tcfg, kid_rng)
            kidnapped[kidnap_at] = True
        return self.trajectory_sequence(self.poses_from_xy_yaw(xy, yaw), kidnapped, seed=seed, rate_hz=rate_hz,
                                        noise=noise, nuisances=nuisances, odo_rng=odo_rng)

    def texture_for_display(self) -> tuple[np.ndarray, tuple[float, float, float, float], float]:
        """The ceiling over the room (+ margin) as an RGB image, its world rectangle and height."""
        ppm = self.config.px_per_m
        h, w = self._lm_alpha.shape
        P = self.cell_px
        off_u = round((self._lm_origin[0] - self._bg_origin_m) * ppm) % P
        off_v = round((self._lm_origin[1] - self._bg_origin_m) * ppm) % P
        reps = (h // P + 3, w // P + 3)
        bg = np.tile(self.cell_rgb, (reps[0], reps[1], 1))[off_v:off_v + h, off_u:off_u + w]
        a = self._lm_rgba[..., 3:4].astype(np.uint16)
        img = ((bg.astype(np.uint16) * (255 - a) + 127) // 255 + self._lm_rgba[..., :3]).clip(0, 255)
        x0, y0 = self._lm_origin
        return img.astype(np.uint8), (x0, y0, x0 + w / ppm, y0 + h / ppm), self.config.ceiling_height_m
