"""The measured measurement noise: kernel widths and error correlation fitted on held-out frames, applied to the
filter's settings, stored in the checkpoint."""

from __future__ import annotations

import numpy as np
import pytest

from filter import FilterConfig
from reloc.cli import main
from reloc.errors import InputError
from reloc.inference.measurement_noise import MeasurementNoise, fit
from reloc.models.checkpoint import load_checkpoint
from reloc_io.settings import updated

DEMO = "reloc/assets/demo_ceiling.pt"


def held_out(bias_sigma_m, spread_m, *, frames=120, stretches=3, bias_per="frame", M=300, seed=0):
    """Samples of held-out frames: truth + an error (one per frame, or one per stretch) + the samples' spread.
    Rotations exact (identity), so only the translation carries an error."""
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (frames, 1, 1))
    T[:, :3, 3] = rng.uniform(-3, 3, (frames, 3))
    ids = np.repeat(np.arange(stretches), frames // stretches)
    if bias_per == "frame":
        bias = rng.normal(0, bias_sigma_m, (frames, 3))
    else:
        bias = rng.normal(0, bias_sigma_m, (stretches, 3))[ids]
    t = T[:, None, :3, 3] + bias[:, None] + rng.normal(0, spread_m, (frames, M, 3))
    R = np.tile(np.eye(3), (frames, M, 1, 1))
    return R, t, T, ids


def test_kernel_width_is_the_error_the_spread_does_not_cover():
    # Per-frame errors of 0.3 m per axis, samples spread 0.05 m: the density at the truth is best with a kernel
    # making up the difference, sqrt(0.3^2 - 0.05^2) ~ 0.296 m.
    noise = fit(*held_out(0.3, 0.05))
    assert 0.24 < noise.trans_m < 0.36
    assert noise.correlation_frames < 1.6  # independent from frame to frame
    exact = fit(*held_out(0.0, 0.05))
    assert exact.trans_m < 0.03  # samples centred on the truth: no kernel beyond their own spread


def test_a_bias_that_stays_is_read_as_correlated():
    noise = fit(*held_out(0.3, 0.05, bias_per="stretch", stretches=3))
    assert noise.correlation_frames > 15  # frames of one stretch share one error (capped by the stretch)


def test_apply_widens_and_tempers_never_the_other_way():
    cfg = FilterConfig()
    wide = MeasurementNoise(trans_m=0.4, rot_deg=20.0, correlation_frames=25.0, frames=100, stretches=2,
                            median_error_m=0.3).apply(cfg)
    assert (wide.bandwidth_trans_m, wide.bandwidth_rot_deg) == (0.4, 20.0)
    assert wide.likelihood_power == pytest.approx(1 / 25)
    exact = MeasurementNoise(trans_m=0.01, rot_deg=0.5, correlation_frames=1.0, frames=100, stretches=2,
                             median_error_m=0.01).apply(cfg)
    assert exact == cfg  # a model measured as exact leaves the filter as configured
    back = MeasurementNoise.from_dict(MeasurementNoise(0.2, 5.0, 3.0, 50, 2, 0.1).to_dict())
    assert back == MeasurementNoise(0.2, 5.0, 3.0, 50, 2, 0.1)


def test_a_weakened_measurement_relocalizes_by_evidence_gated_by_the_models_error():
    cfg = FilterConfig()
    assert cfg.injection_evidence_frames == 0
    near = MeasurementNoise(0.1, 5.0, 26.0, 100, 2, median_error_m=0.09).apply(cfg)
    assert (near.injection_evidence_frames, near.augmented_needs_evidence) == (3, False)
    assert near.belief_gate_m == 0.5 and near.evidence_injection == 0.5
    far = MeasurementNoise(0.5, 5.6, 124.0, 250, 2, median_error_m=0.95).apply(cfg)
    assert far.belief_gate_m == pytest.approx(1.9)  # nearer than twice the model's own error is no evidence
    # A filter that configures the rule keeps its own; a measurement not weakened adds none.
    own = MeasurementNoise(0.1, 5.0, 26.0, 100, 2, 0.09).apply(updated(cfg, injection_evidence_frames=5))
    assert own.injection_evidence_frames == 5 and own.augmented_needs_evidence is True
    assert MeasurementNoise(0.02, 0.5, 1.7, 300, 2, 0.02).apply(cfg).injection_evidence_frames == 0


def test_bad_held_out_input():
    R, t, T, ids = held_out(0.1, 0.05, frames=9, stretches=1)
    with pytest.raises(InputError, match="at least 10 held-out frames"):
        fit(R, t, T, ids)
    R, t, T, ids = held_out(0.1, 0.05)
    T[3, 0, 3] = np.nan
    with pytest.raises(InputError, match="ground-truth pose"):
        fit(R, t, T, ids)


def test_calibrate_command_with_held_out_frames(tmp_path, capsys):
    out = tmp_path / "calibrated.pt"
    rc = main(["calibrate", "--checkpoint", DEMO, "--data", "synthetic:ceiling?n=40&seed=5", "--out", str(out),
               "--heldout", "synthetic:ceiling?frames=12&seed=8", "synthetic:ceiling?frames=12&seed=9",
               "--samples", "100", "--device", "cpu"])
    printed = capsys.readouterr().out
    assert rc == 0 and "measurement noise: kernel" in printed
    noise = load_checkpoint(out).measurement_noise
    assert noise.frames == 24 and noise.stretches == 2
    assert load_checkpoint(DEMO).measurement_noise is None
    # Export keeps it.
    small = tmp_path / "small.pt"
    assert main(["export", "--checkpoint", str(out), "--out", str(small)]) == 0
    assert load_checkpoint(small).measurement_noise == noise
    # A stretch without ground truth is refused, naming it.
    from reloc.data import open_eval_data
    from reloc.inference.measurement_noise import heldout_noise
    from sequences.views import WithoutGroundTruth

    with pytest.raises(InputError, match="stretch-b: .* ground truth on none"):
        heldout_noise(load_checkpoint(DEMO), [WithoutGroundTruth(open_eval_data("synthetic:ceiling?n=12"))],
                      n=20, names=["stretch-b"])
