import json

import numpy as np
import pytest

from filter import FilterConfig
from reloc.cli import main
from reloc.localization.pipeline import LocalizeConfig, OracleSamples, localize, longest_run
from sequences.synthetic import make_scene
from sequences.tum import read_tum


@pytest.fixture(scope="module")
def kidnap_sequence():
    # Layout 0, seed 2: starts ambiguous, then a kidnapping at frame 60 lands in view of a landmark.
    return make_scene("ceiling").sequence(120, seed=2, kidnap_at=60)


def test_oracle_localize_recovers_with_injection_only(kidnap_sequence):
    runs = {inj: localize(kidnap_sequence, OracleSamples(500, seed=0),
                          LocalizeConfig(filter=FilterConfig(injection=inj)), progress=False).metrics
            for inj in ("augmented", "none")}
    aug, none = runs["augmented"], runs["none"]
    assert aug["converged_frame"] is not None
    assert aug["recovery_frames"][0] is not None and aug["recovery_frames"][0] <= 10
    assert aug["ate_rmse_m"] < 0.1
    assert none["recovery_frames"] == [None]
    assert len(aug["per_frame"]) == 120 and aug["kidnap_frames"] == [60]
    # The gate's summary counts what the per-frame flags say.
    flags = [r["injection_held_back"] for r in aug["per_frame"]]
    assert aug["injection_held_back_frames"] == sum(flags)
    assert aug["longest_held_back_run"] == longest_run(flags)


def test_longest_run():
    assert longest_run([]) == 0 and longest_run([False, False]) == 0
    assert longest_run([True, False, True, True, True, False, True, True]) == 3


def test_localize_cli_writes_all_outputs(tmp_path):
    out = tmp_path / "run"
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", "synthetic:ceiling?frames=30&seed=1",
               "--json", f"{out}.json", "--tum", f"{out}.tum", "--figure", f"{out}.png", "--particles", "500",
               "--samples", "300", "--no-progress"])
    assert rc == 0
    m = json.loads((tmp_path / "run.json").read_text())
    for key in ("frames", "converged_frame", "kidnap_frames", "recovered_frames", "recovery_frames", "ate_rmse_m",
                "median_translation_m", "median_rotation_deg", "localized_fraction", "per_frame"):
        assert key in m
    assert m["frames"] == 30 and {"t_err_m", "r_err_deg", "n_hypotheses", "converged"} <= set(m["per_frame"][0])
    cfg = json.loads((tmp_path / "run.config.json").read_text())
    assert cfg["localize"]["filter"]["n_particles"] == 500
    assert cfg["localize"]["importance_factor"] == 1  # how the samples were drawn is kept beside the results
    stamps, poses = read_tum(f"{out}.tum")
    assert len(stamps) == 30 and np.allclose(poses[:, 3, 3], 1.0)
    assert (tmp_path / "run.png").stat().st_size > 10_000


def test_localize_cli_bad_sequence(tmp_path, capsys):
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", str(tmp_path / "missing"),
               "--json", str(tmp_path / "x.json")])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0]
    assert not (tmp_path / "x.json").exists()


def test_the_ambiguity_gate_is_for_posterior_proposals_only():
    gated = FilterConfig(injection_min_top_share=0.8)
    assert LocalizeConfig(filter=gated).filter_config().injection_min_top_share == 0.8
    # Uniform samples are ambiguous by design: the AMCL baseline keeps injecting from every frame.
    assert LocalizeConfig(proposal="uniform", filter=gated).filter_config().injection_min_top_share == 0.0
