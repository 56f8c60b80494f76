"""One frame's pose posterior as a person judges it: the samples top-down with their headings, beside their
marginal densities along chosen axes (paper figs. 4-5), with the true modes, the ground truth, the training poses
whose images look most alike, and the frame's confidence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reloc.errors import InputError
from reloc_io import atomic_output

AXES = ("x", "y", "z", "yaw")  # world translation axes (m), and heading about world z (deg)


def parse_axes(text: str) -> tuple[str, ...]:
    axes = tuple(a.strip() for a in text.split(",") if a.strip())
    bad = [a for a in axes if a not in AXES]
    if not axes or bad:
        raise InputError(f"--axes {text!r}: expected a comma-separated subset of {', '.join(AXES)}")
    return axes


def axis_values(R_N33: np.ndarray, t_N3: np.ndarray, axis: str) -> np.ndarray:
    if axis == "yaw":
        return np.degrees(np.arctan2(R_N33[..., 1, 0], R_N33[..., 0, 0]))  # camera x axis heading in world xy
    return t_N3[..., "xyz".index(axis)]


def _heading_xy(R_N33: np.ndarray) -> np.ndarray:
    """Unit x-y direction of each camera's optical axis (OpenCV z) in the world: where it looks, seen from above."""
    d = R_N33[..., :2, 2]
    flat = np.linalg.norm(d, axis=-1) < 1e-6  # looking straight up or down (the ceiling): the image x axis
    d = np.where(flat[..., None], R_N33[..., :2, 0], d)
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)


def _top_down(ax, R_N33, t_N3, *, T_gt_44, modes_K44, nearest_K44, max_arrows: int = 150) -> None:
    ax.scatter(t_N3[:, 0], t_N3[:, 1], s=3, color="#1b9e77", alpha=0.35, lw=0, label=f"{len(t_N3)} samples")
    step = max(1, len(t_N3) // max_arrows)
    h = _heading_xy(R_N33[::step])
    # Arrows a fixed share of what the panel shows: samples, modes, ground truth and the nearest training poses.
    shown = [t_N3[:, :2]] + [T[None, :2, 3] if T.ndim == 2 else T[:, :2, 3]
                             for T in (T_gt_44, modes_K44, nearest_K44) if T is not None and len(T)]
    span = max(float(np.ptp(np.concatenate(shown), axis=0).max()), 0.05)
    ax.quiver(t_N3[::step, 0], t_N3[::step, 1], h[:, 0], h[:, 1], color="#1b9e77", alpha=0.6, angles="xy",
              scale_units="xy", scale=12 / span, width=0.003)
    if nearest_K44 is not None and len(nearest_K44):
        hn = _heading_xy(nearest_K44[:, :3, :3])
        ax.quiver(nearest_K44[:, 0, 3], nearest_K44[:, 1, 3], hn[:, 0], hn[:, 1], color="#3c6ee6", angles="xy",
                  scale_units="xy", scale=6 / span, width=0.006, label="training poses with the nearest images")
    if modes_K44 is not None:
        hm = _heading_xy(modes_K44[:, :3, :3])
        ax.quiver(modes_K44[:, 0, 3], modes_K44[:, 1, 3], hm[:, 0], hm[:, 1], color="k", angles="xy",
                  scale_units="xy", scale=6 / span, width=0.006)
        ax.plot(modes_K44[:, 0, 3], modes_K44[:, 1, 3], "x", color="k", ms=8, mew=1.5,
                label=f"{len(modes_K44)} true modes")
    if T_gt_44 is not None:
        hg = _heading_xy(T_gt_44[None, :3, :3])
        ax.quiver(T_gt_44[None, 0, 3], T_gt_44[None, 1, 3], hg[:, 0], hg[:, 1], color="#fc8d62", angles="xy",
                  scale_units="xy", scale=6 / span, width=0.006)
        ax.plot(*T_gt_44[:2, 3], "*", color="#fc8d62", ms=14, mec="k", mew=0.6, label="ground truth")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("top-down: positions and headings", fontsize=9)


def plot_marginals(path: str | Path, R_N33: np.ndarray, t_N3: np.ndarray, axes=("x", "y"), *,
                   T_gt_44: np.ndarray | None = None, modes_K44: np.ndarray | None = None,
                   title: str | None = None, nearest_K44: np.ndarray | None = None,
                   confidence: float | None = None) -> Path:
    """Write a PNG: the samples top-down (x-y, with headings: the optical axis seen from above), with the true
    modes, the ground truth and ``nearest_K44`` (the training poses whose images look most alike) where given;
    beside it one kernel-density curve of the samples per axis, ground truth as a solid line, true modes as
    dashed lines (heading is a linear axis, no wrap at +-180 deg). ``confidence`` goes in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import gaussian_kde

    fig = plt.figure(figsize=(12, max(4.5, 2.2 * len(axes))))
    grid = fig.add_gridspec(len(axes), 2, width_ratios=[1.1, 1.0])
    _top_down(fig.add_subplot(grid[:, 0]), R_N33, t_N3, T_gt_44=T_gt_44, modes_K44=modes_K44,
              nearest_K44=nearest_K44)
    panels = np.array([[fig.add_subplot(grid[k, 1])] for k in range(len(axes))])
    for ax, name in zip(panels[:, 0], axes, strict=True):
        values = axis_values(R_N33, t_N3, name)
        lo, hi = values.min(), values.max()
        marks = []
        if T_gt_44 is not None:
            marks.append(float(axis_values(T_gt_44[:3, :3], T_gt_44[:3, 3], name)))
        if modes_K44 is not None:
            modes = axis_values(modes_K44[:, :3, :3], modes_K44[:, :3, 3], name)
            lo, hi = min(lo, modes.min()), max(hi, modes.max())
            for m in modes:
                ax.axvline(m, color="0.5", ls="--", lw=1)
        if marks:
            lo, hi = min(lo, *marks), max(hi, *marks)
        pad = 0.2 * (hi - lo) + (1.0 if name == "yaw" else 0.05)
        grid = np.linspace(lo - pad, hi + pad, 400)
        if np.ptp(values) > 1e-9:
            ax.fill_between(grid, gaussian_kde(values)(grid), color="#1b9e77", alpha=0.5, lw=0)
        else:  # all samples equal: a KDE is undefined, draw a spike
            ax.axvline(values[0], color="#1b9e77", lw=3)
        for m in marks:
            ax.axvline(m, color="#fc8d62", lw=2, label="ground truth")
        ax.set_xlabel(f"{name} ({'deg' if name == 'yaw' else 'm'})")
        ax.set_ylabel("density")
        if marks:
            ax.legend(loc="upper right", fontsize=8)
    if confidence is not None:
        title = f"{title or ''}   image confidence {confidence:.2f}".strip()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path
