"""The filter on the lead's synthetic ceiling sequence, with ``Frame.true_modes_N44`` as the oracle.

Oracle samples are drawn around the exact posterior modes of every frame (no network involved). The mode
set of a frame can hold copies that are impossible given the past (a copy that was outside the room, or saw
a landmark, a moment ago); the filter should track the HISTORY-CONSISTENT modes: those present in every
frame since the start or since the kidnapping. Modes are identified by the world transform G with
T_mode = G @ T_gt.
"""

from __future__ import annotations

import numpy as np
import pytest

from filter import FilterConfig, ParticleFilter

from .oracle import nearest_hypothesis, oracle_samples, pose_error

synthetic = pytest.importorskip("sequences.synthetic")

N_FRAMES, KIDNAP_AT = 150, 100


def _mode_keys(modes_K44: np.ndarray, T_gt: np.ndarray) -> dict:
    out = {}
    for m in modes_K44:
        G = m @ np.linalg.inv(T_gt)
        out[(round(float(np.degrees(np.arctan2(G[1, 0], G[0, 0])))) % 360, round(G[0, 3] * 100),
             round(G[1, 3] * 100))] = m
    return out


def _run(injection: str, **config):
    scene = synthetic.make_scene("ceiling")
    seq = scene.sequence(n_frames=N_FRAMES, seed=0, kidnap_at=KIDNAP_AT)
    rng = np.random.default_rng(5)
    pf = ParticleFilter(FilterConfig(injection=injection, **config), np.random.default_rng(0))
    consistent = None
    out = []
    for i in range(len(seq)):
        frame = seq[i]
        keys = _mode_keys(frame.true_modes_N44, frame.T_world_cam)
        consistent = set(keys) if consistent is None or frame.kidnapped else consistent & set(keys)
        sR, st = oracle_samples(frame.true_modes_N44, 1000, rng)
        if i == 0:
            pf.initialize(sR, st)
        r = pf.step(frame.T_prev_cur, sR, st, sR, st)
        alive = [(h.weight if (h := nearest_hypothesis(r.hypotheses, keys[k], 0.25, 10.0)) else 0.0)
                 for k in sorted(consistent)]
        gt = nearest_hypothesis(r.hypotheses, frame.T_world_cam, 0.25, 10.0)
        out.append({"frame": frame, "result": r, "alive": alive, "gt_weight": gt.weight if gt else 0.0,
                    "n_modes": len(frame.true_modes_N44)})
    return out


@pytest.fixture(scope="module")
def augmented():
    """Augmented MCL by the book: injection from every frame (the ambiguity gate off)."""
    return _run("augmented", injection_min_top_share=0.0)


@pytest.fixture(scope="module")
def default():
    """The default filter: the ambiguity gate on (0.9), outlier floor 0.2."""
    return _run("augmented")


def test_the_sequence_has_ambiguity_landmarks_and_a_kidnapping(augmented):
    n_modes = [o["n_modes"] for o in augmented]
    assert min(n_modes[:20]) >= 4 and set(n_modes[25:KIDNAP_AT]) == {1} and min(n_modes[KIDNAP_AT:110]) >= 4
    assert augmented[KIDNAP_AT]["frame"].kidnapped


def test_keeps_every_consistent_mode_while_ambiguous_then_converges(augmented):
    for o in augmented[:20]:
        assert min(o["alive"]) >= 0.1, o["alive"]
    for o in augmented[25:KIDNAP_AT]:
        r = o["result"]
        et, er = pose_error(r.estimate.T_world_cam, o["frame"].T_world_cam)
        assert r.converged and et < 0.05 and er < 2.5  # samples: 3 cm, 1.5 deg per axis (2.6 deg RMS)


def test_relocalises_after_the_kidnapping_into_an_ambiguous_place(augmented):
    """The book's rule (the gate off) injects at every copy the ambiguous view proposes within a few frames."""
    out = augmented
    assert out[KIDNAP_AT]["gt_weight"] == 0.0  # the belief is elsewhere at first
    for o in out[KIDNAP_AT + 8:]:
        assert o["gt_weight"] >= 0.1 and min(o["alive"]) >= 0.1, o["alive"]
    for o in out[-4:]:
        assert o["result"].converged and pose_error(o["result"].estimate.T_world_cam, o["frame"].T_world_cam)[0] < 0.05


def test_without_injection_the_kidnapped_filter_stays_lost():
    for o in _run("none")[KIDNAP_AT:]:
        assert o["gt_weight"] == 0.0


def test_the_default_gate_waits_for_a_view_that_names_the_place_then_relocalises(default):
    """After the kidnapping no view names its place until frame 141 (every frame fits 4-7 copies): the default
    filter holds injection back on every one of those frames instead of seeding the copies, then relocalises
    from the first unique view: converged within 6 frames (5 with the older outlier floor 0.1, which weighs
    each view 2.0x against a wrong copy rather than 1.6x)."""
    first_unique = next(i for i in range(KIDNAP_AT, N_FRAMES) if default[i]["n_modes"] == 1)
    assert first_unique - KIDNAP_AT >= 20  # the stretch is long enough to tell waiting from recovering
    for o in default[KIDNAP_AT + 1:first_unique]:
        assert o["result"].injection_held_back and o["result"].n_injected == 0 and o["gt_weight"] == 0.0
    assert default[first_unique]["result"].n_injected > 0
    for o in default[first_unique + 4:]:
        assert o["gt_weight"] >= 0.5
    for o in default[first_unique + 6:]:
        assert o["result"].converged and pose_error(o["result"].estimate.T_world_cam, o["frame"].T_world_cam)[0] < 0.05
