"""Training views synthesised around recorded poses: the paper's NeRF step done with the data we have.

A pose regressor trained on a recording only interpolates between its views; Zangeneh et al. therefore render extra
views around the training poses (sigma 10 cm / 10 deg) from a NeRF of the scene. Without a NeRF, a recorded frame
itself gives two kinds of nearby views:

- ``rotation_view``: the camera turned about its centre. Exact for any scene: the homography H = K R^T K^-1 takes
  source pixels to new pixels (R = ``R_src_new``). Needs no depth; what the source never saw is invalid.
- ``depth_view``: the camera turned and moved, from the frame's depth. Valid pixels are unprojected, moved into
  the new camera and splatted to their nearest pixel, the nearest depth winning (a z-buffer); holes up to
  ``max_hole_px`` wide in that depth map are filled with the farthest neighbouring depth (what a disocclusion shows
  is the background); then every pixel with a depth fetches its colour from the source by bilinear interpolation at
  the point it came from, and is kept only if the source's own depth there agrees (else the source saw something
  nearer in front of it: a disocclusion). Forward-warping the depth and backward-sampling the colour keeps the
  colour as sharp as ``rotation_view``'s and agrees with it exactly for a pure rotation; splatting the colour
  itself would shift every pixel by up to half a pixel.

Conventions:
- ``T_src_new`` (4x4) / ``R_src_new`` (3x3): the new camera's pose in the source camera's frame (OpenCV axes), so a
  point maps as ``X_src = R X_new + t`` and ``T_world_new = T_world_src @ T_src_new``.
- Pixel (u, v) is the centre of column u, row v (OpenCV's convention in remap and warpPerspective); ``K_33`` is
  the calibration of the image as given (resize the image, scale K: ``sequences.base.Intrinsics.scaled``).
- Images are uint8 RGB (H, W, 3); depth is float32 (H, W) z-depth in metres, 0 = no measurement.
- Every view returns ``(image, valid_HW)``: ``valid`` is True where the pixel shows the scene as the new camera
  sees it; invalid pixels are black.

In training (``synthesize``): a view whose valid fraction is below ``SynthesisConfig.min_valid`` is rejected (the
caller keeps the recorded frame and its pose); otherwise its invalid pixels are filled smoothly from the valid
ones (``fill_invalid``, push-pull), so that no black border or flat patch, which test images never have, marks a
view as synthetic.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from reloc.config import SynthesisConfig
from reloc.data import resize_shortest
from sequences.base import Intrinsics

MIN_Z_M = 1e-3  # points closer to a camera centre than this are behind it for projection purposes


# --- poses ---------------------------------------------------------------------------------------------------

def rotation_from_rotvec(rotvec_3: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (radians), Rodrigues' formula."""
    rotvec_3 = np.asarray(rotvec_3, dtype=float)
    angle = float(np.linalg.norm(rotvec_3))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec_3 / angle
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * Kx + (1.0 - np.cos(angle)) * (Kx @ Kx)


def camera_motion(sigma_t_m: float, sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """A random ``T_src_new``: rotation vector ~ N(0, sigma_deg^2) per axis, displacement ~ N(0, sigma_t_m^2) per
    axis, both in the source camera's frame. Always draws six normals (rotation first), whatever the sigmas."""
    draw = rng.standard_normal(6)
    T = np.eye(4)
    T[:3, :3] = rotation_from_rotvec(draw[:3] * np.radians(sigma_deg))
    T[:3, 3] = draw[3:] * sigma_t_m
    return T


def perturb_pose(T_world_cam: np.ndarray, sigma_t_m: float, sigma_deg: float,
                 rng: np.random.Generator) -> np.ndarray:
    """``T_world_cam`` moved by a Gaussian motion in its own camera frame (``camera_motion``): ``T_world_new``."""
    return np.asarray(T_world_cam, dtype=float) @ camera_motion(sigma_t_m, sigma_deg, rng)


# --- warps ---------------------------------------------------------------------------------------------------

def _pixel_rays(K_33: np.ndarray, h: int, w: int) -> np.ndarray:
    """K^-1 [u, v, 1] of every pixel, float32 (3, H*W), row-major: rays with z = 1 (read-only, cached: a training
    run warps many frames of one size and calibration)."""
    return _cached_rays(h, w, tuple(np.asarray(K_33, dtype=float).ravel()))


@functools.lru_cache(maxsize=16)
def _cached_rays(h: int, w: int, K_9: tuple) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)]).astype(float)
    rays = (np.linalg.inv(np.reshape(K_9, (3, 3))) @ pix).astype(np.float32)
    rays.flags.writeable = False
    return rays


def _project(K_33: np.ndarray, X_3N: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) of camera-frame points (float32), and whether each is in front of the camera."""
    front = X_3N[2] > MIN_Z_M
    inv_z = 1.0 / np.where(front, X_3N[2], 1.0)
    K = K_33.astype(np.float32)
    # K @ (X / z), written out for a pinhole K: last row (0, 0, 1), K[1, 0] = 0.
    u = (K[0, 0] * X_3N[0] + K[0, 1] * X_3N[1]) * inv_z + K[0, 2]
    v = K[1, 1] * X_3N[1] * inv_z + K[1, 2]
    return u, v, front


def _sample(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, ok: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of ``image`` at (map_x, map_y), (H, W) each; valid where ``ok`` and inside the source's
    pixel area. Invalid pixels are set to 0."""
    h, w = image.shape[:2]
    valid = ok & (map_x >= -0.5) & (map_x <= w - 0.5) & (map_y >= -0.5) & (map_y <= h - 0.5)
    mx = np.where(valid, map_x, np.float32(-1)).astype(np.float32, copy=False)
    my = np.where(valid, map_y, np.float32(-1)).astype(np.float32, copy=False)
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out[~valid] = 0
    return out, valid


def rotation_view(image: np.ndarray, K_33: np.ndarray, R_src_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact view of a camera turned about its centre by ``R_src_new`` (the new camera's orientation in the
    source camera's frame). New pixel p shows source pixel K R K^-1 p (H = K R^T K^-1 the other way)."""
    h, w = image.shape[:2]
    K_33 = np.asarray(K_33, dtype=float)
    map_x, map_y, front = _project(K_33, np.asarray(R_src_new, dtype=np.float32) @ _pixel_rays(K_33, h, w))
    return _sample(image, map_x.reshape(h, w), map_y.reshape(h, w), front.reshape(h, w))


def splat_depth(depth_m: np.ndarray, K_33: np.ndarray, T_src_new: np.ndarray) -> np.ndarray:
    """The source's depth seen from the new camera: every measured pixel unprojected, moved into the new camera
    and splatted to its nearest pixel; where several land on one pixel the nearest wins. float32 (H, W), 0 = none."""
    h, w = depth_m.shape
    K_33 = np.asarray(K_33, dtype=float)
    flat = depth_m.ravel()
    idx = np.flatnonzero(flat > 0)
    X_src = _pixel_rays(K_33, h, w)[:, idx] * flat[idx]
    R, t = T_src_new[:3, :3].astype(np.float32), T_src_new[:3, 3].astype(np.float32)
    X_new = R.T @ (X_src - t[:, None])  # T_new_src = T_src_new^-1
    u, v, front = _project(K_33, X_new)
    ui, vi = np.rint(u), np.rint(v)
    keep = front & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    target = (vi[keep] * w + ui[keep]).astype(np.int64)
    zbuf = np.full(h * w, np.inf, np.float32)
    np.minimum.at(zbuf, target, X_new[2, keep])  # the z-buffer: the nearest point of each pixel
    zbuf[np.isinf(zbuf)] = 0.0
    return zbuf.reshape(h, w)


def fill_small_holes(depth_m: np.ndarray, max_hole_px: int) -> np.ndarray:
    """Gaps in a depth map at most ``max_hole_px`` wide (those a closing of the measured mask fills) set to the
    farthest depth around them; wider holes stay 0."""
    if max_hole_px < 1:
        return depth_m
    size = 2 * ((max_hole_px + 1) // 2) + 1  # odd, > max_hole_px
    kernel = np.ones((size, size), np.uint8)
    measured = (depth_m > 0).astype(np.uint8)
    closed = cv2.morphologyEx(measured, cv2.MORPH_CLOSE, kernel)  # the default border: outside changes nothing
    holes = (closed > 0) & (measured == 0)
    out = depth_m.copy()
    out[holes] = cv2.dilate(depth_m, kernel)[holes]  # max over the window: 0 never wins over a depth
    return out


def depth_view(image: np.ndarray, depth_m: np.ndarray, K_33: np.ndarray, T_src_new: np.ndarray, *,
               max_hole_px: int = 2, depth_tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The view from ``T_src_new`` of a frame with depth (see the module doc for the method). A pixel is valid when
    it has a depth (splatted or a filled small hole), comes from inside the source, and the source's depth at
    that point is within ``depth_tolerance`` (relative) of the point's own depth in the source camera."""
    h, w = image.shape[:2]
    if depth_m.shape != (h, w):
        raise ValueError(f"depth is {depth_m.shape[1]}x{depth_m.shape[0]} but the image is {w}x{h}")
    K_33 = np.asarray(K_33, dtype=float)
    T_src_new = np.asarray(T_src_new, dtype=float)
    depth_new = fill_small_holes(splat_depth(depth_m, K_33, T_src_new), max_hole_px).ravel()
    X_new = _pixel_rays(K_33, h, w) * depth_new
    X_src = T_src_new[:3, :3].astype(np.float32) @ X_new + T_src_new[:3, 3:4].astype(np.float32)
    u, v, front = _project(K_33, X_src)
    ui = np.clip(np.rint(u), 0, w - 1).astype(np.int64)
    vi = np.clip(np.rint(v), 0, h - 1).astype(np.int64)
    seen = depth_m[vi, ui]  # what the source measured where this point should be
    agrees = (seen > 0) & (np.abs(seen - X_src[2]) <= depth_tolerance * X_src[2])
    ok = (depth_new > 0) & front & agrees
    return _sample(image, u.reshape(h, w), v.reshape(h, w), ok.reshape(h, w))


def fill_invalid(image: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Invalid pixels filled from the valid ones around them by push-pull interpolation: a pyramid of
    validity-weighted area averages is built down to one pixel, then each level's gaps are filled from the
    level below, blended where a coarse pixel was partly valid. Smooth, no flat patches, and an order of magnitude
    faster than OpenCV's inpainting at 171x128 (which is slower still at 640x480). Valid pixels are unchanged."""
    if valid.all():
        return image
    if not valid.any():
        return np.full_like(image, 128)
    weight = valid.astype(np.float32)
    levels = [(image.astype(np.float32) * weight[..., None], weight)]  # (weighted colour, weight) per level
    while max(levels[-1][1].shape) > 1:
        colour, weight = levels[-1]
        size = ((weight.shape[1] + 1) // 2, (weight.shape[0] + 1) // 2)
        levels.append((cv2.resize(colour, size, interpolation=cv2.INTER_AREA),
                       cv2.resize(weight, size, interpolation=cv2.INTER_AREA)))
    colour, weight = levels[-1]
    filled = (colour / np.maximum(weight, 1e-6)[..., None]).reshape(*weight.shape, -1)
    for colour, weight in reversed(levels[1:-1]):
        up = cv2.resize(filled, (weight.shape[1], weight.shape[0]), interpolation=cv2.INTER_LINEAR)
        filled = colour + (1.0 - weight)[..., None] * up.reshape(colour.shape)  # weight 1: the average itself
    # At full size an invalid pixel has weight 0: it takes the upsampled level alone.
    up = cv2.resize(filled, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR).reshape(image.shape)
    out = image.copy()
    out[~valid] = np.clip(np.rint(up[~valid]), 0, 255).astype(np.uint8)
    return out


# --- training views ------------------------------------------------------------------------------------------

def resize_frame(image: np.ndarray, depth_m: np.ndarray | None, intrinsics: Intrinsics, size: int
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """A frame at the training resolution: the image's shortest edge resized to ``size`` (reloc.data.resize_shortest),
    the depth to the same grid by nearest neighbour (an average across an edge is the depth of nothing; the _EXACT
    variant samples pixel centres, as the image's area averaging does), and K scaled to match."""
    image = resize_shortest(image, size)
    h, w = image.shape[:2]
    if depth_m is not None and depth_m.shape != (h, w):
        depth_m = cv2.resize(depth_m, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)
    return image, depth_m, intrinsics.scaled(w, h).K


@dataclass
class SynthesizedView:
    image: np.ndarray  # uint8 (H, W, 3), invalid pixels filled (fill_invalid)
    T_src_new: np.ndarray  # (4, 4) the view's pose in the source camera's frame
    valid_fraction: float  # share of its pixels the source saw (before the filling)


def synthesize(image: np.ndarray, depth_m: np.ndarray | None, K_33: np.ndarray, cfg: SynthesisConfig,
               rng: np.random.Generator) -> SynthesizedView | None:
    """A training view near the frame, by ``cfg.mode`` ("rotation": a turn, no translation; "depth": a turn and a
    move, needs ``depth_m``), at a motion drawn from ``rng`` (``camera_motion``; the displacement is zeroed in
    rotation mode). None when the view is rejected (valid fraction under ``cfg.min_valid``, or no depth)."""
    T_src_new = camera_motion(cfg.sigma_t_m, cfg.sigma_deg, rng)
    if cfg.mode == "rotation":
        T_src_new[:3, 3] = 0.0
        view, valid = rotation_view(image, K_33, T_src_new[:3, :3])
    elif cfg.mode == "depth":
        if depth_m is None:
            return None
        view, valid = depth_view(image, depth_m, K_33, T_src_new)
    else:
        raise ValueError(f"synthesis mode {cfg.mode!r}: expected rotation or depth")
    fraction = float(valid.mean())
    if fraction < cfg.min_valid:
        return None
    return SynthesizedView(fill_invalid(view, valid), T_src_new, fraction)
