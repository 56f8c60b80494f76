"""The localization pipeline: sequence -> pose posterior samples -> particle filter -> metrics and recording.

This module wires the packages together; it holds no algorithm of its own. The pose posterior (the CVAE or
a baseline) is hidden behind a ``SampleSource`` (frame -> pose samples as arrays), which is all the filter
ever sees. Samples are cached per frame so the proposal baselines of ``reloc kidnap`` run on the very same
measurements.
"""

from __future__ import annotations

import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import torch
from pydantic import ConfigDict, Field
from tqdm import tqdm

from filter import FilterConfig, ParticleFilter, uniform_poses
from filter.se3 import chordal_mean
from reloc.config import RelocSettings, updated
from reloc.errors import InputError
from reloc.evaluation.trajectory import pose_errors, sequence_metrics, unseen_jump
from reloc.outputs import provenance, write_json
from reloc.visualization.recording_content import FrameLog
from reloc.visualization.recording_lifecycle import NullRecorder
from reloc_io import OutputSet
from sequences.base import Frame, Sequence
from sequences.tum import write_tum

Proposal = Literal["cvae", "uniform"]
PROPOSALS = typing.get_args(Proposal)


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

    def filter_config(self) -> FilterConfig:
        cfg = self.filter
        if self.proposal == "uniform":  # uniform samples are ambiguous by design: the gate is for posteriors
            cfg = updated(cfg, injection_min_top_share=0.0)
        return cfg


class SampleSource:
    """Pose samples of a frame's image from a posterior model, cached by frame index."""

    def __init__(self, model, n: int, *, seed: int = 0, precision: str = "fp32", cache: bool = True,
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
        self._confidence: dict[int, float] = {}  # frame -> its familiarity (checkpoints calibrated for it)

    def confidence(self, index: int) -> float | None:
        """How familiar frame ``index``'s image is to the model (reloc.inference.confidence), once sampled;
        None for a checkpoint without a calibration."""
        return self._confidence.get(index)

    def __call__(self, index: int, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        if self._cache is not None and index in self._cache:
            return self._cache[index]
        if self._last is not None and self._last[0] == index:
            return self._last[1]
        from reloc.inference.sampling import image_features, prepare_images, sample_tensors

        x = prepare_images(frame.image, self.model.config, self.generator.device)
        feats = image_features(self.model, x, precision=self.precision)
        R, t = sample_tensors(self.model, x, self.n, precision=self.precision, generator=self.generator,
                              importance_factor=self.importance_factor, features=feats)
        familiarity = getattr(self.model, "familiarity", None)
        if familiarity is not None:
            self._confidence[index] = float(familiarity.confidence(feats.float().cpu().numpy())[0])
        entry = (R[0].cpu().double().numpy(), t[0].cpu().double().numpy())
        if self._cache is not None:
            self._cache[index] = entry
        self._last = (index, entry)
        return entry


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


@dataclass
class LocalizeResult:
    metrics: dict  # the JSON of `reloc localize`
    timestamps_N: np.ndarray
    T_est_N44: np.ndarray  # NaN rows where the filter had no estimate
    T_gt_N44: np.ndarray  # NaN rows where the sequence has no ground truth
    snapshots: dict[int, tuple[np.ndarray, np.ndarray]]  # frame -> (particles_t_N3, weights_N)
    events: list[tuple[int, str]]
    seconds_per_frame: float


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


def dead_reckoning(T_start_N44: np.ndarray, odometry_N: list, odometry_from_N: list[int]) -> np.ndarray:
    """The odometry integrated from the first finite pose of ``T_start_N44`` (the ground truth: what the images
    must beat; or the filter's first estimate: the filter reduced to its odometry once seeded).

    ``odometry_N[i]``: frame i's increment from frame ``odometry_from_N[i]`` (None: none; the pose is held).
    NaN rows before that first pose, and everywhere when there is none.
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
        out[i] = out[i - 1] if inc is None or j < k0 else out[j] @ inc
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


def localize(seq: Sequence, samples: Callable[[int, Frame], tuple[np.ndarray, np.ndarray]],
             cfg: LocalizeConfig, *, recorder=None, box: tuple[np.ndarray, np.ndarray] | None = None,
             progress: bool = True, max_frames: int | None = None, snapshot_every: int | None = None,
             estimate_sink=None) -> LocalizeResult:
    """Run the particle filter over ``seq`` with ``samples(i, frame) -> (R_M33, t_M3)`` as its measurement.

    Ground truth is optional: frames without it are localized as the others, and the metrics that need it use
    the frames that have it (``ground_truth_frames``; absent with ``metrics_absent`` saying why when none has).
    ``estimate_sink``: an object with ``write(stamp_ns, T_map_base, cov_6x6, (particles_R_N33, particles_t_N3),
    weights_N, T_odom_base)`` called once per frame (``sequences.ros2_estimate.EstimateBagWriter``); the odometry
    pose is the reader's own (``frame.flags["T_odom_cam"]``, a bag's /odom) or else the increments composed from
    the first frame, None where a frame has no odometry.
    """
    import time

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

    T_est = np.full((n, 4, 4), np.nan)
    T_gt = seq.poses_N44[:n].copy()
    has_gt = np.all(np.isfinite(T_gt), axis=(1, 2))
    T_single = np.full((n, 4, 4), np.nan)
    stamps = np.zeros(n)
    odometry: list[np.ndarray | None] = []
    odometry_from: list[int] = []
    per_frame: list[dict] = []
    events: list[tuple[int, str]] = []
    snapshots: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    kidnaps: list[int] = []
    found: list[int] = []  # the kidnappings found from ground truth and odometry (not flagged by the data)
    injections: list[dict] = []
    was_converged = False
    snap_every = snapshot_every or max(1, n // 6)
    elapsed = 0.0
    T_odom = np.eye(4)  # the odometry frame's pose of the camera, composed from the increments when not given
    for i in tqdm(range(n), desc=f"localize {seq.name}", unit="frame", disable=not progress):
        frame = seq[i]
        stamps[i] = frame.timestamp
        odo_from = int(frame.flags.get("odometry_from", i - 1))  # after an odometry gap: the last frame with it
        odometry.append(frame.T_prev_cur)
        odometry_from.append(odo_from)
        t0 = time.perf_counter()
        R_s, t_s = samples(i, frame)
        confidence = samples.confidence(i) if cfg.use_confidence and hasattr(samples, "confidence") else None
        frame_events: list[str] = []
        jump = (unseen_jump(T_gt[odo_from], T_gt[i], frame.T_prev_cur)
                if i > 0 and pf.initialized and odo_from >= 0 else None)
        if frame.kidnapped:
            kidnaps.append(i)
            frame_events.append("kidnapped (ground truth: the robot was carried away)")
        elif jump is not None and ((cfg.kidnap_jump_m > 0 and jump[0] > cfg.kidnap_jump_m)
                                   or (cfg.kidnap_jump_deg > 0 and jump[1] > cfg.kidnap_jump_deg)):
            kidnaps.append(i)
            found.append(i)
            frame_events.append(f"kidnapped (found: the ground truth moved {jump[0]:.2f} m / {jump[1]:.0f} deg "
                                "more than the odometry)")
        dt = float(frame.timestamp - stamps[i - 1]) if i > 0 else None
        if not pf.initialized:
            pf.initialize(*((R_s, t_s) if cfg.proposal == "cvae" else uniform(fcfg.n_particles)))
            frame_events.append(f"seeded {fcfg.n_particles} particles from the {cfg.proposal} proposal")
            odo = None
        else:
            odo = frame.T_prev_cur
            if odo is None and odometry[i - 1] is not None:  # said once, where a gap starts
                frame_events.append("odometry gap: predicting without odometry, the spread grown with the time")
        prop = (None, None)
        if fcfg.injection != "none":
            prop = (R_s, t_s) if cfg.proposal == "cvae" else uniform(len(R_s))
        res = pf.step(odo, R_s, t_s, *prop, dt_s=dt if odo is None and dt is not None and dt >= 0 else None,
                      confidence=confidence)
        elapsed += time.perf_counter() - t0
        T_est[i] = res.estimate.T_world_cam
        T_single[i] = _mean_pose(R_s, t_s)
        t_err, r_err = (float(v[0]) for v in pose_errors(T_est[i:i + 1], T_gt[i:i + 1]))
        if res.n_injected > 0:
            frame_events.append(f"re-injection: {res.n_injected} particles from the {cfg.proposal} proposal")
            injections.append({"frame": i, "timestamp": float(frame.timestamp), "particles": int(res.n_injected)})
        if res.injection_held_back:
            frame_events.append("re-injection held back: no unambiguous place named over enough frames"
                                if fcfg.injection_evidence_frames else
                                "re-injection held back: the view is ambiguous (ambiguity gate)")
        if res.converged and not was_converged:
            frame_events.append("converged")
        if was_converged and not res.converged:
            frame_events.append("lost: the belief spread out")
        was_converged = res.converged
        events += [(i, e) for e in frame_events]
        ps = pf.particles
        weights = pf.weights()
        if i % snap_every == 0 or frame.kidnapped:
            snapshots[i] = (ps.t_N3.copy(), weights.copy())
        w_ratio = res.w_fast / res.w_slow if res.w_slow and res.w_fast is not None else None
        cov = res.estimate.covariance_6x6()
        per_frame.append({"timestamp": float(frame.timestamp), "estimate": _pose_row(res.estimate.T_world_cam),
                          "covariance_6x6": [round(float(v), 9) for v in cov.ravel()],
                          "hypotheses": [{**_pose_row(h.T_world_cam), "weight": round(float(h.weight), 6)}
                                         for h in res.hypotheses],
                          "t_err_m": _finite_or_none(t_err), "r_err_deg": _finite_or_none(r_err),
                          "n_hypotheses": int(res.n_hypotheses),
                          "converged": bool(res.converged), "ess": float(res.ess),
                          "n_injected": int(res.n_injected), "injection_held_back": bool(res.injection_held_back),
                          "evidence_frames": int(res.evidence_frames), "confidence": confidence,
                          "top_weight": float(res.estimate.weight), "odometry": frame.T_prev_cur is not None})
        if estimate_sink is not None:
            T_given = frame.flags.get("T_odom_cam")
            if T_given is not None:
                T_odom_now = np.asarray(T_given, float)
            elif frame.T_prev_cur is not None and i > 0:
                T_odom_now = T_odom = T_odom @ frame.T_prev_cur
            else:
                T_odom_now = None if i > 0 else T_odom
            estimate_sink.write(int(round(frame.timestamp * 1e9)), res.estimate.T_world_cam, cov, (ps.R_N33, ps.t_N3),
                                weights, T_odom_now)
        recorder.log_frame(FrameLog(
            index=i, timestamp=frame.timestamp, image=frame.image, intrinsics=frame.intrinsics,
            T_world_cam_gt=frame.T_world_cam, T_world_cam_est=res.estimate.T_world_cam,
            samples_t_M3=t_s, particles_t_N3=ps.t_N3, particles_w_N=weights,
            hypotheses=[(h.T_world_cam, h.weight) for h in res.hypotheses],
            t_err_m=_finite_or_none(t_err), r_err_deg=_finite_or_none(r_err), ess=res.ess,
            n_hypotheses=res.n_hypotheses, w_ratio=w_ratio, n_injected=res.n_injected, confidence=confidence,
            events=frame_events))
    metrics = {
        "sequence": seq.name,
        "frames": int(n),
        "ground_truth_frames": int(has_gt.sum()),
        "proposal": cfg.proposal,
        "injection": fcfg.injection,
        # The measurement model the filter ran with: the settings', or fitted to the model's measured error.
        "measurement": {"bandwidth_trans_m": fcfg.bandwidth_trans_m, "bandwidth_rot_deg": fcfg.bandwidth_rot_deg,
                        "likelihood_power": fcfg.likelihood_power,
                        "calibrated": noise is not None and cfg.use_measurement_noise},
        "particles": fcfg.n_particles,
        "samples_per_frame": cfg.n_samples,
        "seconds_per_frame": elapsed / n,
        "frames_without_odometry": int(sum(o is None for o in odometry[1:])),
        "reinjections": injections,
        # Frames on which the ambiguity gate held re-injection back, and the longest run of them: a long run
        # means the filter wanted to relocalise and no view was unambiguous enough (FilterConfig).
        "injection_held_back_frames": int(sum(r["injection_held_back"] for r in per_frame)),
        "longest_held_back_run": longest_run([r["injection_held_back"] for r in per_frame]),
    }
    if has_gt.any():
        t_err_N, r_err_N = pose_errors(T_est, T_gt)
        s_t_N, s_r_N = pose_errors(T_single, T_gt)
        metrics.update(ground_truth_metrics(t_err_N, r_err_N, kidnaps, has_gt, cfg))
        converged = metrics["converged_frame"]
        after = has_gt & (np.arange(n) >= converged) if converged is not None else np.zeros(n, bool)
        T_dr = dead_reckoning(T_gt, odometry, odometry_from)
        d_t_N, _ = pose_errors(T_dr, T_gt)
        dr_ok = np.isfinite(d_t_N)
        # The odometry from the filter's own first estimate: what the images add once the filter is seeded.
        o_t_N, _ = pose_errors(dead_reckoning(T_est, odometry, odometry_from), T_gt)
        o_ok = np.isfinite(o_t_N)
        metrics.update({
            "kidnap_frames_found": found,  # of kidnap_frames, those found by LocalizeConfig.kidnap_jump_*
            # The single-image posterior alone (mean of its samples), on the same frames, for comparison.
            "single_frame_median_translation_m": float(np.median(s_t_N[has_gt])),
            "single_frame_median_rotation_deg": float(np.median(s_r_N[has_gt])),
            "single_frame_median_translation_after_convergence_m": (
                float(np.median(s_t_N[after])) if after.any() else None),
            # The odometry alone, integrated from the first ground-truth pose (blind to kidnappings): every
            # frame with ground truth, and the final error.
            "dead_reckoning_ate_rmse_m": float(np.sqrt(np.mean(d_t_N[dr_ok] ** 2))) if dr_ok.any() else None,
            "dead_reckoning_final_error_m": float(d_t_N[dr_ok][-1]) if dr_ok.any() else None,
            "odometry_from_first_estimate_ate_m": float(np.sqrt(np.mean(o_t_N[o_ok] ** 2))) if o_ok.any() else None,
            "filter_ate_all_frames_m": float(np.sqrt(np.mean(t_err_N[has_gt] ** 2))),
        })
        for row, st, sr in zip(per_frame, s_t_N, s_r_N, strict=True):
            row["single_frame_t_err_m"], row["single_frame_r_err_deg"] = _finite_or_none(st), _finite_or_none(sr)
    else:
        metrics["metrics_absent"] = NO_GROUND_TRUTH
    metrics["per_frame"] = per_frame
    return LocalizeResult(metrics, stamps, T_est, T_gt, snapshots, events, elapsed / n)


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

        pf = result.metrics["per_frame"]

        def series(key):
            return np.array([np.nan if r[key] is None else r[key] for r in pf], dtype=float)

        summary_figure(outputs.tmp("--figure"), result.T_gt_N44[:, :3, 3], result.T_est_N44[:, :3, 3],
                       series("t_err_m"), series("r_err_deg"), result.snapshots, result.events,
                       title=f"{result.metrics['sequence']}: "
                       f"{result.metrics['proposal']} proposal, {result.metrics['injection']} injection",
                       weight_N=series("top_weight"),
                       confidence_N=series("confidence") if pf and pf[0]["confidence"] is not None else None)
