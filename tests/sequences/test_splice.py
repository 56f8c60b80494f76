"""SplicedSequence: stretches of one recording as one, each seam a jump the odometry does not show; and the
``frames=A:B`` data option built on it."""

import numpy as np
import pytest

from reloc.data import open_data
from reloc.errors import InputError
from sequences._common import OptionError
from sequences.geometry import invert_T
from sequences.splice import SplicedSequence
from sequences.synthetic import make_scene


@pytest.fixture(scope="module")
def src():
    return make_scene("ceiling").sequence(60, seed=3)


def test_frames_poses_and_odometry_follow_the_stretches(src):
    seq = SplicedSequence(src, [range(0, 10), range(40, 50)], rate_hz=10.0)
    assert len(seq) == 20 and seq.seams == [10]
    np.testing.assert_array_equal(seq.poses_N44, src.poses_N44[[*range(10), *range(40, 50)]])
    np.testing.assert_allclose(seq.timestamps_N, np.arange(20) / 10.0)
    frames = list(seq)
    assert frames[0].T_prev_cur is None
    for i in (1, 5, 11, 19):  # inside a stretch: the source's own odometry
        np.testing.assert_array_equal(frames[i].T_prev_cur, src[int(seq.index_N[i])].T_prev_cur)
    # At the seam: a normal step (the true step before it), not the jump the ground truth makes.
    jump = invert_T(seq.poses_N44[9]) @ seq.poses_N44[10]
    step = invert_T(seq.poses_N44[8]) @ seq.poses_N44[9]
    np.testing.assert_allclose(frames[10].T_prev_cur, step)
    assert np.linalg.norm(jump[:3, 3]) > 5 * np.linalg.norm(frames[10].T_prev_cur[:3, 3])
    np.testing.assert_array_equal(frames[10].image, src[40].image)
    assert frames[10].flags["source_index"] == 40


def test_bad_stretches_are_refused(src):
    for stretches in ([], [range(0, 0)], [range(50, 70)], [range(-1, 5)]):
        with pytest.raises(OptionError):
            SplicedSequence(src, stretches)
    with pytest.raises(OptionError, match="rate_hz"):
        SplicedSequence(src, [range(0, 5)], rate_hz=0)


def test_the_frames_option_takes_a_range_of_any_sequence(tmp_path, src):
    from sequences.writers import write_sequence

    folder = tmp_path / "run"
    write_sequence(src, folder, "folder", progress=False)
    seq = open_data(f"{folder}?frames=5:25")
    assert len(seq) == 20 and seq.name.endswith("[5:25]")
    np.testing.assert_allclose(seq.poses_N44, src.poses_N44[5:25], atol=1e-9)
    assert len(open_data(f"{folder}?frames=50:")) == 10
    for bad in ("5", "25:5", "0:61", "a:b"):
        with pytest.raises(InputError, match="option frames"):
            open_data(f"{folder}?frames={bad}")
