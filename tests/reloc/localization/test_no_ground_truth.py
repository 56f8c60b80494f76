"""A robot's own recording: localized without ground truth, metrics only where ground truth exists."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from filter import FilterConfig
from reloc.cli import main
from reloc.localization.pipeline import LocalizeConfig, dead_reckoning, localize
from sequences.folder import write_folder
from sequences.synthetic import make_scene
from sequences.tum import read_tum
from sequences.views import WithoutGroundTruth


class TrueSamples:
    """Samples around a sequence's hidden ground truth: a stand-in posterior that needs no model."""

    def __init__(self, poses_N44: np.ndarray, n: int = 300, seed: int = 0):
        self.poses, self.n, self.rng = poses_N44, n, np.random.default_rng(seed)

    def __call__(self, i, frame):
        T = self.poses[i]
        R = T[:3, :3] @ Rotation.from_rotvec(self.rng.normal(0, 0.02, (self.n, 3))).as_matrix()
        return R, T[:3, 3] + self.rng.normal(0, 0.03, (self.n, 3))


@pytest.fixture(scope="module")
def seq():
    return make_scene("ceiling").sequence(40, seed=5)


def run(seq, poses, **kwargs):
    cfg = LocalizeConfig(filter=FilterConfig(n_particles=400))
    return localize(seq, TrueSamples(poses), cfg, progress=False, **kwargs)


def test_without_ground_truth_the_filter_runs_the_same_and_reports_no_metric(seq):
    full = run(seq, seq.poses_N44)
    blind = run(WithoutGroundTruth(seq), seq.poses_N44)
    # Ground truth never reaches the filter: the same seed gives the same estimate, frame for frame.
    assert np.array_equal(full.T_est_N44, blind.T_est_N44)
    m = blind.metrics
    assert m["ground_truth_frames"] == 0 and "metrics_absent" in m
    for key in ("ate_rmse_m", "converged_frame", "localized_fraction", "dead_reckoning_ate_rmse_m",
                "single_frame_median_translation_m"):
        assert key not in m
    assert np.all(np.isnan(blind.T_gt_N44))
    row = m["per_frame"][10]
    assert row["t_err_m"] is None and row["r_err_deg"] is None
    # What a robot needs of each frame: the estimate, its covariance, the hypotheses, the state.
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(row["estimate"]["quat_xyzw"]).as_matrix()
    T[:3, 3] = row["estimate"]["t_xyz"]
    assert np.allclose(T, blind.T_est_N44[10], atol=1e-5)
    cov = np.array(row["covariance_6x6"]).reshape(6, 6)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) >= -1e-12) and cov[0, 0] > 0
    assert row["hypotheses"] and abs(sum(h["weight"] for h in row["hypotheses"]) - 1) < 0.2
    assert isinstance(row["converged"], bool)
    assert full.metrics["ground_truth_frames"] == 40 and full.metrics["ate_rmse_m"] < 0.1


def test_partial_ground_truth_scores_only_the_frames_that_have_it(seq):
    keep = np.arange(40) >= 15
    part = run(WithoutGroundTruth(seq, keep), seq.poses_N44)
    full = run(seq, seq.poses_N44)
    m = part.metrics
    assert m["ground_truth_frames"] == 25 and m["frames"] == 40
    assert all(r["t_err_m"] is None for r in m["per_frame"][:15])
    assert all(r["t_err_m"] is not None for r in m["per_frame"][15:])
    t_err = np.linalg.norm(part.T_est_N44[15:, :3, 3] - seq.poses_N44[15:, :3, 3], axis=1)
    assert m["median_translation_m"] == pytest.approx(float(np.median(t_err)))
    assert m["converged_frame"] is None or m["converged_frame"] >= 15
    # The filter is the same with or without the ground truth: the scored frames' errors are the full run's.
    full_err = [r["t_err_m"] for r in full.metrics["per_frame"][15:]]
    assert [r["t_err_m"] for r in m["per_frame"][15:]] == full_err


def test_dead_reckoning_integrates_the_odometry_from_the_first_ground_truth_pose(seq):
    poses = seq.poses_N44
    exact = [None] + [np.linalg.inv(poses[i - 1]) @ poses[i] for i in range(1, len(poses))]
    frm = list(range(-1, len(poses) - 1))
    dr = dead_reckoning(poses, exact, frm)
    assert np.allclose(dr, poses, atol=1e-9)
    gt = poses.copy()
    gt[:5] = np.nan  # ground truth from frame 5 on: dead reckoning starts there
    dr = dead_reckoning(gt, exact, frm)
    assert np.all(np.isnan(dr[:5])) and np.allclose(dr[5:], poses[5:], atol=1e-9)
    # An odometry gap (frames 10-14 without it) and the motion since frame 9 reported at frame 15.
    gapped = list(exact)
    for i in range(10, 15):
        gapped[i] = None
    gapped[15] = np.linalg.inv(poses[9]) @ poses[15]
    frm_gap = list(frm)
    frm_gap[15] = 9
    dr = dead_reckoning(poses, gapped, frm_gap)
    assert np.allclose(dr[10:15], poses[9], atol=1e-9) and np.allclose(dr[15:], poses[15:], atol=1e-9)


@pytest.fixture(scope="module")
def blind_folder(tmp_path_factory):
    seq = make_scene("ceiling").sequence(24, seed=3)
    path = tmp_path_factory.mktemp("field") / "robot_run"
    write_folder(WithoutGroundTruth(seq), path, progress=False)
    return path


def test_localize_cli_writes_every_output_that_needs_no_ground_truth(blind_folder, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["localize", "--checkpoint", "reloc/assets/demo_ceiling.pt", "--sequence", str(blind_folder),
               "--rrd", f"{out}.rrd", "--json", f"{out}.json", "--tum", f"{out}.tum", "--figure", f"{out}.png",
               "--particles", "300", "--samples", "200", "--no-progress", "--device", "cpu"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "ground truth" in printed and "none" in printed and "ATE RMSE" not in printed
    m = json.loads((tmp_path / "run.json").read_text())
    assert m["ground_truth_frames"] == 0 and "ate_rmse_m" not in m and len(m["per_frame"]) == 24
    stamps, poses = read_tum(f"{out}.tum")
    assert len(stamps) == 24
    assert (tmp_path / "run.png").stat().st_size > 10_000
    entities = {chunk.entity_path for chunk in RrdReader(f"{out}.rrd").stream() if not chunk.is_static}
    # The image rides on the estimate's frustum; no ground-truth camera, track or error plot is logged.
    assert "/world/est_camera/image" in entities and "/world/est_camera" in entities
    assert not {"/plots/t_err_m", "/plots/r_err_deg", "/world/gt_trajectory/open"} & entities
    assert "/world/gt_camera/image" not in entities


def test_evaluate_and_train_refuse_data_without_ground_truth(blind_folder, tmp_path, capsys):
    rc = main(["evaluate", "--checkpoint", "reloc/assets/demo_ceiling.pt", "--data", str(blind_folder),
               "--json", str(tmp_path / "e.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "evaluation needs a ground-truth pose" in err[0] and "none" in err[0]
    rc = main(["train", "--data", str(blind_folder), "--out", str(tmp_path / "m.pt"), "--iters", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "training needs a ground-truth pose" in err[-1]
    assert not list(tmp_path.iterdir())


def test_info_says_ground_truth_none(blind_folder, capsys):
    assert main(["info", str(blind_folder)]) == 0
    out = capsys.readouterr().out
    assert "ground_truth: none" in out and "trajectory_length_m: None" in out
