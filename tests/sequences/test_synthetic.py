import math

import cv2
import numpy as np
import pytest

from sequences.errors import SequenceError
from sequences.synthetic import make_scene


def _maxdiff(a, b):
    return int(np.abs(a.astype(int) - b.astype(int)).max())


@pytest.fixture(scope="module")
def ceiling():
    return make_scene("ceiling", layout_seed=3)


def test_cell_exactly_symmetric(ceiling):
    cell = ceiling.cell_rgb
    assert np.array_equal(cell, np.rot90(cell, 2))
    # ...and not 90-degree symmetric, so yaw + 90 is not a mode.
    assert not np.array_equal(cell, np.rot90(cell, 1))


@pytest.mark.parametrize("layout_seed", [0, 3])
def test_every_mode_renders_pixel_identical(layout_seed):
    scene = make_scene("ceiling", layout_seed=layout_seed, tilt_std_deg=1.0)
    poses = scene.sample_poses(150, np.random.default_rng(layout_seed))
    n_checked = n_ambiguous = 0
    for T in poses:
        modes = scene.modes(T)
        assert np.array_equal(modes[0], T)
        img = scene.render(T)
        if len(modes) > 1:
            n_ambiguous += 1
        for Tm in modes[1:]:
            assert _maxdiff(scene.render(Tm), img) == 0
            n_checked += 1
    assert n_ambiguous >= 10 and n_checked >= 30


def test_near_misses_are_not_identical(ceiling):
    rng = np.random.default_rng(5)
    P = ceiling.config.cell_m
    n_tested = 0
    for T in ceiling.sample_poses(80, rng):
        modes = ceiling.modes(T)
        if len(modes) < 2:
            continue
        img = ceiling.render(T)
        for dx, dy, dyaw in [(P / 2, 0, 0), (0, P / 2, 0), (0.05, 0, 0), (0, 0, math.radians(2)),
                             (0, 0, math.pi / 2)]:
            Tn = modes[1].copy()
            c, s = math.cos(dyaw), math.sin(dyaw)
            Tn[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ Tn[:3, :3]
            Tn[:2, 3] += (dx, dy)
            assert _maxdiff(ceiling.render(Tn), img) > 20, (dx, dy, dyaw)
            n_tested += 1
    assert n_tested >= 25


def test_landmark_views_are_unimodal_and_distinct(ceiling):
    rng = np.random.default_rng(9)
    seen = 0
    for T in ceiling.sample_poses(60, rng):
        if not ceiling.sees_landmark(T):
            continue
        seen += 1
        assert len(ceiling.modes(T)) == 1
        img = ceiling.render(T)
        # Every symmetric copy of a landmark view looks different.
        for Tc in ceiling.symmetric_copies(T):
            if np.abs(Tc - T).max() > 1e-6:
                assert _maxdiff(ceiling.render(Tc), img) > 0
    assert seen >= 20


def test_landmark_fraction_counts_the_landmark_pixels(ceiling):
    fractions = []
    for T in ceiling.sample_poses(60, np.random.default_rng(4)):
        f = ceiling.landmark_fraction(T)
        assert (f > 0) == ceiling.sees_landmark(T)
        if f > 0:  # the landmark layer is the only difference between the render and the bare ceiling
            bare = cv2.warpPerspective(ceiling._bg, ceiling._homography(ceiling.canonical_pose(T),
                                       (ceiling._bg_origin_m, ceiling._bg_origin_m)), (128, 128),
                                       flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            changed = np.count_nonzero(np.abs(ceiling.render(T).astype(int) - bare).max(axis=2)) / 128 ** 2
            assert changed <= f + 1e-9
            fractions.append(f)
    assert len(fractions) >= 20 and max(fractions) < 0.1


def test_modes_lie_in_room_and_are_valid_rotations(ceiling):
    for T in ceiling.sample_poses(40, np.random.default_rng(2)):
        for Tm in ceiling.modes(T):
            assert np.all(Tm[:3, 3] >= ceiling.bounds_lo_3 - 1e-9) and np.all(Tm[:3, 3] <= ceiling.bounds_hi_3 + 1e-9)
            R = Tm[:3, :3]
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0)


def test_rendering_is_deterministic_from_seeds():
    a, b = make_scene("ceiling", layout_seed=1), make_scene("ceiling", layout_seed=1)
    c = make_scene("ceiling", layout_seed=2)
    T = a.sample_poses(1, np.random.default_rng(0))[0]
    assert np.array_equal(a.render(T), b.render(T))
    assert [lm["xy"] for lm in a.landmarks] != [lm["xy"] for lm in c.landmarks]


def test_sequence_smooth_in_room_with_odometry_and_kidnap(ceiling):
    seq = ceiling.sequence(200, seed=4, rate_hz=15.0, kidnap_at=120)
    P = seq.poses_N44
    steps = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    assert np.all(P[:, :2, 3] >= ceiling.bounds_lo_3[:2]) and np.all(P[:, :2, 3] <= ceiling.bounds_hi_3[:2])
    jump = steps[119]
    assert jump >= 1.0
    normal = np.delete(steps, 119)
    assert normal.max() < 0.04  # 0.4 m/s at 15 Hz
    assert np.flatnonzero(seq.kidnapped_N).tolist() == [120]
    f = seq[121]
    # Odometry is the true increment plus small noise.
    true_inc = np.linalg.inv(P[120]) @ P[121]
    assert np.abs(f.T_prev_cur[:3, 3] - true_inc[:3, 3]).max() < 0.02
    # At the kidnapping the odometry reports ordinary motion, not the jump.
    assert np.linalg.norm(seq[120].T_prev_cur[:3, 3]) < 0.05
    assert seq[0].T_prev_cur is None and seq[5].true_modes_N44 is not None
    # Same seed, same sequence; other seed, other trajectory.
    assert np.array_equal(ceiling.sequence(200, seed=4, kidnap_at=120).poses_N44, P)
    assert not np.allclose(ceiling.sequence(200, seed=5).poses_N44, P)


def test_nuisances_change_pixels_but_not_poses(ceiling):
    from sequences.synthetic import Nuisances

    clean = ceiling.sequence(5, seed=1)
    noisy = ceiling.sequence(5, seed=1, nuisances=Nuisances.realistic())
    assert _maxdiff(clean[2].image, noisy[2].image) > 0
    assert np.array_equal(noisy[2].image, noisy[2].image)  # random access repeats
    assert np.array_equal(clean.poses_N44, noisy.poses_N44)


def test_colors_modes_identical_and_shifts_by_period():
    scene = make_scene("colors")
    poses = scene.sample_poses(30, np.random.default_rng(0))
    for T in poses:
        modes = scene.modes(T)
        assert len(modes) == scene.config.repeats
        for Tm in modes:
            assert np.array_equal(scene.render(Tm), scene.render(T))
        # The next view (another colour) differs.
        Tn = T.copy()
        Tn[0, 3] += scene.config.spacing_m if T[0, 3] < scene.bounds_hi_3[0] else -scene.config.spacing_m
        assert not np.array_equal(scene.render(Tn), scene.render(T))
    seq = scene.sequence(40, seed=2)
    assert len(seq) == 40 and np.all(np.abs(np.diff(seq.poses_N44[:, 0, 3])) <= scene.config.spacing_m + 1e-9)


def test_bad_scene_config():
    with pytest.raises(SequenceError, match="unknown config field"):
        make_scene("ceiling", room_z=3)
    with pytest.raises(SequenceError, match="unknown scene"):
        make_scene("kitchen")
    with pytest.raises(SequenceError, match="integer"):
        make_scene("ceiling", cell_m=1.234)
