import numpy as np
import pytest

from reloc.cli import main
from sequences import open_sequence


def test_scene_writes_readable_sequence_with_kidnap(tmp_path, capsys):
    out = tmp_path / "ceil"
    rc = main(["scene", "ceiling", "--out", str(out), "--frames", "40", "--kidnap-at", "25", "--seed", "3",
               "--no-progress"])
    assert rc == 0
    seq = open_sequence(out)
    assert len(seq) == 40 and seq.kidnapped_N.tolist().index(True) == 25
    f = seq[10]
    assert f.image.shape == (128, 128, 3) and f.T_prev_cur is not None and f.true_modes_N44 is not None


def test_scene_training_set_mcap(tmp_path):
    out = tmp_path / "train.mcap"
    assert main(["scene", "colors", "--out", str(out), "--frames", "12", "--training", "--no-progress"]) == 0
    seq = open_sequence(out)
    assert len(seq) == 12
    xs = seq.poses_N44[:, 0, 3]
    assert np.allclose(xs, np.round(xs))  # colors training poses sit on the views


def test_scene_refuses_to_overwrite_and_bad_field(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["scene", "colors", "--out", str(out), "--frames", "5", "--no-progress"]) == 0
    before = sorted(p.name for p in out.iterdir())
    assert main(["scene", "colors", "--out", str(out), "--frames", "7", "--no-progress"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before
    assert main(["scene", "ceiling", "--out", str(tmp_path / "d"), "--set", "bogus=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bogus" in err[0]
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("fmt", ["folder", "mcap"])
def test_a_ceiling_written_to_disk_keeps_its_protocol(tmp_path, fmt):
    from reloc.data import open_eval_data
    from reloc.evaluation.evaluate import protocol_gamma

    out = tmp_path / ("views" if fmt == "folder" else "views.mcap")
    assert main(["scene", "ceiling", "--training", "--frames", "6", "--out", str(out), "--format", fmt]) == 0
    seq = open_eval_data(str(out))
    assert protocol_gamma(seq) == 0.05  # the ceiling's, not the default 0.1
    assert all(f.true_modes_N44 is not None for f in seq)  # and its true modes
    assert protocol_gamma(open_eval_data(f"{out}?frames=0:3")) == 0.05
