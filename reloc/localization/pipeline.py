"""The localization pipeline: sequence -> pose posterior samples -> particle filter -> metrics and recording.

This module wires the packages together; it holds no algorithm of its own. The pose posterior (the CVAE or
a baseline) is hidden behind a ``SampleSource`` (frame -> pose samples as arrays), which is all the filter
ever sees. ``reloc kidnap`` caches the samples per frame (``SampleSource(cache=True)``) so that its proposal
baselines run on the very same measurements; a plain run keeps none.

Memory: a run keeps, per frame, compact float arrays only (poses, errors, the odometry applied; see
``localize``); what grows faster (the per-frame rows of the JSON, the re-injections) goes to a ``row_store``,
which ``reloc localize`` keeps on disk as it comes (``reloc.outputs.JsonRows``).
"""

from __future__ import annotations

import contextlib
import time
import typing
from array import array
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, ClassVar, Literal, Protocol

import numpy as np
import torch
from pydantic import ConfigDict, Field, field_validator
from tqdm import tqdm

from filter import FilterConfig, ParticleFilter, uniform_poses
from filter.se3 import chordal_mean
from reloc.config import RelocSettings, updated
from reloc.errors import InputError
from reloc.evaluation.trajectory import pose_errors, sequence_metrics, unseen_jump
from reloc.localization.realtime import RealtimePlayer, every_frame, realtime_report
from reloc.outputs import provenance, write_json
from reloc.visualization.recording_content import FrameLog
from reloc.visualization.recording_lifecycle import NullRecorder
from reloc_io import OutputSet
from reloc_io.settings import Noun
from sequences.base import Frame, InitialPose, Sequence
from sequences.tum import write_tum

Proposal = Literal["cvae", "uniform"]
PROPOSALS = typing.get_args(Proposal)
MAX_KIDNAP_SNAPSHOTS = 32  # particle snapshots kept at flagged kidnappings (the figure draws at most 4 in all)


class InitialPoseSetting(RelocSettings):
    """A known start, given as a setting (``reloc localize --initial-pose``): the camera's pose in the model's
    world at the first frame, with an isotropic spread (an operator's estimate, a docking station's pose)."""

    model_config = ConfigDict(frozen=False, validate_assignment=True)
    settings_where: ClassVar[str] = "localize config initial_pose"

    t_world_cam_m: Annotated[tuple[float, float, float], Noun("three finite numbers x, y, z")] = Field(
        description="the camera's position in the world, m")
    quat_xyzw: Annotated[tuple[float, float, float, float], Noun("a non-zero quaternion x, y, z, w")] = Field(
        description="its orientation (x, y, z, w; normalised here)")
    sigma_trans_m: float = Field(0.1, ge=0, allow_inf_nan=False, description="std of the position, per axis, m")
    sigma_rot_deg: float = Field(5.0, ge=0, allow_inf_nan=False, description="std of the orientation, per axis, "
                                 "degrees")

    @field_validator("t_world_cam_m", "quat_xyzw", mode="before")
    @classmethod
    def _numbers(cls, v):  # a list (JSON, YAML, argparse) or an array: its numbers, as the tuple declared
        if isinstance(v, list | tuple | np.ndarray):
            try:
                return tuple(float(x) for x in v)
            except (TypeError, ValueError):
                return v
        return v

    @field_validator("t_world_cam_m", "quat_xyzw")
    @classmethod
    def _finite(cls, v: tuple) -> tuple:
        if not all(np.isfinite(v)):
            raise ValueError(f"expected finite numbers, got {list(v)}")
        return v

    @field_validator("quat_xyzw")
    @classmethod
    def _unit(cls, q: tuple) -> tuple:
        norm = float(np.linalg.norm(q))
        if norm < 1e-6:
            raise ValueError(f"expected a non-zero quaternion, got {list(q)}")
        return tuple(float(v) / norm for v in q)

    def initial_pose(self) -> InitialPose:
        """As a sequence's initial pose, at the start (timestamp -inf: applied at the first frame)."""
        from scipy.spatial.transform import Rotation

        q = np.asarray(self.quat_xyzw, dtype=float)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
        T[:3, 3] = self.t_world_cam_m
        var = [self.sigma_trans_m ** 2] * 3 + [np.radians(self.sigma_rot_deg) ** 2] * 3
        return InitialPose(-np.inf, T, np.diag(var))


class LocalizeConfig(RelocSettings):
    """A localization run: posterior sampling, the proposal, the metrics' thresholds, the filter."""

    model_config = ConfigDict(frozen=False, validate_assignment=True)
    settings_where: ClassVar[str] = "localize config"

    n_samples: int = Field(1000, description="M: posterior samples drawn per frame (measurement and proposal)")
    importance_factor: int | None = Field(None, description="> 1: resample that many times the samples with the "
                                          "importance critic; null: the checkpoint's own setting")
    proposal: Proposal = Field("cvae", description="where seeds and re-injected particles come from")
    seed: int = Field(0, description="seeds the filter, the uniform proposal and the posterior's latents")
    uniform_rotation: Literal["yaw", "full"] = Field("yaw", description="uniform proposal: yaw about world z, or "
                                                     "any rotation")
    hold_frames: int = Field(20, description="convergence / recovery: error under the thresholds for this many "
                             "frames")
    # Kidnappings found in the data: where the ground truth moved, between two frames, this much more than the
    # odometry says (a jump the odometry did not see), the frame counts as a kidnapping for the recovery
    # metrics, as a flagged one does (real recordings carry no flag). Either threshold triggers; 0 turns it off.
    # Far above what a wheel or visual odometry drifts in one frame (cm, a degree or two).
    kidnap_jump_m: float = Field(0.5, ge=0, allow_inf_nan=False, description="a ground-truth jump this much "
                                 "larger than the odometry's counts as a kidnapping, m (0: off)")
    kidnap_jump_deg: float = Field(30.0, ge=0, allow_inf_nan=False, description="the same for rotation, degrees "
                                   "(0: off)")
    t_thresh_m: float = Field(0.3, description="translation error threshold of the metrics, m")
    r_thresh_deg: float = Field(20.0, description="rotation error threshold of the metrics, degrees")
    filter: FilterConfig = Field(default_factory=FilterConfig, strict=False, description="the particle filter")
    # Temper each frame's likelihood by the image's familiarity (a calibrated checkpoint's, reloc.inference.
    # confidence); False: every frame counts fully, as without a calibration.
    use_confidence: bool = Field(True, description="temper each frame's likelihood by the image's familiarity "
                                 "(calibrated checkpoints)")
    # Fit the filter's kernel width and likelihood power to the model's measured error (a checkpoint calibrated
    # with held-out frames, reloc.inference.measurement_noise); False: the filter settings as given.
    use_measurement_noise: bool = Field(True, description="fit the filter's kernel and likelihood power to the "
                                        "model's measured error (calibrated checkpoints)")
    # Play the sequence at its own stamps, as a robot's camera delivers it (reloc.localization.realtime): the
    # filter takes the newest frame released and the frames that come while it is busy are dropped, their
    # odometry composed into the next one's. False: every frame, one after the other, as fast as it goes.
    realtime: bool = Field(False, description="play the sequence at its own stamps, dropping the frames that "
                           "come while the filter is busy")
    realtime_speed: float = Field(1.0, gt=0, allow_inf_nan=False, description="real-time playback speed: > 1 "
                                  "plays faster than recorded")
    # A known start (the filter is seeded there, not from the first image's samples), and the poses a recording
    # was given from outside while it ran (a bag's /initialpose: an operator's "2D Pose Estimate"), each
    # re-seeding the filter at the first frame stamped at or after it, as nav2's AMCL does. A filter that knows
    # where it starts is judged against the odometry from that same start.
    initial_pose: InitialPoseSetting | None = Field(None, description="seed the filter here at the first frame "
                                                    "(null: from the first image's samples)")
    use_initial_poses: bool = Field(True, description="re-seed at the recording's own initial poses (a bag's "
                                    "/initialpose)")

    def filter_config(self) -> FilterConfig:
        cfg = self.filter
        if self.proposal == "uniform":  # uniform samples are ambiguous by design: the gate is for posteriors
            cfg = updated(cfg, injection_min_top_share=0.0)
        return cfg


class SampleSource:
    """Pose samples of a frame's image from a posterior model.

    ``cache``: keep every frame's samples (and confidence) by frame index, for callers that run the same frames
    again and need the very same measurements (``reloc kidnap``'s proposal baselines); it grows by
    ``n`` x 96 B a frame (1000 samples: 96 KB), so it is off by default and a run holds the last frame's only.
    """

    def __init__(self, model, n: int, *, seed: int = 0, precision: str = "fp32", cache: bool = False,
                 importance_factor: int | None = None):
        # torch-heavy; imported here: the filter path stays light
        from reloc.inference.sampling import importance_factor_for

        self.model = model
        self.n = n
        self.precision = precision
        self.importance_factor = importance_factor_for(model, importance_factor)  # None: the checkpoint's
        device = next(model.parameters()).device
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] | None = {} if cache else None
        self._last: tuple[int, tuple] | None = None
        self._warm: tuple[np.ndarray, np.ndarray] | None = None  # warm_up's throwaway samples
        # frame -> its familiarity (checkpoints calibrated for it): every frame's with the cache, else the last's
        self._confidence: dict[int, float] = {}

    def confidence(self, index: int) -> float | None:
        """How familiar frame ``index``'s image is to the model (reloc.inference.confidence), once sampled;
        None for a checkpoint without a calibration."""
        return self._confidence.get(index)

    def warm_up(self) -> tuple[np.ndarray, np.ndarray]:
        """Sample a blank image once and throw the result away: builds the fast inference copy and its engine
        (the ONNX export and its runtime) and runs every layer once, so that the first real frame pays none of
        it. A generator of its own: the run's samples are the same with or without it. Returns the throwaway
        samples (the filter's warm-up step takes them), drawn once: a source that serves several runs
        (``reloc kidnap``) is warm after the first."""
        if self._warm is None:
            size = self.model.config.image_size
            generator = torch.Generator(device=self.generator.device).manual_seed(0)
            self._warm = self._draw(np.zeros((size, size, 3), np.uint8), generator)[0]
        return self._warm

    def __call__(self, index: int, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        if self._cache is not None and index in self._cache:
            return self._cache[index]
        if self._last is not None and self._last[0] == index:
            return self._last[1]
        entry, confidence = self._draw(frame.image, self.generator)
        if confidence is not None:
            if self._cache is None:
                self._confidence.clear()
            self._confidence[index] = confidence
        if self._cache is not None:
            self._cache[index] = entry
        self._last = (index, entry)
        return entry

    def _draw(self, image, generator: torch.Generator) -> tuple[tuple[np.ndarray, np.ndarray], float | None]:
        """((R_M33, t_M3) as float64 arrays, the image's familiarity or None) of one image."""
        from reloc.inference.sampling import image_features, prepare_images, sample_tensors

        x = prepare_images(image, self.model.config, generator.device)
        feats = image_features(self.model, x, precision=self.precision)
        R, t = sample_tensors(self.model, x, self.n, precision=self.precision, generator=generator,
                              importance_factor=self.importance_factor, features=feats)
        familiarity = getattr(self.model, "familiarity", None)
        confidence = (None if familiarity is None
                      else float(familiarity.confidence(feats.float().cpu().numpy())[0]))
        return (R[0].cpu().double().numpy(), t[0].cpu().double().numpy()), confidence


class OracleSamples:
    """Samples from a synthetic frame's exact posterior: its true modes, equally weighted, plus small noise.

    What a perfect single-image posterior would give; used to test the filter and pipeline without a model.
    """

    def __init__(self, n: int, *, seed: int = 0, sigma_t_m: float = 0.03, sigma_r_deg: float = 2.0):
        from scipy.spatial.transform import Rotation

        self._Rotation = Rotation
        self.n, self.sigma_t, self.sigma_r = n, sigma_t_m, np.radians(sigma_r_deg)
        self.rng = np.random.default_rng([seed, 17])

    def __call__(self, index: int, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        if frame.true_modes_N44 is None:
            raise InputError(f"frame {index}: the oracle posterior needs a synthetic sequence with true modes")
        modes = frame.true_modes_N44
        k = self.rng.integers(0, len(modes), self.n)
        dR = self._Rotation.from_rotvec(self.rng.normal(0, self.sigma_r, (self.n, 3))).as_matrix()
        R = modes[k, :3, :3] @ dR
        t = modes[k, :3, 3] + self.rng.normal(0, self.sigma_t, (self.n, 3))
        return R, t


class RowStore(Protocol):
    """Where ``localize`` puts what grows with the run (see its ``row_store``)."""

    def append(self, value: dict) -> None: ...

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[dict]: ...


class DiscardedRows:
    """A row store for rows nobody reads (``reloc localize`` without ``--json``): counted, not kept."""

    def __init__(self) -> None:
        self._n = 0

    def append(self, value: dict) -> None:
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[dict]:
        raise TypeError("the rows of this run were not kept (no --json)")


class EventLog:
    """A run's events as ``(frame, text)`` pairs, a sequence as a list of them is, stored compactly (12 B an
    event: the frame and the number of its text, each distinct text kept once). Some come every frame over a
    long stretch ("re-injection held back" while no view is unambiguous)."""

    def __init__(self, events: Iterable[tuple[int, str]] = ()) -> None:
        self._frames = array("q")
        self._text_ids = array("i")
        self._ids: dict[str, int] = {}
        self._texts: list[str] = []
        self.extend(events)

    def append(self, event: tuple[int, str]) -> None:
        frame, text = event
        k = self._ids.setdefault(text, len(self._texts))
        if k == len(self._texts):
            self._texts.append(text)
        self._frames.append(int(frame))
        self._text_ids.append(k)

    def extend(self, events: Iterable[tuple[int, str]]) -> None:
        for e in events:
            self.append(e)

    def __len__(self) -> int:
        return len(self._frames)

    def __getitem__(self, k: int) -> tuple[int, str]:
        return self._frames[k], self._texts[self._text_ids[k]]

    def __iter__(self) -> Iterator[tuple[int, str]]:
        for frame, k in zip(self._frames, self._text_ids, strict=True):
            yield frame, self._texts[k]

    def __eq__(self, other) -> bool:
        return list(self) == list(other)


@dataclass
class LocalizeResult:
    metrics: dict  # the JSON of `reloc localize`
    timestamps_N: np.ndarray
    T_est_N44: np.ndarray  # NaN rows where the filter had no estimate (or did not process the frame)
    T_gt_N44: np.ndarray  # NaN rows where the sequence has no ground truth (the sequence's own array)
    snapshots: dict[int, tuple[np.ndarray, np.ndarray]]  # frame -> (particles_t_N3, weights_N)
    events: EventLog  # (frame, text) pairs
    seconds_per_frame: float
    # Per frame, NaN where undefined or not processed: t_err_m, r_err_deg, top_weight, and confidence (where the
    # run had one); what the summary figure draws.
    series: dict[str, np.ndarray] = field(default_factory=dict)
    processed_N: np.ndarray | None = None  # the frames the filter processed (all but real-time mode's dropped)
    odometry_N44: np.ndarray | None = None  # the increment applied at each frame processed (NaN: none)
    odometry_from_N: np.ndarray | None = None  # the frame each increment starts from


def scene_box(seq: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """The box a uniform proposal draws positions from: the scene's room, else the ground truth's extent.

    The second case stands in for the map a robot's global localization knows (AMCL spreads particles
    over the free space of its map).
    """
    scene = getattr(seq, "scene", None)
    if scene is not None:
        return np.asarray(scene.bounds_lo_3, float), np.asarray(scene.bounds_hi_3, float)
    t = seq.poses_N44[seq.has_ground_truth_N, :3, 3]
    if len(t) == 0:
        raise InputError(f"{seq.name}: the uniform proposal draws from the scene's extent, and a sequence "
                         "without ground truth has none: use --proposal cvae")
    return t.min(0), t.max(0)


def _mean_pose(R_M33: np.ndarray, t_M3: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = chordal_mean(R_M33)
    T[:3, 3] = t_M3.mean(0)
    return T


def log_scene(recorder, seq) -> None:
    """The static scene: the ceiling's texture when the sequence is synthetic, else the ground-truth track."""
    scene = getattr(seq, "scene", None)
    if scene is not None and hasattr(scene, "texture_for_display"):
        texture, rect, z = scene.texture_for_display()
        recorder.log_scene(texture_rgb=texture, texture_rect_xy=rect, texture_z_m=z,
                           camera_bounds_lo_3=scene.bounds_lo_3, camera_bounds_hi_3=scene.bounds_hi_3)
    else:
        has_gt = seq.has_ground_truth_N
        recorder.log_scene(points_N3=seq.poses_N44[has_gt, :3, 3] if has_gt.any() else None,
                           ground_truth=bool(has_gt.any()))


def _pose_row(T: np.ndarray) -> dict:
    """A pose for the JSON: position and quaternion (x, y, z, w, as ROS and TUM order it)."""
    from scipy.spatial.transform import Rotation

    return {"t_xyz": [round(float(v), 6) for v in T[:3, 3]],
            "quat_xyzw": [round(float(v), 7) for v in Rotation.from_matrix(T[:3, :3]).as_quat()]}


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def dead_reckoning(T_start_N44: np.ndarray, odometry_N, odometry_from_N) -> np.ndarray:
    """The odometry integrated from the first finite pose of ``T_start_N44`` (the ground truth: what the images
    must beat; or the filter's first estimate: the filter reduced to its odometry once seeded).

    ``odometry_N[i]``: frame i's increment from frame ``odometry_from_N[i]`` (None or a NaN matrix: none; the pose
    is held). NaN rows before that first pose, and everywhere when there is none.
    """
    n = len(T_start_N44)
    out = np.full((n, 4, 4), np.nan)
    known = np.flatnonzero(np.all(np.isfinite(T_start_N44), axis=(1, 2)))
    if len(known) == 0:
        return out
    k0 = int(known[0])
    out[k0] = T_start_N44[k0]
    for i in range(k0 + 1, n):
        inc, j = odometry_N[i], odometry_from_N[i]
        out[i] = out[i - 1] if inc is None or j < k0 or np.isnan(inc[0, 0]) else out[j] @ inc
    return out


def ground_truth_metrics(t_err_N, r_err_N, kidnaps: list[int], has_gt_N: np.ndarray, cfg: LocalizeConfig) -> dict:
    """``sequence_metrics`` on the frames that have ground truth, with frame numbers of the whole sequence."""
    frames = np.flatnonzero(has_gt_N)
    # A kidnapping on a frame without ground truth counts from the next frame that has it.
    mapped = sorted({int(k) for k in np.searchsorted(frames, kidnaps) if k < len(frames)})
    m = sequence_metrics(t_err_N[frames], r_err_N[frames], mapped, t_thresh_m=cfg.t_thresh_m,
                         r_thresh_deg=cfg.r_thresh_deg, hold=cfg.hold_frames)

    def back(k):
        return None if k is None else int(frames[k])

    m["converged_frame"] = back(m["converged_frame"])
    m["kidnap_frames"] = [back(k) for k in mapped]
    m["recovered_frames"] = [back(k) for k in m["recovered_frames"]]
    m["recovery_frames"] = [None if j is None else j - k for k, j in zip(m["kidnap_frames"], m["recovered_frames"],
                                                                         strict=True)]
    del m["frames"]  # the frames scored; the run's own count (and ground_truth_frames) the caller holds
    return m


NO_GROUND_TRUTH = ("the sequence has no ground truth: errors, ATE, convergence and recovery need it, and none "
                   "is computed from anything else")


def warm_up(samples, fcfg: FilterConfig) -> float:
    """Run everything a frame runs once, on made-up input, before the first frame: the model's inference copy
    and engine (``samples.warm_up()`` where the source has one) and the filter's compiled kernels (loaded from
    their disk cache, or compiled where there is none), through a throwaway filter with a generator of its own.
    The run's own filter and samples are untouched. Returns the seconds it took (``startup_seconds``)."""
    t0 = time.perf_counter()
    warm = getattr(samples, "warm_up", None)
    if warm is not None:
        R, t = warm()
    else:  # two made-up look-alike places: the mode-balanced pass and the clustering run too
        rng = np.random.default_rng(0)
        R = np.repeat(np.eye(3)[None], 128, axis=0)
        t = rng.normal(0.0, 0.05, (128, 3)) + np.repeat([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0]], 64, axis=0)
    pf = ParticleFilter(fcfg, rng=np.random.default_rng(0))
    pf.initialize(R, t)
    for _ in range(2):
        pf.step(np.eye(4), R, t, R, t)
    return time.perf_counter() - t0


def localize(seq: Sequence, samples: Callable[[int, Frame], tuple[np.ndarray, np.ndarray]],
             cfg: LocalizeConfig, *, recorder=None, box: tuple[np.ndarray, np.ndarray] | None = None,
             progress: bool = True, max_frames: int | None = None, snapshot_every: int | None = None,
             estimate_sink=None, row_store: Callable[[], RowStore] | None = None) -> LocalizeResult:
    """Run the particle filter over ``seq`` with ``samples(i, frame) -> (R_M33, t_M3)`` as its measurement.

    Ground truth is optional: frames without it are localized as the others, and the metrics that need it use
    the frames that have it (``ground_truth_frames``; absent with ``metrics_absent`` saying why when none has).
    ``estimate_sink``: an object with ``write(stamp_ns, T_map_base, cov_6x6, (particles_R_N33, particles_t_N3),
    weights_N, T_odom_base)`` called once per frame (``sequences.ros2_estimate.EstimateBagWriter``); the odometry
    pose is the reader's own (``frame.flags["T_odom_cam"]``, a bag's /odom) or else the increments composed from
    the first frame, None where a frame has no odometry.
    ``row_store``: makes the lists of the metrics that grow with the run (``per_frame``, ``reinjections``);
    None: Python lists, held in memory. ``reloc localize`` passes ``reloc.outputs.JsonRows`` (kept on disk as
    they come and copied into the JSON) or ``DiscardedRows`` (no JSON asked), so that a run of any length holds
    only compact arrays (below) in memory.

    ``cfg.realtime``: play the sequence at its stamps (``RealtimePlayer``): the filter takes the newest frame
    released, frames that arrive while it is busy are dropped (no estimate, no row, no output of theirs), and
    the odometry across them is composed (``OdometrySpan``); ``metrics["realtime"]`` reports the frames
    processed and dropped, the latencies and the real-time factor.
    """
    recorder = recorder or NullRecorder()
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    if n == 0:
        raise InputError(f"{seq.name}: the sequence has no frames")
    fcfg = cfg.filter_config()
    noise = getattr(getattr(samples, "model", None), "measurement_noise", None)
    if noise is not None and cfg.use_measurement_noise:
        fcfg = noise.apply(fcfg)
    pf = ParticleFilter(fcfg, rng=np.random.default_rng([cfg.seed, 11]))
    uniform_rng = np.random.default_rng([cfg.seed, 13])
    lo, hi = box if box is not None else (scene_box(seq) if cfg.proposal == "uniform" else (None, None))

    def uniform(m: int):
        return uniform_poses(m, uniform_rng, lo, hi, rotation=cfg.uniform_rotation)

    # What the run keeps per frame, as compact arrays (nothing else grows with the run): poses 128 B a frame
    # each (a 4x4 float64; 108 000 frames, an hour at 30 Hz, are 14 MB), the rest 8 B. Rows where a frame was
    # not processed (real-time mode: dropped) stay NaN. The ground truth is the sequence's own array, not a copy.
    T_est = np.full((n, 4, 4), np.nan)
    T_gt = seq.poses_N44[:n]
    has_gt = np.all(np.isfinite(T_gt), axis=(1, 2))
    any_gt = bool(has_gt.any())
    stamps = np.zeros(n)
    processed = np.zeros(n, bool)
    odometry = np.full((n, 4, 4), np.nan)  # the increment applied at each frame processed (NaN: none)
    odometry_from = np.arange(-1, n - 1)  # the frame that increment starts from
    t_err_N, r_err_N = np.full(n, np.nan), np.full(n, np.nan)
    s_t_N, s_r_N = np.full(n, np.nan), np.full(n, np.nan)  # the single-image posterior's (mean of its samples)
    top_weight_N, confidence_N = np.full(n, np.nan), np.full(n, np.nan)
    latency_N = np.full(n, np.nan)  # real-time mode: release -> end of the filter update
    store = row_store or list
    per_frame = store()
    injections = store()
    events = EventLog()
    snapshots: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    kidnaps: list[int] = []
    found: list[int] = []  # the kidnappings found from ground truth and odometry (not flagged by the data)
    was_converged = False
    snap_every = snapshot_every or max(1, n // 6)
    next_snap = 0
    kidnap_snaps = 0
    elapsed = busy = 0.0
    first_frame_s: float | None = None
    held_back_frames = held_run = longest_held = 0
    frames_without_odometry = 0
    n_done = 0
    prev: int | None = None  # the frame processed last
    prev_odo = None  # its odometry (None: none)
    with_confidence = None  # whether the first frame processed had a confidence: the figure's strip
    T_odom = np.eye(4)  # the odometry frame's pose of the camera, composed from the increments when not given
    # Before the first frame, as a robot's localizer starts before its camera does: the first frame's latency is
    # then the frame's own, not the model's or the kernels' start-up.
    startup_s = warm_up(samples, fcfg)
    # Poses given from outside, oldest first: each re-seeds the filter at the first frame stamped at or after it.
    given = ([cfg.initial_pose.initial_pose()] if cfg.initial_pose is not None else []) + \
        (list(seq.initial_poses) if cfg.use_initial_poses else [])
    given.sort(key=lambda g: g.timestamp)
    seeded_at: list[dict] = []
    player = RealtimePlayer(seq, n, speed=cfg.realtime_speed) if cfg.realtime else contextlib.nullcontext()
    bar = tqdm(total=n, desc=f"localize {seq.name}", unit="frame", disable=not progress)
    with player, bar:
        for item in (player if cfg.realtime else every_frame(seq, n)):
            i, frame, span = item.index, item.frame, item.span
            taken = time.perf_counter()
            stamps[i] = frame.timestamp
            odo_from = span.start  # after an odometry gap: the last frame with it
            processed[i] = True
            t0 = time.perf_counter()
            R_s, t_s = samples(i, frame)
            confidence = samples.confidence(i) if cfg.use_confidence and hasattr(samples, "confidence") else None
            frame_events: list[str] = []
            jump = (unseen_jump(T_gt[odo_from], T_gt[i], span.T)
                    if prev is not None and pf.initialized and odo_from >= 0 else None)
            if span.kidnapped:
                kidnaps.append(i)
                frame_events.append("kidnapped (ground truth: the robot was carried away)")
            elif jump is not None and ((cfg.kidnap_jump_m > 0 and jump[0] > cfg.kidnap_jump_m)
                                       or (cfg.kidnap_jump_deg > 0 and jump[1] > cfg.kidnap_jump_deg)):
                kidnaps.append(i)
                found.append(i)
                frame_events.append(f"kidnapped (found: the ground truth moved {jump[0]:.2f} m / {jump[1]:.0f} deg "
                                    "more than the odometry)")
            dt = float(frame.timestamp - stamps[prev]) if prev is not None else None
            g = None
            while given and given[0].timestamp <= frame.timestamp:
                g = given.pop(0)  # the newest of those that have arrived supersedes the others
            if g is not None:
                pf.initialize_at(g.T_world_cam, g.covariance_66)
                seeded_at.append({"frame": i, "given_at_s": None if not np.isfinite(g.timestamp)
                                  else float(g.timestamp)})
                frame_events.append(f"seeded {fcfg.n_particles} particles at the initial pose "
                                    + ("given at the start" if not np.isfinite(g.timestamp)
                                       else f"given at {g.timestamp:.3f} s"))
                odo = np.eye(4)  # the pose given is this frame's: the step only diffuses by the motion floor
            elif not pf.initialized:
                pf.initialize(*((R_s, t_s) if cfg.proposal == "cvae" else uniform(fcfg.n_particles)))
                frame_events.append(f"seeded {fcfg.n_particles} particles from the {cfg.proposal} proposal")
                odo = None
            else:
                odo = span.T
                if odo is None and prev_odo is not None:  # said once, where a gap starts
                    frame_events.append("odometry gap: predicting without odometry, the spread grown with the time")
            prop = (None, None)
            if fcfg.injection != "none":
                prop = (R_s, t_s) if cfg.proposal == "cvae" else uniform(len(R_s))
            res = pf.step(odo, R_s, t_s, *prop, dt_s=dt if odo is None and dt is not None and dt >= 0 else None,
                          confidence=confidence)
            done = time.perf_counter()
            elapsed += done - t0
            if first_frame_s is None:
                first_frame_s = done - t0 if item.released_s is None else done - item.released_s
            if item.released_s is not None:
                latency_N[i] = done - item.released_s
            if prev is not None and span.T is None:
                frames_without_odometry += 1
            if span.T is not None:
                odometry[i] = span.T
            odometry_from[i] = odo_from
            T_est[i] = res.estimate.T_world_cam
            t_err, r_err = (float(v[0]) for v in pose_errors(T_est[i:i + 1], T_gt[i:i + 1]))
            t_err_N[i], r_err_N[i] = t_err, r_err
            if res.n_injected > 0:
                frame_events.append(f"re-injection: {res.n_injected} particles from the {cfg.proposal} proposal")
                injections.append({"frame": i, "timestamp": float(frame.timestamp), "particles": int(res.n_injected)})
            if res.injection_held_back:
                frame_events.append("re-injection held back: no unambiguous place named over enough frames"
                                    if fcfg.injection_evidence_frames else
                                    "re-injection held back: the view is ambiguous (ambiguity gate)")
            held_back_frames += bool(res.injection_held_back)
            held_run = held_run + 1 if res.injection_held_back else 0
            longest_held = max(longest_held, held_run)
            if res.converged and not was_converged:
                frame_events.append("converged")
            if was_converged and not res.converged:
                frame_events.append("lost: the belief spread out")
            was_converged = res.converged
            events.extend((i, e) for e in frame_events)
            ps = pf.particles
            weights = pf.weights()
            periodic = i >= next_snap
            if periodic:
                next_snap = (i // snap_every + 1) * snap_every
            if periodic or (span.kidnapped and kidnap_snaps < MAX_KIDNAP_SNAPSHOTS):
                kidnap_snaps += not periodic
                snapshots[i] = (ps.t_N3.copy(), weights.copy())
            w_ratio = res.w_fast / res.w_slow if res.w_slow and res.w_fast is not None else None
            cov = res.estimate.covariance_6x6()
            top_weight_N[i] = float(res.estimate.weight)
            with_confidence = (confidence is not None) if with_confidence is None else with_confidence
            confidence_N[i] = np.nan if confidence is None else confidence
            row = {"frame": i} if cfg.realtime else {}
            row.update({"timestamp": float(frame.timestamp), "estimate": _pose_row(res.estimate.T_world_cam),
                        "covariance_6x6": [round(float(v), 9) for v in cov.ravel()],
                        "hypotheses": [{**_pose_row(h.T_world_cam), "weight": round(float(h.weight), 6)}
                                       for h in res.hypotheses],
                        "t_err_m": _finite_or_none(t_err), "r_err_deg": _finite_or_none(r_err),
                        "n_hypotheses": int(res.n_hypotheses),
                        "converged": bool(res.converged), "ess": float(res.ess),
                        "n_injected": int(res.n_injected), "injection_held_back": bool(res.injection_held_back),
                        "evidence_frames": int(res.evidence_frames), "confidence": confidence,
                        "outlier_weight": res.outlier_weight,
                        "top_weight": float(res.estimate.weight), "odometry": span.T is not None})
            if any_gt:
                st, sr = (float(v[0]) for v in pose_errors(_mean_pose(R_s, t_s)[None], T_gt[i:i + 1]))
                s_t_N[i], s_r_N[i] = st, sr
                row["single_frame_t_err_m"], row["single_frame_r_err_deg"] = _finite_or_none(st), _finite_or_none(sr)
            if cfg.realtime:
                row["latency_ms"] = round(float(latency_N[i]) * 1e3, 3)
                row["dropped_before"] = span.frames - 1
            per_frame.append(row)
            if estimate_sink is not None:
                T_given = frame.flags.get("T_odom_cam")
                if T_given is not None:
                    T_odom_now = np.asarray(T_given, float)
                elif span.T is not None and i > 0:
                    T_odom_now = T_odom = T_odom @ span.T
                else:
                    T_odom_now = None if i > 0 else T_odom
                estimate_sink.write(int(round(frame.timestamp * 1e9)), res.estimate.T_world_cam, cov,
                                    (ps.R_N33, ps.t_N3), weights, T_odom_now)
            recorder.log_frame(FrameLog(
                index=i, timestamp=frame.timestamp, image=frame.image, intrinsics=frame.intrinsics,
                T_world_cam_gt=frame.T_world_cam, T_world_cam_est=res.estimate.T_world_cam,
                samples_t_M3=t_s, particles_t_N3=ps.t_N3, particles_w_N=weights,
                hypotheses=[(h.T_world_cam, h.weight) for h in res.hypotheses],
                t_err_m=_finite_or_none(t_err), r_err_deg=_finite_or_none(r_err), ess=res.ess,
                n_hypotheses=res.n_hypotheses, w_ratio=w_ratio, n_injected=res.n_injected, confidence=confidence,
                events=frame_events))
            prev, prev_odo = i, span.T
            n_done += 1
            bar.update(i + 1 - bar.n)
            busy += time.perf_counter() - taken
    proc_gt = has_gt & processed  # the metrics score the frames processed that have ground truth
    metrics = {
        "sequence": seq.name,
        "frames": int(n),
        "ground_truth_frames": int(proc_gt.sum()),
        "proposal": cfg.proposal,
        "injection": fcfg.injection,
        # The measurement model the filter ran with: the settings', or fitted to the model's measured error.
        "measurement": {"bandwidth_trans_m": fcfg.bandwidth_trans_m, "bandwidth_rot_deg": fcfg.bandwidth_rot_deg,
                        "likelihood_power": fcfg.likelihood_power,
                        "calibrated": noise is not None and cfg.use_measurement_noise,
                        # the evidence rule (0: off), which a weakened calibrated measurement turns on
                        "injection_evidence_frames": fcfg.injection_evidence_frames,
                        "augmented_needs_evidence": fcfg.augmented_needs_evidence,
                        "belief_gate_m": fcfg.belief_gate_m},
        "particles": fcfg.n_particles,
        "samples_per_frame": cfg.n_samples,
        "seconds_per_frame": elapsed / n_done,
        # The first frame, apart (real-time mode counts from its release); what starting costs (the model's
        # engine, the filter's compiled loops: loaded from their cache, or compiled the first time on a machine)
        # is paid before it, in startup_seconds.
        "first_frame_seconds": first_frame_s,
        "startup_seconds": startup_s,
        "frames_without_odometry": frames_without_odometry,
        "reinjections": injections,
        # Frames on which the ambiguity gate held re-injection back, and the longest run of them: a long run
        # means the filter wanted to relocalise and no view was unambiguous enough (FilterConfig).
        "injection_held_back_frames": held_back_frames,
        "longest_held_back_run": longest_held,
        "initial_poses_applied": seeded_at,  # frames re-seeded at a pose given from outside
    }
    if cfg.realtime:
        metrics["realtime"] = realtime_report(player, latency_N[processed], busy, n_done)
    if any_gt and proc_gt.any():
        metrics.update(ground_truth_metrics(t_err_N, r_err_N, kidnaps, proc_gt, cfg))
        converged = metrics["converged_frame"]
        after = proc_gt & (np.arange(n) >= converged) if converged is not None else np.zeros(n, bool)
        T_dr = dead_reckoning(T_gt, odometry, odometry_from)
        d_t_N, _ = pose_errors(T_dr, T_gt)
        del T_dr
        dr_ok = np.isfinite(d_t_N) & processed
        # The odometry from the filter's own first estimate: what the images add once the filter is seeded.
        o_t_N, _ = pose_errors(dead_reckoning(T_est, odometry, odometry_from), T_gt)
        o_ok = np.isfinite(o_t_N) & processed
        metrics.update({
            "kidnap_frames_found": found,  # of kidnap_frames, those found by LocalizeConfig.kidnap_jump_*
            # The single-image posterior alone (mean of its samples), on the same frames, for comparison.
            "single_frame_median_translation_m": float(np.median(s_t_N[proc_gt])),
            "single_frame_median_rotation_deg": float(np.median(s_r_N[proc_gt])),
            "single_frame_median_translation_after_convergence_m": (
                float(np.median(s_t_N[after])) if after.any() else None),
            # The odometry alone, integrated from the first ground-truth pose (blind to kidnappings): every
            # frame with ground truth, and the final error.
            "dead_reckoning_ate_rmse_m": float(np.sqrt(np.mean(d_t_N[dr_ok] ** 2))) if dr_ok.any() else None,
            "dead_reckoning_final_error_m": float(d_t_N[dr_ok][-1]) if dr_ok.any() else None,
            "odometry_from_first_estimate_ate_m": float(np.sqrt(np.mean(o_t_N[o_ok] ** 2))) if o_ok.any() else None,
            "filter_ate_all_frames_m": float(np.sqrt(np.mean(t_err_N[proc_gt] ** 2))),
        })
    else:
        metrics["metrics_absent"] = NO_GROUND_TRUTH
    metrics["per_frame"] = per_frame
    series = {"t_err_m": t_err_N, "r_err_deg": r_err_N, "top_weight": top_weight_N}
    if with_confidence:
        series["confidence"] = confidence_N
    return LocalizeResult(metrics, stamps, T_est, T_gt, snapshots, events, elapsed / n_done, series=series,
                          processed_N=processed, odometry_N44=odometry, odometry_from_N=odometry_from)


def longest_run(flags) -> int:
    """Length of the longest run of consecutive true values."""
    best = cur = 0
    for f in flags:
        cur = cur + 1 if f else 0
        best = max(best, cur)
    return best


OUTPUT_FLAGS = ("--json", "--json (config)", "--tum", "--figure")  # the files write_outputs writes


def config_path_of(json_path: str | Path | None) -> Path | None:
    """Where a run's configuration goes: beside its JSON, ``X.config.json``."""
    return None if json_path is None else Path(json_path).with_suffix(".config.json")


def write_outputs(result: LocalizeResult, cfg: LocalizeConfig, outputs: OutputSet, *,
                  extra_config: dict | None = None, checkpoint=None) -> None:
    """The run's JSON, its config beside it, the TUM trajectory and the summary figure, each written to its
    temporary name in ``outputs`` (flags ``OUTPUT_FLAGS``; the caller commits them with the rest)."""
    if "--json" in outputs:
        write_json(outputs.tmp("--json"), result.metrics)
        write_json(outputs.tmp("--json (config)"), {"localize": cfg.model_dump(), **(extra_config or {}),
                                                    "provenance": provenance(checkpoint)})
    if "--tum" in outputs:
        ok = np.all(np.isfinite(result.T_est_N44), axis=(1, 2))
        write_tum(outputs.tmp("--tum"), result.timestamps_N[ok], result.T_est_N44[ok])
    if "--figure" in outputs:
        from reloc.visualization.figures import summary_figure

        s = result.series
        proc = result.processed_N
        # Real-time mode: the frames processed only, drawn at their frame numbers (dropped ones have no estimate).
        keep = slice(None) if proc is None or proc.all() else proc
        frames_N = None if proc is None or proc.all() else np.flatnonzero(proc)
        summary_figure(outputs.tmp("--figure"), result.T_gt_N44[keep, :3, 3], result.T_est_N44[keep, :3, 3],
                       s["t_err_m"][keep], s["r_err_deg"][keep], result.snapshots, result.events,
                       title=f"{result.metrics['sequence']}: "
                       f"{result.metrics['proposal']} proposal, {result.metrics['injection']} injection",
                       weight_N=s["top_weight"][keep],
                       confidence_N=s["confidence"][keep] if "confidence" in s else None, frames_N=frames_N)
