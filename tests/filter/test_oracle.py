"""The filter on a scene with known posterior modes, fed oracle samples (draws around the true modes).

Frames 0-39: the view is ambiguous between 4 symmetric copies of the pose (3 lattice translations and a
180-degree turn); frames 40-59: a landmark is in view, one mode; frame 60: the robot is kidnapped (the pose
jumps, odometry reports ordinary motion); frames 60-89: landmark in view at the new place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from filter import FilterConfig, ParticleFilter, StepResult

from .oracle import (
    LatticeWorld,
    nearest_hypothesis,
    noisy_increment,
    oracle_samples,
    pose,
    pose_error,
    unicycle_increment,
)

AMBIGUOUS_UNTIL, KIDNAP_AT, N_FRAMES = 40, 60, 90


@dataclass
class Frame:
    T_gt: np.ndarray
    modes: np.ndarray
    result: StepResult


def run_scenario(seed: int = 0, n_frames: int = N_FRAMES, **config) -> list[Frame]:
    rng = np.random.default_rng([seed, 17])
    world = LatticeWorld()
    T = pose(0.4, 0.3, 0.2)
    inc = unicycle_increment(0.5, 0.3, 1 / 15)
    pf = ParticleFilter(FilterConfig(**config), np.random.default_rng(seed))
    out = []
    for f in range(n_frames):
        if f == KIDNAP_AT:
            T = pose(3.3, -1.6, 2.0)
        elif f > 0:
            T = T @ inc
        modes = world.modes(T, ambiguous=f < AMBIGUOUS_UNTIL)
        sR, st = oracle_samples(modes, 1000, rng)
        if f == 0:
            pf.initialize(sR, st)
        odometry = None if f == 0 else noisy_increment(inc, rng)
        result = pf.step(odometry, sR, st, sR, st)  # the proposal is the same sampler, as with a CVAE
        out.append(Frame(T, modes, result))
    return out


def mode_weights(frame: Frame) -> list[float]:
    """Weight of the heaviest hypothesis near each true mode (0 when none is near)."""
    hyps = frame.result.hypotheses
    return [(h.weight if (h := nearest_hypothesis(hyps, m, 0.25, 10.0)) else 0.0) for m in frame.modes]


def first_recovery(frames: list[Frame], start: int) -> int | None:
    """First frame from ``start`` on where the filter is converged on the truth and stays so."""
    good = [f.result.converged and pose_error(f.result.estimate.T_world_cam, f.T_gt)[0] < 0.1
            for f in frames[start:]]
    for i in range(len(good)):
        if all(good[i:]):
            return start + i
    return None


@pytest.fixture(scope="module")
def augmented():
    return run_scenario(injection="augmented")


def test_every_mode_stays_alive_while_ambiguous(augmented):
    for frame in augmented[5:AMBIGUOUS_UNTIL]:
        w = mode_weights(frame)
        assert min(w) >= 0.08, (frame.result.n_hypotheses, w)  # an equal share would be 0.25
        assert frame.result.n_hypotheses == 4
        assert not frame.result.converged


def test_converges_on_the_truth_once_the_landmark_is_seen(augmented):
    assert first_recovery(augmented[:KIDNAP_AT], AMBIGUOUS_UNTIL) <= AMBIGUOUS_UNTIL + 5
    for frame in augmented[AMBIGUOUS_UNTIL + 5:KIDNAP_AT]:
        et, er = pose_error(frame.result.estimate.T_world_cam, frame.T_gt)
        assert et < 0.05 and er < 3.0
        assert frame.result.estimate.weight > 0.8  # what the floor leaves the wrong modes (eps = 0.2; > 0.9 at 0.1)


def test_augmented_injection_recovers_from_a_kidnapping(augmented):
    kidnapped = augmented[KIDNAP_AT].result
    floor = FilterConfig().outlier_weight ** FilterConfig().likelihood_power  # every particle far from the samples
    assert kidnapped.mean_likelihood < 1.05 * floor and floor < 0.7 * augmented[KIDNAP_AT - 1].result.mean_likelihood
    assert sum(f.result.n_injected for f in augmented[KIDNAP_AT:KIDNAP_AT + 3]) > 0
    recovered = first_recovery(augmented, KIDNAP_AT)
    assert recovered is not None and recovered <= KIDNAP_AT + 8


def test_no_injection_does_not_recover():
    frames = run_scenario(injection="none")
    assert all(f.result.n_injected == 0 for f in frames)
    assert first_recovery(frames[:KIDNAP_AT], AMBIGUOUS_UNTIL) is not None  # it did localise before
    for frame in frames[KIDNAP_AT:]:
        assert pose_error(frame.result.estimate.T_world_cam, frame.T_gt)[0] > 1.0


def test_constant_injection_recovers_too():
    # The gate off: the scenario starts ambiguous, and the gate would hold the constant injection back there.
    frames = run_scenario(injection="constant", constant_injection=0.05, n_frames=75, injection_min_top_share=0.0)
    assert all(f.result.n_injected == 100 for f in frames[1:])
    recovered = first_recovery(frames, KIDNAP_AT)
    assert recovered is not None and recovered <= KIDNAP_AT + 10  # 9 frames (7 with the outlier floor at 0.1)


def test_repeatable_with_the_same_seed():
    a = run_scenario(seed=3, n_frames=12)
    b = run_scenario(seed=3, n_frames=12)
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_array_equal(fa.result.estimate.T_world_cam, fb.result.estimate.T_world_cam)
        assert fa.result.ess == fb.result.ess and fa.result.n_injected == fb.result.n_injected
    c = run_scenario(seed=4, n_frames=12)
    assert not np.array_equal(a[-1].result.estimate.T_world_cam, c[-1].result.estimate.T_world_cam)
    assert math.isfinite(a[-1].result.mean_likelihood)
