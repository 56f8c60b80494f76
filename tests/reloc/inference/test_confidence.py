"""The image confidence: calibrated on held-back stretches of the training path, stored in the checkpoint."""

from __future__ import annotations

import numpy as np
import pytest

from reloc.cli import main
from reloc.errors import InputError
from reloc.inference.confidence import Familiarity, calibrate
from reloc.models.checkpoint import load_checkpoint, read_checkpoint

DEMO = "reloc/assets/demo_ceiling.pt"


def path_features(n=400, dim=32, seed=0):
    """Features of frames along a path: a smooth curve in feature space, as a moving camera gives."""
    rng = np.random.default_rng(seed)
    basis = rng.normal(size=(4, dim))
    s = np.linspace(0, 1, n)[:, None]
    return np.concatenate([np.sin(2 * s), np.cos(3 * s), s, s ** 2], 1) @ basis + rng.normal(0, 0.01, (n, dim))


def test_familiar_views_score_high_and_views_off_the_path_low():
    feats = path_features()
    fam = calibrate(feats, seed=1)
    assert len(fam.heldback_sorted_H) == 80 and np.all(np.diff(fam.heldback_sorted_H) >= 0)
    # Held back by construction: the confidence of the held-back frames themselves is high for most of them.
    on_path = fam.confidence(feats)
    assert np.mean(on_path >= 0.99) > 0.85
    off_path = fam.confidence(np.random.default_rng(9).normal(size=(50, 32)))
    assert np.all(off_path <= 0.05)
    # Monotone in the distance: farther from the path, never more confident.
    d = fam.distances(feats)
    order = np.argsort(d)
    assert np.all(np.diff(fam.confidence(feats)[order]) <= 1e-12)


def test_round_trip_and_bad_input():
    fam = calibrate(path_features(), seed=0)
    back = Familiarity.from_dict(fam.to_dict())
    x = path_features(seed=3)[:20]
    assert np.allclose(back.confidence(x), fam.confidence(x), atol=1e-3)
    with pytest.raises(InputError, match="at least 10 frames"):
        calibrate(path_features(n=5))


def test_calibrate_takes_training_data_of_several_specs(tmp_path, capsys):
    # A model trained on two stretches of one recording (the stretch between them held out) is calibrated on both.
    out = tmp_path / "two.pt"
    rc = main(["calibrate", "--checkpoint", DEMO, "--data", "synthetic:ceiling?n=30&seed=5",
               "synthetic:ceiling?n=30&seed=6", "--out", str(out), "--device", "cpu"])
    assert rc == 0 and "60 frames of synthetic:ceiling?n=30&seed=5, synthetic:ceiling?n=30&seed=6" in \
        capsys.readouterr().out
    assert load_checkpoint(out).familiarity.bank_KF.shape[0] == 48


def test_calibrate_command_stores_it_and_export_keeps_it(tmp_path, capsys):
    out = tmp_path / "calibrated.pt"
    rc = main(["calibrate", "--checkpoint", DEMO, "--data", "synthetic:ceiling?n=60&seed=5", "--out", str(out),
               "--device", "cpu"])
    assert rc == 0 and "60 frames" in capsys.readouterr().out
    model = load_checkpoint(out)
    assert model.familiarity is not None and model.familiarity.bank_KF.shape[0] == 48
    assert load_checkpoint(DEMO).familiarity is None  # the input is left as it was
    assert read_checkpoint(out)["model_state"].keys() == read_checkpoint(DEMO)["model_state"].keys()
    small = tmp_path / "small.pt"
    assert main(["export", "--checkpoint", str(out), "--out", str(small)]) == 0
    assert load_checkpoint(small).familiarity is not None
    assert main(["calibrate", "--checkpoint", DEMO, "--data", "synthetic:ceiling?n=60", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    # One frame as a person judges it: the plot, with the confidence the calibration gives.
    rc = main(["sample", "--checkpoint", str(out), "--data", "synthetic:ceiling?n=8&seed=3", "--frame", "2",
               "--n", "200", "--out", str(tmp_path / "s.npz"), "--plot", str(tmp_path / "s.png"), "--device", "cpu"])
    assert rc == 0 and "image confidence" in capsys.readouterr().out
    assert (tmp_path / "s.png").stat().st_size > 20_000
