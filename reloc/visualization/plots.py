"""The marginal posterior of pose samples along chosen axes, as kernel densities (paper figs. 4-5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reloc.errors import InputError
from sequences.atomic import atomic_output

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


def plot_marginals(path: str | Path, R_N33: np.ndarray, t_N3: np.ndarray, axes=("x", "y"), *,
                   T_gt_44: np.ndarray | None = None, modes_K44: np.ndarray | None = None,
                   title: str | None = None) -> Path:
    """Write a PNG with one kernel-density curve of the samples per axis; ground truth as a solid line,
    true modes (if given) as dashed lines. Heading is treated as a linear axis (no wrap at +-180 deg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import gaussian_kde

    fig, panels = plt.subplots(len(axes), 1, figsize=(7, 2.2 * len(axes)), squeeze=False)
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
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path
