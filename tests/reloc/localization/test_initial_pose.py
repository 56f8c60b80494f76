"""A known start and the poses a recording was given while it ran (a bag's /initialpose), in the pipeline."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from filter import FilterConfig
from reloc.cli import main
from reloc.localization.pipeline import InitialPoseSetting, LocalizeConfig, OracleSamples, localize
from sequences.base import InitialPose, SequenceView
from sequences.mcap_bag import write_mcap
from sequences.synthetic import make_scene

N = 60


class Given(SequenceView):
    """``src`` with initial poses of our choosing."""

    def __init__(self, src, poses):
        self.src, self._given, self.name = src, tuple(poses), src.name

    def __len__(self):
        return len(self.src)

    def _load(self, i):
        return self.src[i]

    @property
    def poses_N44(self):
        return self.src.poses_N44

    @property
    def timestamps_N(self):
        return self.src.timestamps_N

    @property
    def initial_poses(self):
        return self._given


@pytest.fixture(scope="module")
def ambiguous_start():
    # Layout 0, seed 2: the first views fit several copies of the room; the filter needs frames to converge.
    return make_scene("ceiling").sequence(N, seed=2)


def _run(seq, **kw):
    cfg = LocalizeConfig(filter=FilterConfig(n_particles=500), **kw)
    return localize(seq, OracleSamples(400, seed=0), cfg, progress=False).metrics


def _setting(T, **kw):
    return InitialPoseSetting(t_world_cam_m=tuple(T[:3, 3]), quat_xyzw=tuple(Rotation.from_matrix(T[:3, :3]).as_quat()),
                              **kw)


def test_a_known_start_is_where_the_filter_starts(ambiguous_start):
    plain = _run(ambiguous_start)
    known = _run(ambiguous_start, initial_pose=_setting(ambiguous_start.poses_N44[0], sigma_trans_m=0.05))
    assert plain["initial_poses_applied"] == [] and plain["per_frame"][0]["t_err_m"] > 0.3  # an ambiguous view
    assert known["initial_poses_applied"] == [{"frame": 0, "given_at_s": None}]
    assert max(r["t_err_m"] for r in known["per_frame"][:10]) < 0.05
    assert known["converged_frame"] == 0 and plain["converged_frame"] != 0  # None: not within these frames


def test_a_pose_given_during_the_run_reseeds_at_the_first_frame_after_it(ambiguous_start):
    stamps, T = ambiguous_start.timestamps_N, ambiguous_start.poses_N44
    wrong = T[30].copy()
    wrong[:3, 3] += [2.0, 0.0, 0.0]  # an operator's mistake, 2 m off
    seq = Given(ambiguous_start, [InitialPose(float(stamps[29]) + 1e-3, wrong, np.diag([1e-4] * 3 + [1e-5] * 3))])
    m = _run(seq)
    assert m["initial_poses_applied"] == [{"frame": 30, "given_at_s": pytest.approx(float(stamps[29]) + 1e-3)}]
    row = m["per_frame"][30]
    assert np.allclose(row["estimate"]["t_xyz"], wrong[:3, 3], atol=0.05)
    def off(r):  # how far a frame's estimate is from the pose given
        return np.linalg.norm(np.subtract(r["estimate"]["t_xyz"], wrong[:3, 3]))

    assert off(m["per_frame"][29]) > 1.0  # before it, the images' own answer
    ignored = _run(seq, use_initial_poses=False)
    assert ignored["initial_poses_applied"] == [] and off(ignored["per_frame"][30]) > 1.0


def test_the_cli_reads_a_bags_initial_pose_and_takes_one_of_its_own(tmp_path, ambiguous_start, capsys):
    T0 = ambiguous_start.poses_N44[0]
    bag = write_mcap(ambiguous_start, tmp_path / "run.mcap", progress=False, initial_poses=(
        InitialPose(0.0, T0, np.diag([0.0025] * 3 + [0.001] * 3)),))
    common = ["localize", "--checkpoint", "oracle", "--sequence", str(bag), "--particles", "500", "--samples",
              "300", "--frames", "20", "--no-progress"]
    assert main([*common, "--json", str(tmp_path / "a.json")]) == 0
    a = json.loads((tmp_path / "a.json").read_text())
    assert a["initial_poses_applied"] == [{"frame": 0, "given_at_s": 0.0}] and a["per_frame"][0]["t_err_m"] < 0.1
    assert "seeded at a given initial pose (frames)" in capsys.readouterr().out
    assert main([*common, "--ignore-initial-poses", "--json", str(tmp_path / "b.json")]) == 0
    assert json.loads((tmp_path / "b.json").read_text())["initial_poses_applied"] == []
    q = Rotation.from_matrix(T0[:3, :3]).as_quat()
    own = [*map(str, T0[:3, 3]), *map(str, q)]
    assert main([*common, "--ignore-initial-poses", "--initial-pose", *own, "--initial-pose-sigma", "0.02", "1",
                 "--json", str(tmp_path / "c.json")]) == 0
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["initial_poses_applied"] == [{"frame": 0, "given_at_s": None}]
    cfg = json.loads((tmp_path / "c.config.json").read_text())["localize"]
    assert cfg["initial_pose"]["sigma_trans_m"] == 0.02 and cfg["use_initial_poses"] is False


@pytest.mark.parametrize("extra, message", [
    (["--initial-pose", "0", "0", "0", "0", "0", "0", "0"], "[quat_xyzw]: expected a non-zero quaternion"),
    (["--initial-pose-sigma", "0.1", "5"], "--initial-pose-sigma goes with --initial-pose")])
def test_bad_initial_pose_flags_are_one_line_errors(tmp_path, capsys, extra, message):
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling?frames=5", "--no-progress",
               "--json", str(tmp_path / "x.json"), *extra])
    err = capsys.readouterr().err
    assert rc != 0 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.json").exists()
