"""What a Rerun recording of a localization run shows: the entities, their archetypes, the blueprint.

``RecordingContent`` logs a ``FrameLog`` (plain numpy data, no rerun types) per frame, and the static scene, to
a ``rr.RecordingStream`` it is given. Where that stream goes (an ``.rrd`` file written under a temporary name,
a live viewer) and how its file is guarded is ``reloc.visualization.recording_lifecycle``'s business; nothing
here knows about sinks or files.

Entities (all under a dedicated ``rr.RecordingStream``, never the global one):

- static: ``world`` (view coordinates), ``world/axes``, ``world/scene/ceiling`` (textured mesh) or
  ``world/scene/points``;
- per frame, on the ``frame`` (sequence) and ``time`` timelines: ``world/gt_camera`` (Transform3D),
  ``world/gt_camera/image`` (Pinhole + JPEG EncodedImage), ``world/est_camera`` (Transform3D),
  ``world/est_camera/frustum`` (Pinhole), ``world/gt_trajectory/open``, ``world/est_trajectory/open``
  (LineStrips3D: the trajectory since the last closed block), ``world/samples``, ``world/particles``
  (Points3D), ``world/hypotheses`` (Arrows3D), ``plots/<scalar>`` (Scalars), ``events`` (TextLog);
- once per ``track_block_frames`` frames: ``world/gt_trajectory/done/<k>``, ``world/est_trajectory/done/<k>``
  (LineStrips3D), block k of the trajectory, logged at the frame it closes and kept from then on. A viewer at
  frame j thus draws exactly the trajectory up to j, while each frame sends at most one block's points: the
  recording grows linearly with the run, not quadratically as when the whole trajectory is re-sent per frame.

A state entity whose value is None in a frame (no estimate yet, no particles, ...) is cleared at that frame,
so the viewer never shows a stale estimate as if it were current.

Cost (``RecordingConfig``): the heavy entities (camera image, sample cloud, particles, hypotheses) can be
logged every ``heavy_every``-th frame only, and at every frame with an event; the viewer then shows the last
logged cloud in between. Poses, trajectories, errors, plots and events are logged for every frame, so every
frame's estimate and error can still be scrubbed. Without a live viewer the plots are sent as columns when
the recording closes (one call per plot instead of one per frame and plot).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from pydantic import Field

from reloc.errors import RelocError
from reloc_io.settings import Settings
from sequences.base import Intrinsics

# Scalar fields of FrameLog, each plotted as plots/<name>.
SCALAR_NAMES = ("t_err_m", "r_err_deg", "ess", "n_hypotheses", "w_ratio", "n_injected", "confidence")
# File-only recordings send each plot as columns of this many rows at a time (and the rest at the end).
SCALAR_BATCH_ROWS = 4096

# Event kind (first word of an event string, see event_kind) -> TextLog level; anything else is INFO.
EVENT_LEVELS = {
    "kidnapped": "WARN",
    "lost": "WARN",
    "converged": "INFO",
    "re-injection": "DEBUG",
    "reinjection": "DEBUG",
}

GT_COLOR = (40, 200, 80)
EST_COLOR = (230, 60, 200)
SAMPLE_COLOR = (255, 150, 30)
AXIS_COLORS = ((230, 50, 50), (50, 200, 50), (60, 110, 255))  # x red, y green, z blue


def _ui(radius_px: float) -> float:
    """A radius in screen pixels: rerun reads negative radii as UI points."""
    return -abs(float(radius_px))


def _packed_rgba(rgb_N3) -> np.ndarray:
    """RGB 0-255 -> rerun's packed 0xRRGGBBAA uint32: skips the SDK's per-call colour conversion."""
    rgb = np.asarray(rgb_N3, np.uint32).reshape(-1, 3)
    return (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | np.uint32(255)


_SAMPLE_RGBA = int(_packed_rgba(SAMPLE_COLOR)[0])


def event_kind(text: str) -> str:
    """The event's name: its first word, lower case ("re-injection: 50 particles" -> "re-injection")."""
    m = re.match(r"\s*([\w-]+)", text)
    return m.group(1).lower() if m else ""


class RecordingError(RelocError):
    """A recording cannot be written or a FrameLog / scene input is unusable."""


@dataclass
class FrameLog:
    """Everything the recorder shows for one frame; plain numpy, the contract between pipeline and recorder.

    Every optional field may be None (or empty) when the pipeline has no value for this frame.
    """

    index: int  # frame index: the `frame` sequence timeline
    timestamp: float  # seconds: the `time` timeline
    image: np.ndarray | None  # uint8 (H, W, 3), RGB
    intrinsics: Intrinsics
    T_world_cam_gt: np.ndarray | None = None  # (4, 4) ground-truth camera-to-world (OpenCV camera axes)
    T_world_cam_est: np.ndarray | None = None  # (4, 4) the filter's estimate, camera-to-world
    samples_t_M3: np.ndarray | None = None  # CVAE sample camera positions in the world
    particles_t_N3: np.ndarray | None = None  # particle camera positions in the world
    particles_w_N: np.ndarray | None = None  # particle weights (any positive scale)
    hypotheses: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (T_world_cam 4x4, weight)
    t_err_m: float | None = None
    r_err_deg: float | None = None
    ess: float | None = None
    n_hypotheses: float | None = None
    w_ratio: float | None = None  # w_fast / w_slow of the augmented MCL
    n_injected: float | None = None
    confidence: float | None = None  # how familiar the image is to the model, in [0, 1] (calibrated checkpoints)
    events: list[str] = field(default_factory=list)  # e.g. "kidnapped", "converged", "re-injection: 50"


# One config for the whole recording: most fields are about what it shows, ``min_free_mb`` and
# ``flush_timeout_s`` about how its file is guarded (reloc.visualization.recording_lifecycle reads those).
class RecordingConfig(Settings):
    """The Rerun recording: what it draws and how large, how often the heavy entities, how its file is guarded."""

    settings_error: ClassVar[type[Exception]] = RecordingError
    settings_where: ClassVar[str] = "recording config"

    jpeg_quality: int = Field(90, ge=0, le=100, description="camera images are stored as JPEG of this quality")
    frustum_depth_m: float = Field(0.25, description="distance of the drawn image plane from the camera centre, m")
    # Point and line sizes in screen pixels (rerun "UI points"): visible at any zoom and scene size.
    sample_radius_px: float = Field(2.5, description="radius of a CVAE sample point, screen pixels")
    particle_radius_px: float = Field(1.5, description="radius of a particle point, screen pixels")
    line_radius_px: float = Field(1.25, description="half-width of trajectory lines and hypothesis arrows, screen "
                                  "pixels")
    max_hypotheses: int = Field(5, description="orientation triads drawn for the highest-weight hypotheses")
    hypothesis_axis_m: float = Field(0.3, description="triad arm length of the best hypothesis (others scale with "
                                     "weight), m")
    max_texture_px: int = Field(2048, description="a larger scene texture is downsampled to this longest side")
    axes_length_m: float = Field(1.0, description="world axes drawn at the origin, m")
    ceiling_alpha: int = Field(255, ge=0, le=255, description="opacity of the textured scene plane")
    # The file sink writes in rerun's own thread, which on a full disk either stops (the file truncated) or
    # blocks for ever. So the recorder watches the space left itself (free space, and the file-size limit of
    # ulimit -f) before every frame, and stops with an error while more than this margin is left: at least
    # min_free_mb, and 8 frames' worth of the largest frame so far.
    min_free_mb: float = Field(8.0, description="stop with an error while less than this much space is left, MB")
    flush_timeout_s: float = Field(60.0, description="close(): the longest wait for the writer; past it the writer "
                                   "is wedged, s")
    # Log the heavy entities (image, samples, particles, hypotheses) every this many frames (1: every frame),
    # and at every frame with an event. For long runs or slow disks: ``--record-every``.
    heavy_every: int = Field(1, ge=1, description="log image, samples, particles and hypotheses every this many "
                             "frames (and at events)")
    track_block_frames: int = Field(128, ge=1, description="trajectory points per closed block (see the module "
                                    "doc)")


# --- blueprint ---------------------------------------------------------------------------------------------


def default_blueprint(eye_position_3=None, eye_target_3=None, *, show_grid: bool = True,
                      ground_truth: bool = True) -> rrb.Blueprint:
    """The layout saved with every recording: 3D world, camera image, event log, and the scalar plots.

    ``eye_position_3`` / ``eye_target_3``: the 3D view's initial eye (world coordinates); None lets the
    viewer choose from the scene bounds. ``show_grid``: the 3D view's ground grid (z = 0).
    ``ground_truth=False`` (a robot's own recording): no error plots, and the camera image is the one the
    estimate's frustum carries.
    """
    errors = [rrb.TimeSeriesView(origin="plots/t_err_m", name="translation error (m)"),
              rrb.TimeSeriesView(origin="plots/r_err_deg", name="rotation error (deg)")] if ground_truth else []
    plots = rrb.Horizontal(
        *errors,
        rrb.TimeSeriesView(origin="plots/ess", name="effective sample size"),
        rrb.TimeSeriesView(contents=["plots/n_hypotheses", "plots/n_injected"], name="hypotheses / injected"),
        rrb.TimeSeriesView(origin="plots/w_ratio", name="w_fast / w_slow"),
        rrb.TimeSeriesView(origin="plots/confidence", name="image confidence"),
    )
    side = rrb.Vertical(
        rrb.Spatial2DView(origin=f"{image_parent(ground_truth)}/image", name="camera"),
        rrb.TextLogView(origin="events", name="events"),
        row_shares=[3, 2],
    )
    # The camera column sits on the left: the viewer's notifications pop up top right.
    eye = None
    if eye_position_3 is not None and eye_target_3 is not None:
        eye = rrb.EyeControls3D(position=np.asarray(eye_position_3, np.float64),
                                look_target=np.asarray(eye_target_3, np.float64))
    world = rrb.Spatial3DView(origin="world", name="world", eye_controls=eye, line_grid=show_grid)
    top = rrb.Horizontal(side, world, column_shares=[1, 3])
    return rrb.Blueprint(
        rrb.Vertical(top, plots, row_shares=[3, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="frame", play_state="following"),
    )


# --- helpers ----------------------------------------------------------------------------------------------


def image_parent(ground_truth: bool) -> str:
    """The camera whose frustum shows the image: the ground truth's, else (no ground truth) the estimate's."""
    return "world/gt_camera" if ground_truth else "world/est_camera"


def _viridis_lut_256() -> np.ndarray:
    import matplotlib  # imported here: only a real recorder needs it

    # Viridis from 0.25 up: the darkest blues vanish against the viewer's dark background.
    return _packed_rgba(matplotlib.colormaps["viridis"](np.linspace(0.25, 1.0, 256))[:, :3] * 255)


def _check_array(value: np.ndarray, name: str, shape: tuple, frame: int | None = None) -> np.ndarray:
    """``shape`` uses -1 for any length; returns the array as a numpy array."""
    arr = np.asarray(value)
    ok = arr.ndim == len(shape) and all(s == -1 or s == d for s, d in zip(shape, arr.shape, strict=True))
    if not ok:
        where = f"frame {frame}: " if frame is not None else ""
        want = "x".join("N" if s == -1 else str(s) for s in shape)
        raise RecordingError(f"{where}{name}: expected shape {want}, got {arr.shape}")
    return arr


def _eye_for_plane(rect_xy, z_m: float, cams_lo_3=None, cams_hi_3=None) -> tuple[np.ndarray, np.ndarray]:
    """An oblique eye (about 45 degrees) on the cameras' side of a horizontal plane in a z-up world.

    It looks at a point between the cameras and the plane, from beyond the cameras, so the plane is the
    backdrop and never hides the robot. Without camera bounds the cameras are taken to be below (a ceiling).
    """
    x0, y0, x1, y1 = (float(v) for v in rect_xy)
    size = max(x1 - x0, y1 - y0, 1e-3)
    z_plane = float(z_m)
    z_cams = z_plane - 0.25 * size if cams_lo_3 is None else (float(cams_lo_3[2]) + float(cams_hi_3[2])) / 2
    side = -1.0 if z_cams <= z_plane else 1.0  # -1: the cameras are below the plane
    target_3 = np.array([(x0 + x1) / 2, (y0 + y1) / 2, z_cams + 0.3 * (z_plane - z_cams)])
    direction_3 = np.array([-0.35, -0.6, 0.7 * side])
    return target_3 + 1.2 * size * direction_3 / np.linalg.norm(direction_3), target_3


class _BlockedTrack:
    """A trajectory as closed blocks of ``block`` points plus the open block, split into strips at gaps.

    Hand-written because LineStrips3D has no append: re-sending the whole trajectory each frame makes a
    recording quadratic in its length. Each closed block is sent once; the open block (at most ``block``
    points, with the previous block's last point prepended so the line stays joined) is re-sent per frame.
    """

    def __init__(self, block: int) -> None:
        self.block = block
        self._open: list[list[np.ndarray]] = [[]]  # strips of the open block
        self._joined: np.ndarray | None = None  # last point of the closed blocks, if the line goes on
        self._n_open = 0
        self.n_closed = 0  # number of closed blocks

    def append(self, p_3: np.ndarray) -> list[np.ndarray] | None:
        """Add a point; returns the strips of the block this point closes (to log once), else None."""
        if not self._open[-1] and self._joined is not None:
            self._open[-1].append(self._joined)  # join the new block's first strip to the previous block
            self._joined = None
        self._open[-1].append(np.asarray(p_3, np.float32))
        self._n_open += 1
        if self._n_open < self.block:
            return None
        closed = self.strips()
        self._joined = self._open[-1][-1]
        self._open, self._n_open = [[]], 0
        self.n_closed += 1
        return closed

    def break_here(self) -> None:
        """The next point starts a new strip (no line across a kidnapping or a lost stretch)."""
        self._joined = None
        if self._open[-1]:
            self._open.append([])

    def strips(self) -> list[np.ndarray]:
        """The open block's strips (a one-point strip draws nothing until its next point)."""
        return [np.stack(s) for s in self._open if s]


# --- the content logger -----------------------------------------------------------------------------------


class RecordingContent:
    """Logs the scene, the frames and the blueprint of one run to ``rec``, a stream whose sinks are set already.

    ``batch_scalars`` (no live viewer): the plots are buffered and sent as columns by ``finish()``, which the
    owner of the stream calls once, before flushing it.
    """

    def __init__(self, rec: rr.RecordingStream, config: RecordingConfig, *, batch_scalars: bool) -> None:
        self._rec = rec
        self.config = config
        self._time_is_epoch: bool | None = None
        self._lut_256 = _viridis_lut_256()  # packed RGBA per weight level
        self._pinholes: dict[tuple, rr.Pinhole] = {}  # built once per (intrinsics, colour)
        self._gt_track = _BlockedTrack(config.track_block_frames)
        self._est_track = _BlockedTrack(config.track_block_frames)
        self._frames_logged = 0
        # Per plot, (frame, time, value) rows waiting to be sent as columns: by finish(), or every
        # SCALAR_BATCH_ROWS rows, so that a long run holds a bounded number.
        self._batch_scalars = batch_scalars
        self._scalar_rows: dict[str, list[tuple[int, float, float]]] = {k: [] for k in SCALAR_NAMES}
        self._blueprint_sent = False
        self._ground_truth = True  # log_scene(ground_truth=False): a sequence without any ground truth
        self._log_series_styles()

    def _send_blueprint(self, blueprint: rrb.Blueprint) -> None:
        """Sent once, before the first frame (log_scene may refine the eye); a later call replaces it."""
        self._rec.send_blueprint(blueprint, make_active=True, make_default=True)
        self._blueprint_sent = True

    def finish(self) -> None:
        """Send what is still owed: the default blueprint if none went out yet, and the buffered plots."""
        if not self._blueprint_sent:
            self._send_blueprint(default_blueprint())
        self._send_scalar_columns()

    # - static -

    def _log_series_styles(self) -> None:
        names = {"t_err_m": "t error [m]", "r_err_deg": "R error [deg]", "ess": "ESS",
                 "n_hypotheses": "hypotheses", "w_ratio": "w_fast / w_slow", "n_injected": "injected",
                 "confidence": "confidence"}
        colors = {"t_err_m": (230, 90, 40), "r_err_deg": (60, 140, 230), "ess": (60, 190, 110),
                  "n_hypotheses": (200, 80, 200), "w_ratio": (220, 190, 40), "n_injected": (240, 240, 240),
                  "confidence": (120, 200, 240)}
        for key in SCALAR_NAMES:
            self._rec.log(f"plots/{key}", rr.SeriesLines(names=names[key], colors=colors[key]), static=True)

    def log_scene(
        self,
        *,
        texture_rgb: np.ndarray | None = None,
        texture_rect_xy: tuple[float, float, float, float] | None = None,
        texture_z_m: float | None = None,
        points_N3: np.ndarray | None = None,
        point_colors_N3: np.ndarray | None = None,
        view_coordinates: str = "RIGHT_HAND_Z_UP",
        axes_length_m: float | None = None,
        camera_bounds_lo_3=None,
        camera_bounds_hi_3=None,
        eye_position_3=None,
        eye_target_3=None,
        ground_truth: bool = True,
    ) -> None:
        """Log the static scene once: world coordinates and axes, and a textured plane or a point cloud.

        ``ground_truth=False``: the sequence has none; the blueprint leaves out the error plots and the camera
        image goes under the estimate's frustum (``world/est_camera/image``).

        ``texture_rgb`` (uint8 HxWx3) lies flat at height ``texture_z_m``, covering the world rectangle
        ``texture_rect_xy = (x_min, y_min, x_max, y_max)``: texture row 0 is at y_min, column 0 at x_min
        (rows run along +y, columns along +x, as an array indexed [y, x]).
        ``view_coordinates`` names a ``rr.ViewCoordinates`` constant; our synthetic world is z-up.
        ``eye_position_3`` / ``eye_target_3`` set the 3D view's initial eye. With a texture and no eye given,
        the eye looks at the plane from the cameras' side (from below a ceiling, as the cameras do), so the
        plane never hides the robot; ``camera_bounds_lo_3`` / ``_hi_3`` (the box all camera positions lie
        in, e.g. ``scene.bounds_lo_3``) place it better.
        """
        self._ground_truth = bool(ground_truth)
        vc = getattr(rr.ViewCoordinates, view_coordinates, None) if view_coordinates.isupper() else None
        if vc is None:
            raise RecordingError(f"log_scene: view_coordinates {view_coordinates!r} is not a "
                                 "rr.ViewCoordinates constant (e.g. RIGHT_HAND_Z_UP, RIGHT_HAND_Y_DOWN, RDF)")
        rec = self._rec
        rec.log("world", vc, static=True)
        length = self.config.axes_length_m if axes_length_m is None else axes_length_m
        rec.log("world/axes", rr.Arrows3D(vectors=np.eye(3) * length, colors=AXIS_COLORS), static=True)
        if texture_rgb is not None:
            if texture_rect_xy is None or texture_z_m is None:
                raise RecordingError("log_scene: texture_rgb needs texture_rect_xy and texture_z_m")
            rec.log("world/scene/ceiling", self._textured_plane(texture_rgb, texture_rect_xy, texture_z_m),
                    static=True)
            if eye_position_3 is None and eye_target_3 is None:
                if (camera_bounds_lo_3 is None) != (camera_bounds_hi_3 is None):
                    raise RecordingError("log_scene: give both camera_bounds_lo_3 and camera_bounds_hi_3")
                eye_position_3, eye_target_3 = _eye_for_plane(texture_rect_xy, texture_z_m,
                                                              camera_bounds_lo_3, camera_bounds_hi_3)
        if (eye_position_3 is None) != (eye_target_3 is None):
            raise RecordingError("log_scene: give both eye_position_3 and eye_target_3, or neither")
        # The textured plane orients the view; the ground grid would only clutter it.
        self._send_blueprint(default_blueprint(eye_position_3, eye_target_3, show_grid=texture_rgb is None,
                                               ground_truth=self._ground_truth))
        if points_N3 is not None:
            pts = _check_array(points_N3, "points_N3", (-1, 3))
            colors = None if point_colors_N3 is None else _check_array(point_colors_N3, "point_colors_N3",
                                                                       (len(pts), 3))
            rec.log("world/scene/points", rr.Points3D(pts, colors=colors, radii=_ui(1.0)), static=True)

    def _textured_plane(self, texture_rgb: np.ndarray, rect_xy, z_m: float) -> rr.Mesh3D:
        tex = _check_array(texture_rgb, "texture_rgb", (-1, -1, 3))
        if tex.dtype != np.uint8:
            raise RecordingError(f"log_scene: texture_rgb must be uint8, got {tex.dtype}")
        h, w = tex.shape[:2]
        scale = self.config.max_texture_px / max(h, w)
        if scale < 1.0:
            tex = cv2.resize(tex, (max(1, round(w * scale)), max(1, round(h * scale))),
                             interpolation=cv2.INTER_AREA)
        x0, y0, x1, y1 = (float(v) for v in rect_xy)
        z = float(z_m)
        # Rerun texcoords: (0, 0) is the top-left texel, u along columns, v along rows.
        return rr.Mesh3D(
            vertex_positions=[[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]],
            vertex_texcoords=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            triangle_indices=[[0, 1, 2], [0, 2, 3]],
            albedo_texture=np.ascontiguousarray(tex),
            albedo_factor=(255, 255, 255, self.config.ceiling_alpha),
        )

    # - per frame -

    def log_frame(self, f: FrameLog) -> None:
        """Log one frame on the ``frame`` and ``time`` timelines."""
        if not self._blueprint_sent:
            self._send_blueprint(default_blueprint())
        rec = self._rec
        cfg = self.config
        rec.set_time("frame", sequence=int(f.index))
        self._set_time(float(f.timestamp))
        K = f.intrinsics.K

        def pinhole(color):
            key = (f.intrinsics, color)
            if key not in self._pinholes:
                self._pinholes[key] = rr.Pinhole(
                    image_from_camera=K, width=f.intrinsics.width, height=f.intrinsics.height,
                    image_plane_distance=cfg.frustum_depth_m, color=color)
            return self._pinholes[key]

        kidnapped = any(event_kind(ev) == "kidnapped" for ev in f.events)
        if kidnapped:
            self._gt_track.break_here()

        # Ground-truth camera, its frustum and the image.
        if f.T_world_cam_gt is not None:
            T = _check_array(f.T_world_cam_gt, "T_world_cam_gt", (4, 4), f.index)
            rec.log("world/gt_camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            closed_gt = self._gt_track.append(T[:3, 3])
        else:
            closed_gt = None
            # No ground truth: drop the pose (the frustum falls back to the world origin); image still logged.
            rec.log("world/gt_camera", rr.Clear(recursive=False))

        # Estimate.
        if f.T_world_cam_est is not None:
            T = _check_array(f.T_world_cam_est, "T_world_cam_est", (4, 4), f.index)
            rec.log("world/est_camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rec.log("world/est_camera/frustum", pinhole(EST_COLOR))
            closed_est = self._est_track.append(T[:3, 3])
        else:
            closed_est = None
            rec.log("world/est_camera", rr.Clear(recursive=True))
            self._est_track.break_here()

        for path, track, closed, color in (("world/gt_trajectory", self._gt_track, closed_gt, GT_COLOR),
                                           ("world/est_trajectory", self._est_track, closed_est, EST_COLOR)):
            style = {"radii": _ui(cfg.line_radius_px), "colors": int(_packed_rgba(color)[0])}
            if closed is not None:
                rec.log(f"{path}/done/{track.n_closed - 1}", rr.LineStrips3D(closed, **style))
            strips = track.strips()
            if strips or track.n_closed:  # nothing until the first point (e.g. a bag without ground truth)
                rec.log(f"{path}/open", rr.LineStrips3D(strips, **style))

        # The heavy entities: every heavy_every-th frame and at every event (the viewer keeps the last ones).
        if self._frames_logged % cfg.heavy_every == 0 or f.events:
            self._log_heavy(f, pinhole(GT_COLOR))
        self._frames_logged += 1

        for key in SCALAR_NAMES:
            value = getattr(f, key)
            if value is None:
                continue
            if self._batch_scalars:
                rows = self._scalar_rows[key]
                rows.append((int(f.index), float(f.timestamp), float(value)))
                if len(rows) >= SCALAR_BATCH_ROWS:
                    self._send_scalar_columns([key])
            else:
                rec.log(f"plots/{key}", rr.Scalars(float(value)))

        for ev in f.events:
            level = EVENT_LEVELS.get(event_kind(ev), "INFO")
            rec.log("events", rr.TextLog(ev, level=level))

    def _log_heavy(self, f: FrameLog, gt_pinhole: rr.Pinhole) -> None:
        """The camera image (with its frustum), the sample cloud, the particles and the hypotheses."""
        rec, cfg = self._rec, self.config
        image = rr.EncodedImage.cleared() if f.image is None else self._encode_image(f.image, f.index)
        # One row: the frustum and the image it shows.
        rec.log(f"{image_parent(self._ground_truth)}/image", gt_pinhole, image)
        if f.samples_t_M3 is not None:
            t = _check_array(f.samples_t_M3, "samples_t_M3", (-1, 3), f.index).astype(np.float32)
            rec.log("world/samples", rr.Points3D(t, radii=_ui(cfg.sample_radius_px), colors=_SAMPLE_RGBA))
        else:
            rec.log("world/samples", rr.Clear(recursive=False))
        if f.particles_t_N3 is not None:
            rec.log("world/particles", self._particles(f))
        else:
            rec.log("world/particles", rr.Clear(recursive=False))
        if f.hypotheses:
            rec.log("world/hypotheses", self._hypotheses(f))
        else:
            rec.log("world/hypotheses", rr.Clear(recursive=False))

    def _send_scalar_columns(self, keys=None) -> None:
        """The buffered plots (of ``keys``; None: all), one ``send_columns`` per plot on both timelines
        (file-only recordings)."""
        for key in keys or SCALAR_NAMES:
            rows = self._scalar_rows[key]
            if not rows:
                continue
            frame_N, time_N, value_N = (np.array(c) for c in zip(*rows, strict=True))
            time_col = (rr.TimeColumn("time", timestamp=time_N) if self._time_is_epoch
                        else rr.TimeColumn("time", duration=time_N))
            self._rec.send_columns(f"plots/{key}", indexes=[rr.TimeColumn("frame", sequence=frame_N), time_col],
                                   columns=rr.Scalars.columns(scalars=value_N))
            rows.clear()

    def _set_time(self, timestamp: float) -> None:
        if self._time_is_epoch is None:
            # Dataset clocks are Unix time (> 1e8 s is after 1973); synthetic ones start near 0.
            self._time_is_epoch = timestamp > 1e8
        if self._time_is_epoch:
            self._rec.set_time("time", timestamp=timestamp)
        else:
            self._rec.set_time("time", duration=timestamp)

    def _encode_image(self, image: np.ndarray, index: int) -> rr.EncodedImage:
        img = _check_array(image, "image", (-1, -1, 3), index)
        if img.dtype != np.uint8:
            raise RecordingError(f"frame {index}: image must be uint8 RGB, got {img.dtype}")
        # OpenCV encodes BGR; our images are RGB.
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(self.config.jpeg_quality)])
        if not ok:
            raise RecordingError(f"frame {index}: JPEG encoding of a {img.shape} image failed")
        return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")

    def _particles(self, f: FrameLog) -> rr.Points3D:
        # float32 is what rerun stores; converting here is cheaper than inside the SDK.
        t = _check_array(f.particles_t_N3, "particles_t_N3", (-1, 3), f.index).astype(np.float32)
        if f.particles_w_N is None:
            return rr.Points3D(t, radii=_ui(self.config.particle_radius_px), colors=int(self._lut_256[128]))
        w = _check_array(f.particles_w_N, "particles_w_N", (len(t),), f.index).astype(np.float64)
        w_max = w.max() if len(w) else 0.0
        if w_max > 0:
            level = np.clip(w / w_max * 255, 0, 255).astype(np.intp)
        else:
            level = np.zeros(len(w), np.intp)
        return rr.Points3D(t, radii=_ui(self.config.particle_radius_px), colors=self._lut_256[level])

    def _hypotheses(self, f: FrameLog) -> rr.Arrows3D:
        """One x/y/z axis triad per top hypothesis; arm length grows with the weight."""
        cfg = self.config
        top = sorted(f.hypotheses, key=lambda h: -float(h[1]))[: cfg.max_hypotheses]
        w_max = max(float(w) for _, w in top)
        origins, vectors = [], []
        for T, w in top:
            T = _check_array(T, "hypotheses[].T_world_cam", (4, 4), f.index)
            rel = float(w) / w_max if w_max > 0 else 1.0
            arm = cfg.hypothesis_axis_m * (0.3 + 0.7 * rel)
            origins.append(np.repeat(T[None, :3, 3], 3, axis=0))
            vectors.append(T[:3, :3].T * arm)  # rows: the camera's x, y, z axes in the world
        colors = np.tile(_packed_rgba(AXIS_COLORS), len(top))
        return rr.Arrows3D(origins=np.concatenate(origins), vectors=np.concatenate(vectors), colors=colors,
                           radii=_ui(cfg.line_radius_px))


__all__ = [
    "EVENT_LEVELS", "FrameLog", "RecordingConfig", "RecordingContent", "RecordingError", "SCALAR_NAMES",
    "default_blueprint", "event_kind", "image_parent",
]
