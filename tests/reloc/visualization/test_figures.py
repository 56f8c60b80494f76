"""The summary figure: a valid PNG with drawn content, written atomically; bad input names the field."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from reloc.errors import InputError
from reloc.visualization.figures import summary_figure

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def fake_run(n: int = 60, seed: int = 0):
    rng = np.random.default_rng(seed)
    a = np.linspace(0, 2 * np.pi, n)
    gt = np.column_stack([2 * np.cos(a), np.sin(a), np.zeros(n)])
    est = gt + rng.normal(0, 0.05, gt.shape)
    est[:5] = np.nan  # no estimate before the filter converged
    t_err = np.linalg.norm(est - gt, axis=1)
    r_err = rng.uniform(0, 4, n)
    r_err[:5] = np.nan
    snaps = {}
    for f in (0, 20, 40, 59):
        p = gt[f] + rng.normal(0, 0.4 if f == 0 else 0.1, (500, 3))
        snaps[f] = (p, np.exp(-np.sum((p - gt[f]) ** 2, axis=1) / 0.05))
    events = [(5, "converged"), (30, "kidnapped (ground truth)")] + [(f, "re-injection: 100") for f in range(31, 40)]
    return gt, est, t_err, r_err, snaps, events


def test_writes_a_png_with_content(tmp_path):
    gt, est, t_err, r_err, snaps, events = fake_run()
    out = summary_figure(tmp_path / "summary.png", gt, est, t_err, r_err, snaps, events, title="fake run")
    assert out == tmp_path / "summary.png"
    assert out.read_bytes()[:8] == PNG_MAGIC
    img = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 400 and img.shape[1] > 800
    assert img.std() > 20  # not blank
    # The trajectories and particles are drawn in colour: many saturated pixels, in several hues.
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    saturated = (hsv[..., 1] > 100) & (hsv[..., 2] > 80)
    assert saturated.mean() > 0.01
    hues = np.histogram(hsv[..., 0][saturated], bins=12, range=(0, 180))[0]
    assert (hues > 0.02 * saturated.sum()).sum() >= 3
    # Nothing else left beside it (no temporary file).
    assert [p.name for p in tmp_path.iterdir()] == ["summary.png"]


def test_snapshots_change_the_figure(tmp_path):
    gt, est, t_err, r_err, snaps, events = fake_run()
    a = summary_figure(tmp_path / "a.png", gt, est, t_err, r_err, snaps, events)
    b = summary_figure(tmp_path / "b.png", gt, est, t_err, r_err, {}, events)
    ia, ib = cv2.imread(str(a)), cv2.imread(str(b))
    assert ia.shape[1] > ib.shape[1]  # one panel per snapshot
    # More snapshots than max_snapshots: evenly chosen, the figure keeps its width.
    many = {f: snaps[0] for f in range(0, 60, 5)}
    c = summary_figure(tmp_path / "c.png", gt, est, t_err, r_err, many, max_snapshots=4)
    assert cv2.imread(str(c)).shape == ia.shape


def test_bad_input_raises_and_writes_nothing(tmp_path):
    gt, est, t_err, r_err, snaps, events = fake_run()
    with pytest.raises(InputError, match="t_err_m_N: expected 60 values"):
        summary_figure(tmp_path / "x.png", gt, est, t_err[:-1], r_err)
    with pytest.raises(InputError, match="est_t_N3: expected shape"):
        summary_figure(tmp_path / "x.png", gt, est[:10], t_err, r_err)
    with pytest.raises(InputError, match="events: frame 99"):
        summary_figure(tmp_path / "x.png", gt, est, t_err, r_err, events=[(99, "lost")])
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "keep.png").write_bytes(b"mine")
    with pytest.raises(FileExistsError):
        summary_figure(tmp_path / "keep.png", gt, est, t_err, r_err, overwrite=False)
    assert (tmp_path / "keep.png").read_bytes() == b"mine"


def test_snapshot_choice_keeps_the_kidnapping():
    from reloc.visualization.figures import _pick_snapshots

    snaps = {f: None for f in range(0, 300, 10)} | {123: None}
    chosen = _pick_snapshots(snaps, 4, first_frames=[123])
    assert len(chosen) == 4 and 123 in chosen and chosen == sorted(chosen)
    assert _pick_snapshots(snaps, 4) == [0, 100, 190, 290]
    assert _pick_snapshots({3: None, 1: None}, 4) == [1, 3]
