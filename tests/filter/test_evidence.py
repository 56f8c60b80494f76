"""The evidence rule: a lost filter injects only where the proposal has named one place over several frames."""

import numpy as np
import pytest

from filter import FilterConfig, ParticleFilter, make_T
from filter.evidence import PlaceTrack, TopMode, belief_support, top_mode
from filter.se3 import rotation_angle

from .oracle import pose


def mode_at(T, share=1.0):
    return TopMode(T, share, np.ones(1, bool))


def step_x(dx):
    return make_T(np.eye(3), [dx, 0.0, 0.0])


def test_place_track_counts_frames_that_move_with_the_odometry():
    track = PlaceTrack()
    T = pose(1.0, 2.0, 0.3)
    for k in range(5):
        track.update(step_x(0.1) if k else None, mode_at(T), min_share=0.9, gate_m=0.05, gate_deg=5)
        T = T @ step_x(0.1)  # the robot moves on; the next frame's mode is where the odometry says
    assert track.frames == 5
    # A mode that did not move with the odometry (an unfamiliar view's samples, stuck) starts the run again.
    track.update(step_x(0.1), mode_at(pose(1.0, 2.0, 0.3)), min_share=0.9, gate_m=0.05, gate_deg=5)
    assert track.frames == 1
    # An ambiguous frame names no place.
    track.update(step_x(0.1), mode_at(T, share=0.5), min_share=0.9, gate_m=0.05, gate_deg=5)
    assert track.frames == 0 and track.T_world_cam is None


def test_top_mode_and_belief_support():
    rng = np.random.default_rng(0)
    R = np.tile(np.eye(3), (30, 1, 1))
    t = np.concatenate([rng.normal(0, 0.01, (20, 3)), 2 + rng.normal(0, 0.01, (10, 3))])
    labels = np.array([0] * 20 + [1] * 10)
    m = top_mode(R, t, labels)
    assert m.share == pytest.approx(20 / 30) and m.members_M.sum() == 20
    assert np.linalg.norm(m.T_world_cam[:3, 3]) < 0.02 and rotation_angle(m.T_world_cam[:3, :3]) < 1e-9
    w = np.full(30, 1 / 30)
    assert belief_support(R, t, w, m.T_world_cam, 0.3, 10) == pytest.approx(20 / 30)
    assert belief_support(R, t, w, make_T(np.eye(3), [5, 5, 0]), 0.3, 10) == 0.0


def samples_at(T, rng, n=300, sigma=0.02):
    return np.tile(T[:3, :3], (n, 1, 1)), T[:3, 3] + rng.normal(0, sigma, (n, 3))


def run_filter(cfg, frames_of_samples, odometry):
    pf = ParticleFilter(cfg, rng=np.random.default_rng(1))
    pf.initialize(*frames_of_samples[0])
    out = []
    for (R, t), odo in zip(frames_of_samples[1:], odometry[1:], strict=True):
        out.append(pf.step(odo, R, t, R, t))
    return out


@pytest.mark.parametrize("evidence_frames", [0, 4])
def test_jumping_confident_views_do_not_inject_a_place_that_moves_with_the_odometry_does(evidence_frames):
    rng = np.random.default_rng(2)
    cfg = FilterConfig(n_particles=500, injection_evidence_frames=evidence_frames, lost_likelihood=0.0)
    here = [pose(0.05 * k, 0.0, 0.0) for k in range(40)]
    odo = [None] + [np.linalg.inv(here[k - 1]) @ here[k] for k in range(1, 40)]
    # Frames 10-19: confident, unimodal, wrong, and jumping around (an unfamiliar view); from 25 on the robot
    # is really elsewhere (a kidnapping the odometry does not see): the samples name one place that moves with it.
    frames = []
    for k in range(40):
        if 10 <= k < 20:
            T = pose(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi))
        elif k >= 25:
            T = pose(4.0, 3.0, 1.0) @ np.linalg.inv(here[25]) @ here[k]
        else:
            T = here[k]
        frames.append(samples_at(T, rng))
    res = run_filter(cfg, frames, odo)
    injected_unfamiliar = sum(r.n_injected for r in res[9:19])
    injected_kidnap = sum(r.n_injected for r in res[24:])
    if evidence_frames:
        assert injected_unfamiliar == 0  # no place named twice: nothing injected
        assert injected_kidnap > 0  # the kidnapping is found, after enough frames agree
        first = next(i for i, r in enumerate(res[24:]) if r.n_injected)
        assert first >= evidence_frames - 1
        final = res[-1].estimate.T_world_cam
        assert np.linalg.norm(final[:3, 3] - frames[-1][1].mean(0)) < 0.2
    else:
        assert injected_unfamiliar > 0  # Augmented MCL alone follows the jumping views


def test_confidence_zero_leaves_the_belief_as_the_odometry_moved_it():
    rng = np.random.default_rng(3)
    cfg = FilterConfig(n_particles=400)
    T0 = pose(0.0, 0.0, 0.0)
    a = ParticleFilter(cfg, rng=np.random.default_rng(5))
    b = ParticleFilter(cfg, rng=np.random.default_rng(5))
    for pf in (a, b):
        pf.initialize(*samples_at(T0, np.random.default_rng(4)))
    R, t = samples_at(pose(2.0, 0.0, 0.0), rng)  # a confident, wrong frame
    ra = a.step(None, R, t, confidence=0.0)
    rb = b.step(None, R[:0], t[:0])  # no measurement at all
    assert np.allclose(a.particles.t_N3, b.particles.t_N3) and np.allclose(a.weights(), b.weights())
    assert ra.w_fast is None and rb.w_fast is None  # an untrusted frame does not start the running averages
    with pytest.raises(Exception, match="confidence"):
        a.step(None, R, t, confidence=1.5)


@pytest.mark.parametrize("besides", [False, True])
def test_evidence_besides_augmented_mcl_leaves_a_copy_the_views_keep_disagreeing_with(besides):
    # The belief sits on place A (a look-alike copy), every view names place B, moving with the odometry. Augmented
    # MCL cannot see it: its averages start at the low likelihood and stay there. The evidence rule, run besides it,
    # moves the filter to B; without it the filter stays on A.
    rng = np.random.default_rng(6)
    cfg = FilterConfig(n_particles=500, injection_evidence_frames=3 if besides else 0,
                       augmented_needs_evidence=False, evidence_injection=0.5, belief_gate_m=0.5)
    here = [pose(0.03 * k, 0.0, 0.0) for k in range(30)]
    odo = [None] + [np.linalg.inv(here[k - 1]) @ here[k] for k in range(1, 30)]
    B = pose(2.4, 0.0, 0.0)
    pf = ParticleFilter(cfg, rng=np.random.default_rng(1))
    pf.initialize(*samples_at(here[0], rng))  # seeded on A
    res = [pf.step(odo[k], *samples_at(B @ here[k], rng), *samples_at(B @ here[k], rng)) for k in range(1, 30)]
    final = res[-1].estimate.T_world_cam[:3, 3]
    on_b = np.linalg.norm(final - (B @ here[-1])[:3, 3]) < 0.2
    assert on_b == besides
    if besides:
        assert sum(r.n_injected for r in res[:2]) == 0  # not before the place was named on 3 frames
