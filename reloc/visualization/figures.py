"""Static summary figure of a localization run (matplotlib, Agg; no pyplot global state).

``summary_figure`` draws, top row: a top-down (x-y) overview of ground truth and estimate with the events
marked, then the particle cloud at a few frames; bottom row: translation and rotation error over time.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from reloc.errors import InputError
from reloc_io import atomic_output

GT_COLOR = "#28c850"
EST_COLOR = "#e63cc8"
EVENT_COLORS = {"kidnapped": "#d62728", "lost": "#ff7f0e", "converged": "#1f77b4"}
OTHER_EVENT_COLOR = "#7f7f7f"


def _as_N3(value, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 2 or (n is not None and arr.shape[0] != n):
        want = f"({n if n is not None else 'N'}, 3)"
        raise InputError(f"summary_figure: {name}: expected shape {want}, got {arr.shape}")
    return arr


def _as_N(value, name: str, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape[0] != n:
        raise InputError(f"summary_figure: {name}: expected {n} values (one per frame), got {arr.shape[0]}")
    return arr


def _pick_snapshots(snapshots: Mapping, k: int, first_frames: Sequence[int] = ()) -> list[int]:
    """Up to ``k`` snapshot frames: the first one at or after each of ``first_frames``, then evenly spread."""
    frames = sorted(snapshots)
    if len(frames) <= k:
        return frames
    chosen: list[int] = []
    for f0 in first_frames:
        after = [f for f in frames if f >= f0]
        if after and after[0] not in chosen and len(chosen) < k:
            chosen.append(after[0])
    rest = [f for f in frames if f not in chosen]
    n_more = k - len(chosen)
    if n_more > 0:
        chosen += [rest[i] for i in np.unique(np.linspace(0, len(rest) - 1, n_more).round().astype(int))]
    return sorted(chosen)


def _event_kind(text: str) -> str:
    """First word, lower case, as reloc.visualization.recording_content.event_kind (not imported: it loads rerun)."""
    m = re.match(r"\s*([\w-]+)", text)
    return m.group(1).lower() if m else ""


def _draw_tracks(ax, gt_N3: np.ndarray, est_N3: np.ndarray, *, thin: bool = False) -> None:
    lw = 0.8 if thin else 1.6
    if np.isfinite(gt_N3[:, :2]).all(axis=1).any():  # a robot's own recording has none
        ax.plot(gt_N3[:, 0], gt_N3[:, 1], color=GT_COLOR, lw=lw, label="ground truth")
    # NaN rows (no estimate) leave gaps in the line.
    ax.plot(est_N3[:, 0], est_N3[:, 1], color=EST_COLOR, lw=lw * 0.8, alpha=0.9, label="estimate")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlabel("x (m)")


def summary_figure(
    path: str | Path,
    gt_t_N3,
    est_t_N3,
    t_err_m_N,
    r_err_deg_N,
    particle_snapshots: Mapping[int, tuple] | None = None,
    events: Sequence[tuple[int, str]] = (),
    *,
    title: str | None = None,
    max_snapshots: int = 4,
    dpi: int = 110,
    overwrite: bool = True,
    weight_N=None,
    confidence_N=None,
    frames_N=None,
) -> Path:
    """Write the summary figure of a run to ``path`` (format from its suffix, e.g. .png), atomically.

    ``gt_t_N3`` / ``est_t_N3``: camera positions per frame (rows of NaN where there is no estimate);
    ``t_err_m_N`` / ``r_err_deg_N``: errors per frame (NaN where undefined);
    ``particle_snapshots``: ``{frame: (particles_t_N3, weights_N or None)}``, up to ``max_snapshots`` drawn
    (evenly chosen); ``events``: ``(frame, text)`` pairs, e.g. ``(120, "kidnapped")``.
    ``weight_N``: the estimate's weight per frame; drawn in the lower panel in place of the errors when the
    run has no ground truth (every error NaN), so that a robot's own recording still shows when it was sure.
    ``confidence_N``: each frame's image confidence (a calibrated checkpoint's), drawn in a strip of its own.
    ``frames_N``: the frame number of each row, increasing (None: 0 .. N-1), for a run that processed some frames
    only (real-time mode drops some); snapshots and events name frames by these numbers.
    """
    path = Path(path)
    gt = _as_N3(gt_t_N3, "gt_t_N3")
    n = len(gt)
    if n == 0:
        raise InputError("summary_figure: gt_t_N3: no frames")
    est = _as_N3(est_t_N3, "est_t_N3", n)
    t_err = _as_N(t_err_m_N, "t_err_m_N", n)
    r_err = _as_N(r_err_deg_N, "r_err_deg_N", n)
    if frames_N is None:
        frames = np.arange(n)
        row_of = {}
    else:
        frames = np.asarray(frames_N, dtype=int)
        if frames.shape != (n,) or np.any(np.diff(frames) <= 0):
            raise InputError(f"summary_figure: frames_N: expected {n} increasing frame numbers")
        row_of = {int(f): k for k, f in enumerate(frames)}

    def row(frame: int) -> int:  # the row of a frame number
        return row_of[frame] if row_of else frame

    def known(frame: int) -> bool:
        return frame in row_of if row_of else 0 <= frame < n

    snapshots: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for frame, (t_P3, w_P) in (particle_snapshots or {}).items():
        if not known(int(frame)):
            raise InputError(f"summary_figure: particle_snapshots: frame {frame} is not one of the frames drawn")
        t_P3 = _as_N3(t_P3, f"particle_snapshots[{frame}] positions")
        w = np.ones(len(t_P3)) if w_P is None else _as_N(w_P, f"particle_snapshots[{frame}] weights", len(t_P3))
        snapshots[int(frame)] = (t_P3, w)
    for frame, text in events:
        if not known(int(frame)):
            raise InputError(f"summary_figure: events: frame {frame} ({text!r}) is not one of the frames drawn")
    # Major events are drawn and labelled; frequent ones (re-injection, seeding) only as ticks.
    major = [(int(f), _event_kind(t)) for f, t in events if _event_kind(t) in EVENT_COLORS]
    minor = [(int(f), _event_kind(t)) for f, t in events if _event_kind(t) not in EVENT_COLORS]
    shown = _pick_snapshots(snapshots, max_snapshots, [f for f, kind in major if kind == "kidnapped"])

    # One extent for every top-down panel: trajectories and the particle clouds drawn.
    pts = [gt[:, :2], est[:, :2]] + [snapshots[f][0][:, :2] for f in shown]
    pts_P2 = np.concatenate(pts)
    pts_P2 = pts_P2[np.all(np.isfinite(pts_P2), axis=1)]
    lo_2, hi_2 = pts_P2.min(0), pts_P2.max(0)
    margin = 0.05 * max(float((hi_2 - lo_2).max()), 1e-3)
    xlim, ylim = (lo_2[0] - margin, hi_2[0] + margin), (lo_2[1] - margin, hi_2[1] + margin)

    def frame_axes(a) -> None:
        a.set_xlim(*xlim)
        a.set_ylim(*ylim)
        a.set_aspect("equal", adjustable="box")

    ncols = 1 + len(shown)
    # Top-row height follows the scene's aspect (equal axes), so an elongated run wastes no space.
    panel_w = 3.4
    panel_h = float(np.clip(panel_w * (ylim[1] - ylim[0]) / (xlim[1] - xlim[0]), 1.6, 4.5))
    rows = [panel_h + 1.0, 2.6] + ([1.0] if confidence_N is not None else [])
    fig = Figure(figsize=(panel_w * max(ncols, 2), sum(rows) + 0.4), dpi=dpi, layout="constrained")
    grid = fig.add_gridspec(len(rows), ncols, height_ratios=rows)

    ax = fig.add_subplot(grid[0, 0])
    has_gt = bool(np.isfinite(gt[:, :2]).all(axis=1).any())
    _draw_tracks(ax, gt, est)
    track = gt if has_gt else est  # events and the start are marked on the ground truth, else the estimate
    start = track[np.flatnonzero(np.isfinite(track[:, :2]).all(axis=1))[0], :2] if np.isfinite(
        track[:, :2]).all(axis=1).any() else None
    if start is not None:
        ax.plot(*start, "o", color=GT_COLOR if has_gt else EST_COLOR, ms=5)
        ax.annotate("start", start, textcoords="offset points", xytext=(4, 4), fontsize=7)
    labelled = set()
    for frame, kind in major:
        ax.plot(*track[row(frame), :2], "X", color=EVENT_COLORS[kind], ms=7, mec="k", mew=0.4,
                label=None if kind in labelled else kind)
        labelled.add(kind)
    frame_axes(ax)
    ax.set_ylabel("y (m)")
    ax.set_title("top-down view", fontsize=9)
    ax.legend(fontsize=7, loc="best")

    for col, frame in enumerate(shown, start=1):
        t_P3, w = snapshots[frame]
        sub = fig.add_subplot(grid[0, col])
        _draw_tracks(sub, gt, est, thin=True)
        order = np.argsort(w)  # heaviest particles drawn last, on top
        w_rel = w / w.max() if w.max() > 0 else np.ones_like(w)
        sub.scatter(t_P3[order, 0], t_P3[order, 1], c=w_rel[order], cmap="viridis", vmin=0, vmax=1, s=3,
                    linewidths=0, alpha=0.8)
        if np.all(np.isfinite(gt[row(frame), :2])):
            sub.plot(*gt[row(frame), :2], "*", color=GT_COLOR, ms=11, mec="k", mew=0.6)
        if np.all(np.isfinite(est[row(frame), :2])):
            sub.plot(*est[row(frame), :2], "P", color=EST_COLOR, ms=8, mec="k", mew=0.5)
        frame_axes(sub)
        sub.set_title(f"particles at frame {frame}", fontsize=9)
        sub.tick_params(labelleft=False)

    err = fig.add_subplot(grid[1, :])
    no_errors = not np.isfinite(t_err).any()
    if no_errors and weight_N is not None:
        err.plot(frames, _as_N(weight_N, "weight_N", n), color="#e65a28", lw=1.2,
                 label="estimate's weight (no ground truth: no errors)")
        err.set_ylabel("estimate's weight", color="#e65a28")
        err.set_ylim(0, 1.05)
    else:
        err.plot(frames, t_err, color="#e65a28", lw=1.2, label="translation error (m)")
        err.set_ylabel("translation error (m)", color="#e65a28")
    err.set_xlabel("frame")
    err.set_xlim(frames[0], max(frames[-1], frames[0] + 1))
    err.grid(True, lw=0.3, alpha=0.5)
    rot = err.twinx()
    n_rot_lines = 0
    if no_errors:
        rot.set_yticks([])
    else:
        rot.plot(frames, r_err, color="#3c8ce6", lw=1.0, alpha=0.8, label="rotation error (deg)")
        rot.set_ylabel("rotation error (deg)", color="#3c8ce6")
        n_rot_lines = 1
    for frame, kind in major:
        err.axvline(frame, color=EVENT_COLORS[kind], lw=0.9, ls="--")
        rot.annotate(kind, (frame, 0.98), xycoords=("data", "axes fraction"), rotation=90, fontsize=7,
                     va="top", ha="right", color=EVENT_COLORS[kind],
                     bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
    for kind in sorted({k for _, k in minor}):
        at = [f for f, k in minor if k == kind]
        rot.plot(at, np.full(len(at), 0.03), "|", ms=8, color=OTHER_EVENT_COLOR,
                 transform=rot.get_xaxis_transform(), label=kind)
    for frame in shown:
        err.axvline(frame, color="k", lw=0.5, ls=":", alpha=0.6)
    lines = err.get_lines()[:1] + rot.get_lines()[:n_rot_lines + len({k for _, k in minor})]
    err.legend(lines, [ln.get_label() for ln in lines], fontsize=7, loc="lower left", bbox_to_anchor=(0, 1),
               ncols=2, frameon=False)
    if confidence_N is not None:
        conf = fig.add_subplot(grid[2, :], sharex=err)
        conf.fill_between(frames, 0, _as_N(confidence_N, "confidence_N", n), color="#78c8f0", alpha=0.7, lw=0)
        conf.set_ylim(0, 1.05)
        conf.set_ylabel("image\nconfidence", fontsize=8)
        conf.set_xlabel("frame")
        conf.grid(True, lw=0.3, alpha=0.5)
    if title:
        fig.suptitle(title, fontsize=10)

    with atomic_output(path, overwrite=overwrite) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")
    return path
