import json

import numpy as np

from reloc.cli import main
from reloc.localization.kidnap import _median_or_none, summarize_runs


def test_median_counts_failures_as_infinite():
    assert _median_or_none([1, 2, 3]) == 2
    assert _median_or_none([1, None, None]) is None
    assert _median_or_none([1, 5, None]) == 5


def test_summarize_runs_rates():
    base = {"ate_frames": 10, "single_frame_median_translation_after_convergence_m": None}
    runs = [dict(base, converged_frame=3, recovery_frames=[4], ate_rmse_m=0.1),
            dict(base, converged_frame=None, recovery_frames=[None], ate_rmse_m=None)]
    s = summarize_runs(runs)
    assert s["converging_rate"] == 0.5 and s["recovery_rate"] == 0.5
    assert s["median_recovery_frames"] is None  # median of [4, inf] is inf -> written null
    assert abs(s["ate_rmse_m"] - 0.1) < 1e-12
    assert s["median_run_ate_m"] is None and s["runs_ate_below_single_frame_median"] is None


def test_one_bad_run_carries_the_pooled_ate_but_not_the_per_run_figures():
    runs = [{"ate_frames": 100, "converged_frame": 0, "recovery_frames": [4], "ate_rmse_m": a,
             "single_frame_median_translation_after_convergence_m": 0.1} for a in (0.05, 0.06, 0.07, 2.0)]
    s = summarize_runs(runs)
    assert abs(s["ate_rmse_m"] - np.sqrt(np.mean(np.square([0.05, 0.06, 0.07, 2.0])))) < 1e-12  # ~1.0 m
    assert s["median_run_ate_m"] == 0.065 and s["runs_ate_below_single_frame_median"] == 0.75


def test_kidnap_cli_oracle(tmp_path, capsys):
    out = tmp_path / "k.json"
    rc = main(["kidnap", "--checkpoint", "oracle", "--runs", "2", "--frames", "70", "--json", str(out),
               "--particles", "500", "--samples", "300", "--no-progress"])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["runs"] == 2 and set(res["proposals"]) == {"cvae", "uniform", "none"}
    for s in res["proposals"].values():
        assert {"converging_rate", "recovery_rate", "median_convergence_frame", "median_recovery_frames",
                "ate_rmse_m"} <= set(s)
    # With the exact posterior, CVAE-style injection recovers; no injection cannot.
    assert res["proposals"]["cvae"]["recovery_rate"] == 1.0
    assert res["proposals"]["none"]["recovery_rate"] == 0.0
    # The settings that produced it travel with the numbers.
    cfg = res["config"]
    assert cfg["runs"] == 2 and cfg["kidnap_at"] == 35
    assert cfg["localize"]["filter"]["n_particles"] == 500 and cfg["localize"]["n_samples"] == 300
    assert cfg["localize"]["importance_factor"] == 1  # the oracle has no critic
    assert "converging" in capsys.readouterr().out


def test_kidnap_refuses_importance_resampling_for_the_oracle(tmp_path, capsys):
    from reloc.cli import main

    rc = main(["kidnap", "--checkpoint", "oracle", "--runs", "1", "--frames", "20", "--json", str(tmp_path / "k.json"),
               "--importance-factor", "4", "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--importance-factor 4: needs a checkpoint with an importance critic" in err[0]
    assert not (tmp_path / "k.json").exists()
