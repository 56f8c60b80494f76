"""The particle filter over SE(3): predict (odometry), weight (KDE of pose samples), estimate, resample with
Augmented-MCL re-injection from proposal samples.

One ``step`` runs, in this order:
1. predict: every particle moves by ``T_prev_cur`` plus AMCL-style noise (``motion.py``);
2. weight: particle i gets l_i^beta, l_i the normalised KDE likelihood of this frame's measurement samples
   (``measurement.py``);
   the mean of l^beta under the prior weights (the "mean likelihood", ~1 while tracking,
   ``outlier_weight ** beta`` when every particle is far from every sample) updates w_slow/w_fast;
3. estimate: hypotheses from the weighted posterior (``estimate.py``), before resampling and injection
   (resampling only adds Monte-Carlo noise; injection changes the distribution on purpose);
4. resample when the effective sample size is below ``ess_threshold * N`` or particles are injected; the
   injected particles are proposal samples of THIS frame (the next predict moves them on with the odometry
   like every other particle), perturbed by ``seed_spread_scale`` kernel bandwidths, and replace random
   slots of the resampled set; then all weights are 1/N. With the ambiguity gate on
   (``injection_min_top_share``, on by default), a frame whose proposal samples split between modes injects
   nothing.

Tempering (``likelihood_power`` beta = 0.3 by default). The samples of consecutive frames come from one
network looking at nearly the same image: they are far from independent measurements, and multiplying
their likelihoods as if they were makes the filter overconfident. In the oracle tests of
``tests/filter/test_oracle.py`` (4 symmetric modes, 40 ambiguous frames) the full product (beta = 1) let one
mode take 0.8 of the weight and others drop below 0.01 by Monte-Carlo drift alone (narrower particle clouds
score higher every frame, and keep scoring higher); with beta = 0.3 and the floors of ``MotionNoise`` every
mode kept >= 0.13 over 10 seeds, while a landmark view still gives a wrong mode a factor
(1/outlier_weight)^beta = 1.6 less weight per frame (eps = 0.2; 2.0 with eps = 0.1, 2.5 with eps = 0.05, which
the exact posterior of the oracle tests could afford: a learned one misses the true mode for runs of frames).
The same drift is why particles are seeded at half a bandwidth from the samples rather than a full one
(``seed_spread_scale``).

Augmented MCL (Thrun, Burgard, Fox, Probabilistic Robotics, table 8.3): w_slow += alpha_slow (L - w_slow),
w_fast += alpha_fast (L - w_fast), inject a fraction max(0, 1 - w_fast / w_slow) (plus
``constant_injection``, capped at ``max_injection``). Both averages start at the first frame's L (not at 0
as in the book, which would need a warm-up). alpha_slow = 0.02 (time constant ~50 frames, ~3 s at 15 Hz),
alpha_fast = 0.3 (~3 frames): after a kidnapping L falls from ~0.9 to ~0.6 (eps^beta) and particles are injected from
the next frame on; single odd frames move w_fast too little to inject much. A drop of L also happens when a
measurement eliminates part of a multi-modal belief (a landmark comes into view): injection from the
proposal then adds particles at the modes the measurement supports, which is harmless.
"""

from __future__ import annotations

import math
import time
import typing
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from pydantic import ConfigDict, Field

from reloc_io.settings import Settings

from .errors import FilterError
from .estimate import Hypothesis, cluster_hypotheses
from .evidence import PlaceTrack, belief_support, top_mode
from .kernels import rotation_errors
from .measurement import kde_likelihood, logsumexp, sample_modes, top_mode_share
from .motion import MotionNoise, predict
from .proposal import draw_from_samples, gaussian_poses
from .resample import ResampleBackend, ResampleMethod, resample_indexes
from .se3 import make_T, rotation_angle

InjectionMode = typing.Literal["augmented", "constant", "none"]
INJECTION_MODES = typing.get_args(InjectionMode)

_BLAS = None  # threadpoolctl controllers of the loaded OpenBLAS libraries, found at the first step


@contextmanager
def _blas_limit(n_threads: int | None):
    """Run with numpy's OpenBLAS limited to ``n_threads`` (None: no limit).

    Why: OpenBLAS's own threads (2 by default here) run inside our KDE threads and on a shared 2-core machine
    they oversubscribe the cores; a step measured 20 ms with 2 BLAS threads against 6 ms with 1. The filter
    parallelises by itself (``n_threads``), so BLAS runs single-threaded inside a step. Only OpenBLAS is
    touched (torch's OpenMP pool is left alone); without threadpoolctl installed this does nothing.
    """
    global _BLAS
    if n_threads is not None and _BLAS is None:
        try:
            from threadpoolctl import ThreadpoolController  # lazily: inspecting the loaded libraries costs ms
        except ImportError:
            _BLAS = []
        else:
            _BLAS = ThreadpoolController().select(internal_api="openblas").lib_controllers
    libs = [] if n_threads is None else _BLAS
    saved = [lib.num_threads for lib in libs]
    for lib in libs:
        lib.set_num_threads(n_threads)  # direct calls: ~2 us, against ~60 us for ThreadpoolController.limit
    try:
        yield
    finally:
        for lib, n in zip(libs, saved, strict=True):
            lib.set_num_threads(n)


class FilterConfig(Settings):
    """The particle filter: particles, motion and measurement models, re-injection, resampling, estimate."""

    model_config = ConfigDict(frozen=False, validate_assignment=True)
    settings_error: ClassVar[type[Exception]] = FilterError
    settings_where: ClassVar[str] = "FilterConfig"
    settings_field: ClassVar[str] = "{where}.{path}"

    # --- particles and randomness
    n_particles: int = Field(2000, ge=1, description="N, the number of particles")
    n_threads: int = Field(1, ge=1, description="threads for the KDE rows (numpy releases the GIL); 2 pays only "
                           "on idle cores")
    blas_threads: int | None = Field(1, ge=1, description="numpy's BLAS threads during a step (threadpoolctl); "
                                     "null: leave them alone")
    # --- motion model (AMCL alphas, same meaning as sequences/odometry.py; floors added in quadrature)
    motion: MotionNoise = Field(default_factory=MotionNoise, strict=False, description="the motion model's noise")
    # --- measurement model (KDE of the pose samples)
    bandwidth_trans_m: float = Field(0.15, gt=0, description="h: std of the Gaussian translation kernel, m")
    bandwidth_rot_deg: float = Field(8.0, gt=0, description="s: std (small angles) of the chordal rotation kernel, "
                                     "degrees")
    # eps in (0, 1): mixture weight of the outlier term; caps a frame's likelihood ratio at ~1/eps, so that a
    # learned posterior that misses the true mode on a run of similar frames cannot wipe out the belief.
    # 0.2 with the 0.9 gate below: chosen together on the tuning sequences 0-39 for the cpu recipe's
    # critic-sampled proposal (archive: cpu-recipe; 0.1 with gate 0.8 before, archive: kidnap-modebal).
    outlier_weight: float = Field(0.2, gt=0, lt=1, description="eps: mixture weight of the outlier term of the "
                                  "likelihood")
    # The floor of an ambiguous frame (its largest sample mode under ambiguous_top_share of the samples; None:
    # outlier_weight on every frame). A learned posterior misses true modes of ambiguous views (the ceiling's
    # views without a landmark: about half of them), so such a frame's samples say little against a pose far
    # from all of them, while a frame whose samples name one place says much. Without it a filter on a
    # look-alike copy that sees a landmark every few frames stays there: the ambiguous frames between, whose
    # samples miss the true place, outvote the landmark frames. Off by default: it also mutes the ambiguous frames
    # that drop a kidnapped filter's stale belief, and no value won on both tuning layouts (archive: ambiguous-floor).
    ambiguous_outlier_weight: float | None = Field(None, gt=0, lt=1, description="eps of an ambiguous frame "
                                                   "(null: outlier_weight on every frame)")
    # True: Augmented MCL's lost signal reads every frame with outlier_weight as its floor, so a kidnapping into
    # a region of ambiguous views still drops it (the ambiguity gate then waits for a view that names a place);
    # False: it reads the likelihood that weighs the particles.
    ambiguous_lost_signal_base: bool = Field(True, description="Augmented MCL's averages read ambiguous frames "
                                             "with outlier_weight as the floor")
    # None: the ambiguous floor on every ambiguous frame; a number: only while the filter is not lost, i.e. while
    # Augmented MCL's injection fraction 1 - w_fast / w_slow (before the frame) is at most this. A kidnapped
    # filter then reads the ambiguous frames at full strength (their samples all miss its stale belief).
    ambiguous_floor_max_lost: float | None = Field(None, ge=0, le=1, description="ambiguous floor only while "
                                                   "1 - w_fast / w_slow is at most this (null: always)")
    ambiguous_top_share: float = Field(0.9, ge=0, le=1, description="a frame is ambiguous when its largest "
                                       "sample mode holds under this share (for ambiguous_outlier_weight)")
    likelihood_power: float = Field(0.3, gt=0, le=1, description="beta: weights use l^beta (tempering; see the "
                                    "module docstring)")
    kde_max_samples: int | None = Field(256, ge=1, description="random subset of the samples used by the KDE "
                                        "(null: all)")
    # Mode balancing (measurement.py, _mode_balanced): the samples are clustered into modes (cells of
    # mode_cell_m, rotations split at mode_rot_deg) and each mode's share of the samples enters the
    # likelihood as (share / largest share) ** mode_weight_power; 1 = the plain KDE, 0 = every proposed mode
    # fully supported. Modes under mode_min_fraction of the samples are scaled down.
    mode_weight_power: float = Field(0.25, ge=0, le=1, description="mode balancing: a mode enters as (share / "
                                     "largest share) ** this; 1: the plain KDE")
    mode_cell_m: float = Field(0.3, gt=0, description="mode balancing: translation cell of a mode, m")
    mode_rot_deg: float = Field(30.0, gt=0, description="mode balancing: rotations further apart split a mode, "
                                "degrees")
    mode_min_fraction: float = Field(0.05, gt=0, le=1, description="mode balancing: modes under this share of the "
                                     "samples are scaled down")
    kde_n_reference: int = Field(64, ge=1, description="samples at which the KDE's own mean density p_bar is "
                                 "estimated")
    check_rotations: bool = Field(True, description="reject (FilterError) sample rotations that are not rotations")
    rotation_tol: float = Field(1e-2, gt=0, description="max |R^T R - I| accepted by that check")
    # --- seeding and re-injection
    seed_spread_scale: float = Field(0.5, ge=0, description="initial / injected particles: samples perturbed by "
                                     "this many kernel bandwidths")
    injection: InjectionMode = Field("augmented", description="re-injection rule: Augmented MCL, a constant "
                                     "fraction, or none")
    alpha_slow: float = Field(0.02, gt=0, le=1, description="rate of the slow running average of the mean "
                              "likelihood (~50 frames)")
    alpha_fast: float = Field(0.3, gt=0, le=1, description="rate of the fast running average (~3 frames)")
    constant_injection: float = Field(0.0, ge=0, le=1, description="fraction injected every step (\"constant\"; "
                                      "added in \"augmented\")")
    max_injection: float = Field(0.5, ge=0, le=1, description="never replace more than this fraction of the "
                                 "particles in one step")
    # Ambiguity gate (0 turns it off: inject from every frame, the book's rule). Inject only from frames whose
    # proposal samples are unambiguous: their largest mode (the clustering of the mode-balanced KDE, on up to
    # kde_max_samples of them) holds at least this share. A view that fits several copies of the room proposes
    # the copies the network happens to find, and particles injected there can start the filter on a wrong
    # copy; with the gate a kidnapped robot waits for a view that names its place. The price: a robot carried
    # into a region with no unique view keeps its old belief until it sees one (``StepResult.
    # injection_held_back`` says so on every such frame). 0.9 (with outlier_weight 0.2) was chosen on the
    # tuning sequences (archive: cpu-recipe; 0.8 for the older proposal, archive: kidnap-gate). The uniform
    # proposal is never gated (reloc's pipeline).
    injection_min_top_share: float = Field(0.9, ge=0, le=1, description="ambiguity gate: inject only from frames "
                                           "whose largest proposal mode holds this share (0: off)")
    # Evidence over time (filter/evidence.py; 0 turns it off, leaving Augmented MCL's rule and the gate): a lost
    # filter injects only once the proposal has named one place, moved by the odometry, on this many consecutive
    # unambiguous frames (within evidence_gate_m / evidence_gate_deg from frame to frame), and only where the
    # belief holds under injection_max_belief_support of its weight (within belief_gate_m), and only from that
    # place's samples. One confident frame, or frames whose proposals jump around (a view off the training path),
    # inject nothing.
    injection_evidence_frames: int = Field(0, ge=0, description="evidence rule: consecutive unambiguous frames "
                                           "naming one place before a lost filter injects (0: off)")
    evidence_gate_m: float = Field(0.3, gt=0, description="evidence rule: the place may move this much from frame "
                                   "to frame, m")
    evidence_gate_deg: float = Field(20.0, gt=0, description="evidence rule: ... and this much in rotation, degrees")
    injection_max_belief_support: float = Field(0.1, ge=0, le=1, description="evidence rule: inject only where the "
                                                "belief holds under this share of its weight")
    belief_gate_m: float = Field(0.3, gt=0, description="evidence rule: ... within this distance of the place, m")
    # Lost by the likelihood itself (0: off; with the evidence rule only): a filter whose fast mean likelihood is
    # under this also counts as lost, and injects evidence_injection of the particles at a place the evidence
    # names. Augmented MCL cannot see a filter that locked onto a look-alike copy: its slow average sinks to the
    # same low level, and w_fast / w_slow returns to 1.
    lost_likelihood: float = Field(0.0, ge=0, le=1, description="evidence rule: a fast mean likelihood under this "
                                   "also counts as lost (0: off)")
    evidence_injection: float = Field(0.25, ge=0, le=1, description="evidence rule: fraction of the particles "
                                      "injected at the place the evidence names")
    # True: Augmented MCL's own injections also wait for the evidence (the rule replaces the book's); False: they
    # go on as without the rule (with the ambiguity gate), and besides them the evidence alone, whatever the
    # likelihood, injects evidence_injection of the particles at the place it names (lost_likelihood unused).
    augmented_needs_evidence: bool = Field(True, description="evidence rule: Augmented MCL's own injections also "
                                           "wait for the evidence")
    # --- resampling
    resample_method: ResampleMethod = Field("systematic", description="resampling algorithm")
    resample_backend: ResampleBackend = Field("numpy", description="\"numpy\" (vectorised, same draws) or "
                                              "\"filterpy\" (see resample.py)")
    ess_threshold: float = Field(0.5, ge=0, le=1, description="resample when ESS < this * N")
    # --- estimate
    cluster_cell_m: float = Field(0.3, gt=0, description="translation grid cell for clustering particles into "
                                  "hypotheses, m")
    cluster_rot_deg: float = Field(30.0, gt=0, description="rotations further apart than this split a translation "
                                   "cluster, degrees")
    cluster_min_cell_weight: float = Field(1e-3, ge=0, le=1, description="lighter grid cells do not connect "
                                           "clusters (stray particles)")
    hypothesis_min_weight: float = Field(0.02, ge=0, le=1, description="hypotheses lighter than this are not "
                                         "reported / counted")
    converged_weight: float = Field(0.8, ge=0, le=1, description="converged: top hypothesis weight >= this ...")
    converged_trans_std_m: float = Field(0.3, gt=0, description="... and its translation std (largest axis) < "
                                         "this, m")
    # Continuity of the reported estimate: the hypothesis that continues the previous estimate (moved by the
    # odometry; within persistence_gate_m / persistence_gate_deg) stays the estimate while its weight is at
    # least ``estimate_persistence`` times the heaviest one's; 0 reports the heaviest hypothesis every frame.
    # Without it, two hypotheses of similar weight (a learned posterior missing the true mode for a few
    # frames, Augmented MCL injecting at its wrong modes) make the estimate jump between them.
    estimate_persistence: float = Field(0.5, ge=0, le=1, description="the estimate continuing the previous one "
                                        "stays while it weighs this much of the heaviest (0: off)")
    persistence_gate_m: float = Field(0.5, gt=0, description="... continuing: within this distance, m")
    persistence_gate_deg: float = Field(30.0, gt=0, description="... and this rotation, degrees")


@dataclass
class ParticleSet:
    """Particles as camera-to-world poses (T_world_cam) with log weights (normalised: logsumexp = 0)."""

    R_N33: np.ndarray
    t_N3: np.ndarray
    log_w_N: np.ndarray

    def __len__(self) -> int:
        return len(self.log_w_N)

    def weights(self) -> np.ndarray:
        """Normalised weights (N,), summing to 1."""
        w = np.exp(self.log_w_N - self.log_w_N.max())
        return w / w.sum()

    def poses_N44(self) -> np.ndarray:
        return make_T(self.R_N33, self.t_N3)

    def copy(self) -> ParticleSet:
        return ParticleSet(self.R_N33.copy(), self.t_N3.copy(), self.log_w_N.copy())


@dataclass
class StepResult:
    estimate: Hypothesis  # the reported hypothesis (the heaviest, or the one continuing the last estimate)
    hypotheses: list[Hypothesis]  # every hypothesis of weight >= hypothesis_min_weight, heaviest first
    n_hypotheses: int  # how many hypotheses reach hypothesis_min_weight
    converged: bool  # estimate weight >= converged_weight and its translation std < converged_trans_std_m
    ess: float  # effective sample size of the posterior weights, before resampling
    w_fast: float | None  # Augmented-MCL running averages of the mean likelihood after this step (None
    w_slow: float | None  # until the first frame with a valid sample)
    n_injected: int  # particles replaced by proposal samples in this step
    injection_held_back: bool  # Augmented MCL wanted to inject, the ambiguity gate held it back
    resampled: bool
    mean_likelihood: float | None  # sum_i w_prior_i * l_i ** beta (what the Augmented-MCL averages read: with
    # outlier_weight's floor on an ambiguous frame, see ambiguous_lost_signal_base); None: no valid sample
    n_samples_used: int  # measurement samples that entered the KDE (after dropping NaN rows, subsampling)
    evidence_frames: int = 0  # consecutive frames the proposal has named one place (the evidence rule)
    outlier_weight: float | None = None  # the measurement's floor this frame (None: no valid sample)
    timings_ms: dict[str, float] = field(default_factory=dict)  # wall time of each part of the step


def _check_samples(R, t, name: str, cfg: FilterConfig) -> tuple[np.ndarray, np.ndarray]:
    """Valid (R (M, 3, 3), t (M, 3)) float64 rows of a sample set.

    Rows holding NaN or inf are DROPPED (a generative model can emit one bad sample; it should not stop the
    run); wrong shapes, or rotations that are not rotations, raise FilterError.
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise FilterError(f"{name}_R_M33: expected shape (M, 3, 3), got {R.shape}")
    if t.shape != (len(R), 3):
        raise FilterError(f"{name}_t_M3: expected shape ({len(R)}, 3) to match {name}_R_M33, got {t.shape}")
    M = len(R)
    Rf = R.reshape(M, 9)
    if not (np.isfinite(Rf.sum()) and np.isfinite(t.sum())):  # fast path: a finite sum means finite entries
        ok = np.isfinite(Rf).all(axis=1) & np.isfinite(t).all(axis=1)
        R, t = R[ok], t[ok]
    if cfg.check_rotations and len(R):
        err, det = rotation_errors(np.ascontiguousarray(R))  # |R^T R - I| and det R of every sample, compiled
        bad = (err > cfg.rotation_tol) | (det < 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FilterError(f"{name}_R_M33[{i}] (after dropping non-finite rows) is not a rotation: "
                              f"|R^T R - I| = {err[i]:.3g}, det = {det[i]:.3f}; expected an "
                              f"orthonormal matrix with det +1 (tolerance {cfg.rotation_tol})")
    return R, t


def _check_T(T, name: str) -> np.ndarray | None:
    if T is None:
        return None
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise FilterError(f"{name}: expected a finite (4, 4) transform or None, got shape {T.shape}"
                          + ("" if T.shape != (4, 4) else " with NaN/inf"))
    return T


class ParticleFilter:
    """Particle filter over SE(3) whose measurements and proposals are pose samples (arrays)."""

    def __init__(self, config: FilterConfig, rng: np.random.Generator):
        """``rng``: the filter's one generator (motion noise, KDE subsets, resampling, injection slots)."""
        self.config = config
        self.rng = rng
        self._ps: ParticleSet | None = None
        self.w_slow: float | None = None  # Augmented-MCL averages; set by the first measurement
        self.w_fast: float | None = None
        self._last_estimate: np.ndarray | None = None  # T_world_cam reported by the previous step
        self._place = PlaceTrack()  # the place the proposal names over time (the evidence rule)

    # ---- state ---------------------------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._ps is not None

    @property
    def particles(self) -> ParticleSet:
        """A copy of the particles (for visualisation); normalised weights via ``.weights()``."""
        return self._require().copy()

    def weights(self) -> np.ndarray:
        return self._require().weights()

    def _require(self) -> ParticleSet:
        if self._ps is None:
            raise FilterError("ParticleFilter: call initialize(R_M33, t_M3) before step()")
        return self._ps

    def _spread(self) -> tuple[float, float]:
        c = self.config
        return c.seed_spread_scale * c.bandwidth_trans_m, c.seed_spread_scale * c.bandwidth_rot_deg

    # ---- API -----------------------------------------------------------------------------------------------
    def initialize(self, R_M33, t_M3) -> None:
        """Seed N particles from proposal samples (each perturbed by the kernel bandwidth)."""
        R, t = _check_samples(R_M33, t_M3, "initialize", self.config)
        if len(R) == 0:
            raise FilterError("initialize: no valid sample (all rows empty or non-finite)")
        self._seed(*draw_from_samples(R, t, self.config.n_particles, self.rng, *self._spread()))

    def initialize_at(self, T_world_cam_44, covariance_66) -> None:
        """Seed N particles about a given pose (an initial pose from outside: an operator's estimate, another
        localizer's), drawn from a Gaussian with ``covariance_66`` in ROS's PoseWithCovariance order (x, y, z,
        rotation about world X, Y, Z; m^2, rad^2; ``proposal.gaussian_poses``). Forgets the belief, the
        Augmented-MCL averages and the evidence, as ``initialize`` does."""
        self._seed(*gaussian_poses(T_world_cam_44, covariance_66, self.config.n_particles, self.rng))

    def _seed(self, R_N33: np.ndarray, t_N3: np.ndarray) -> None:
        """Equal-weight particles at these poses, and nothing remembered of an earlier belief."""
        self._ps = ParticleSet(R_N33, t_N3, np.full(len(R_N33), -math.log(len(R_N33))))
        self.w_slow = self.w_fast = None
        self._last_estimate = None
        self._place = PlaceTrack()

    def injection_fraction(self) -> float:
        c = self.config
        if c.injection == "none":
            return 0.0
        f = c.constant_injection
        if c.injection == "augmented" and self.w_slow:
            f += max(0.0, 1.0 - self.w_fast / self.w_slow)
        return min(f, c.max_injection)

    def _choose_estimate(self, hyps: list[Hypothesis], T_prev_cur: np.ndarray | None) -> Hypothesis:
        """The heaviest hypothesis, unless the one continuing the last estimate still weighs enough."""
        c = self.config
        best = hyps[0]
        if self._last_estimate is not None and c.estimate_persistence > 0 and len(hyps) > 1:
            T_pred = self._last_estimate if T_prev_cur is None else self._last_estimate @ T_prev_cur
            gate_rad = math.radians(c.persistence_gate_deg)
            for h in hyps:  # heaviest first: the first one inside the gate is the continuing hypothesis
                T_h = h.T_world_cam
                near = np.linalg.norm(T_h[:3, 3] - T_pred[:3, 3]) < c.persistence_gate_m
                if near and rotation_angle(T_h[:3, :3], T_pred[:3, :3]) < gate_rad:
                    if h.weight >= c.estimate_persistence * best.weight:
                        best = h
                    break
        self._last_estimate = best.T_world_cam
        return best

    def step(self, T_prev_cur, meas_R_M33, meas_t_M3, proposal_R=None, proposal_t=None, *,
             dt_s: float | None = None, confidence: float | None = None) -> StepResult:
        """One filter update for one frame; see the module docstring for the order of operations.

        ``T_prev_cur``: odometry increment (T_world_cur = T_world_prev @ T_prev_cur) or None (diffusion only;
        ``dt_s``, the seconds since the previous frame, grows that diffusion with the time elapsed).
        ``confidence`` in [0, 1] (None: 1): how much this frame's measurement is trusted; the likelihood is
        tempered by it (power ``likelihood_power * confidence``), so an unfamiliar view (0) leaves the weights,
        the Augmented-MCL averages and so the injection as they were.
        ``meas_*``: this frame's pose samples (camera-to-world) that weight the particles.
        ``proposal_*``: samples to inject from (None: no injection this step).
        Sample rows holding NaN or inf are dropped (``n_samples_used`` says how many remained); with none left
        the measurement update is skipped (weights unchanged, ``mean_likelihood`` None). Wrong shapes and
        matrices that are not rotations raise FilterError.
        """
        with _blas_limit(self.config.blas_threads):
            return self._step(T_prev_cur, meas_R_M33, meas_t_M3, proposal_R, proposal_t, dt_s, confidence)

    def _weigh(self, R, t, mR, mt):
        c = self.config
        ambiguous_eps = c.ambiguous_outlier_weight
        if ambiguous_eps is not None and c.ambiguous_floor_max_lost is not None and self.w_slow:
            if 1.0 - self.w_fast / self.w_slow > c.ambiguous_floor_max_lost:
                ambiguous_eps = None  # lost: every frame at full strength
        return kde_likelihood(R, t, mR, mt, bandwidth_trans_m=c.bandwidth_trans_m,
                              bandwidth_rot_deg=c.bandwidth_rot_deg, outlier_weight=c.outlier_weight,
                              rng=self.rng, max_samples=c.kde_max_samples, n_reference=c.kde_n_reference,
                              n_threads=c.n_threads, mode_weight_power=c.mode_weight_power,
                              mode_cell_m=c.mode_cell_m, mode_rot_deg=c.mode_rot_deg,
                              mode_min_fraction=c.mode_min_fraction,
                              ambiguous_outlier_weight=ambiguous_eps,
                              ambiguous_top_share=c.ambiguous_top_share)

    def _step(self, T_prev_cur, meas_R_M33, meas_t_M3, proposal_R, proposal_t, dt_s, confidence) -> StepResult:
        c = self.config
        ps = self._require()
        clock = time.perf_counter
        t0 = clock()
        T = _check_T(T_prev_cur, "T_prev_cur")
        mR, mt = _check_samples(meas_R_M33, meas_t_M3, "meas", c)
        if proposal_R is not None or proposal_t is not None:
            if proposal_R is None or proposal_t is None:
                raise FilterError("step: give both proposal_R and proposal_t, or neither")
            # The same arrays as the measurement (the usual CVAE case) need no second check.
            same = proposal_R is meas_R_M33 and proposal_t is meas_t_M3
            pR, pt = (mR, mt) if same else _check_samples(proposal_R, proposal_t, "proposal", c)
        else:
            pR = pt = None
        N = len(ps)
        t1 = clock()

        if dt_s is not None and not (np.isfinite(dt_s) and dt_s >= 0):
            raise FilterError(f"step: dt_s: expected seconds >= 0 or None, got {dt_s!r}")
        if confidence is not None and not (np.isfinite(confidence) and 0 <= confidence <= 1):
            raise FilterError(f"step: confidence: expected a number in [0, 1] or None, got {confidence!r}")
        trust = 1.0 if confidence is None else float(confidence)  # how much this frame's measurement counts
        power = c.likelihood_power * trust
        R, t = predict(ps.R_N33, ps.t_N3, T, c.motion, self.rng, dt_s)
        t2 = clock()
        log_w = ps.log_w_N
        mean_lik = None
        n_used = 0
        floor = None
        if len(mR):
            kde = self._weigh(R, t, mR, mt)
            n_used, floor = kde.n_samples, kde.outlier_weight
            log_post = log_w + power * kde.log_l_N
            log_evidence = logsumexp(log_post)  # log sum_i w_prior_i l_i^beta (log_w is normalised)
            mean_lik = math.exp(log_evidence)
            if kde.log_l_base_N is not None and c.ambiguous_lost_signal_base:
                mean_lik = math.exp(logsumexp(log_w + power * kde.log_l_base_N))
            log_w = log_post - log_evidence
            # A frame trusted less moves the averages less (an unfamiliar view, confidence 0, not at all).
            if self.w_slow is None and trust > 0:
                self.w_slow = self.w_fast = mean_lik
            if self.w_slow is not None:
                self.w_slow += trust * c.alpha_slow * (mean_lik - self.w_slow)
                self.w_fast += trust * c.alpha_fast * (mean_lik - self.w_fast)
        w = np.exp(log_w)
        w /= w.sum()
        ess = float(1.0 / np.dot(w, w))
        t3 = clock()

        hyps = cluster_hypotheses(R, t, w, cell_m=c.cluster_cell_m, rot_split_deg=c.cluster_rot_deg,
                                  min_weight=c.hypothesis_min_weight, min_cell_weight=c.cluster_min_cell_weight)
        top = self._choose_estimate(hyps, T)
        converged = top.weight >= c.converged_weight and top.trans_std_m < c.converged_trans_std_m
        t4 = clock()

        inj_fraction = self.injection_fraction()
        n_inj = int(round(inj_fraction * N)) if pR is not None and len(pR) else 0
        held_back = False
        inject_R, inject_t = pR, pt
        evidence = c.injection_evidence_frames > 0 and c.injection != "none"
        if evidence and c.augmented_needs_evidence:
            n_inj, held_back, inject_R, inject_t = self._evidence(T, pR, pt, R, t, w, inj_fraction)
        else:
            if n_inj and c.injection_min_top_share > 0:
                sR, st = self._proposal_subset(pR, pt)
                if top_mode_share(sR, st, c.mode_cell_m, c.mode_rot_deg) < c.injection_min_top_share:
                    n_inj, held_back = 0, True
            if evidence:  # the evidence rule besides Augmented MCL: the larger injection of the two
                n_ev, _, eR, et = self._evidence(T, pR, pt, R, t, w, 0.0, by_evidence=True)
                if n_ev > n_inj:
                    n_inj, held_back, inject_R, inject_t = n_ev, False, eR, et
        resampled = ess < c.ess_threshold * N or n_inj > 0
        if resampled:
            idx = resample_indexes(w, self.rng, c.resample_method, c.resample_backend)
            R, t = R[idx], t[idx]
            log_w = np.full(N, -math.log(N))
            if n_inj:
                slots = self.rng.choice(N, size=n_inj, replace=False)
                R[slots], t[slots] = draw_from_samples(inject_R, inject_t, n_inj, self.rng, *self._spread())
        self._ps = ParticleSet(R, t, log_w)
        t5 = clock()
        timings = {"check": t1 - t0, "predict": t2 - t1, "weight": t3 - t2, "estimate": t4 - t3,
                   "resample": t5 - t4, "total": t5 - t0}
        return StepResult(estimate=top, hypotheses=hyps,
                          n_hypotheses=sum(h.weight >= c.hypothesis_min_weight for h in hyps),
                          converged=bool(converged), ess=ess, w_fast=self.w_fast, w_slow=self.w_slow,
                          n_injected=n_inj, injection_held_back=held_back, resampled=bool(resampled),
                          mean_likelihood=mean_lik, n_samples_used=n_used, evidence_frames=self._place.frames,
                          outlier_weight=floor,
                          timings_ms={k: v * 1e3 for k, v in timings.items()})

    def _proposal_subset(self, pR, pt):
        """Up to ``kde_max_samples`` of the proposal samples, drawn without replacement (all if fewer): what
        the ambiguity gate and the evidence rule cluster."""
        m = len(pR) if self.config.kde_max_samples is None else min(len(pR), self.config.kde_max_samples)
        if m < len(pR):
            sub = self.rng.choice(len(pR), size=m, replace=False)
            return pR[sub], pt[sub]
        return pR, pt

    def _evidence(self, T_prev_cur, pR, pt, R, t, w, inj_fraction, by_evidence=False):
        """The evidence rule (filter/evidence.py): (particles to inject, held back, the samples to inject from).
        ``by_evidence``: the evidence alone says lost (the rule run besides Augmented MCL), not only the
        likelihood."""
        c = self.config
        mode = None
        if pR is not None and len(pR):
            pR, pt = self._proposal_subset(pR, pt)
            mode = top_mode(pR, pt, sample_modes(pR, pt, c.mode_cell_m, c.mode_rot_deg))
        self._place.update(T_prev_cur, mode, min_share=c.injection_min_top_share, gate_m=c.evidence_gate_m,
                           gate_deg=c.evidence_gate_deg)
        by_likelihood = by_evidence or (c.lost_likelihood > 0 and self.w_fast is not None
                                        and self.w_fast < c.lost_likelihood)
        if mode is None or not (inj_fraction > 0 or by_likelihood):
            return 0, False, pR, pt  # not lost (or nothing to inject from)
        fraction = max(inj_fraction, c.evidence_injection if by_likelihood else 0.0)
        n_inj = int(round(min(fraction, c.max_injection) * len(w)))
        enough = self._place.frames >= c.injection_evidence_frames
        if not n_inj or not enough or belief_support(R, t, w, self._place.T_world_cam, c.belief_gate_m,
                                                     c.evidence_gate_deg) >= c.injection_max_belief_support:
            return 0, bool(n_inj and inj_fraction > 0), pR, pt  # held back: Augmented MCL wanted to inject
        return n_inj, False, pR[mode.members_M], pt[mode.members_M]
