"""The figures of our Table I: recall against threshold per method and scene, and each method's posterior samples.

    .venv/bin/python benchmarks/plot_table1.py \
        [--recall-out recall.png --accuracy A.json [B.json ...] [--row SCENE:NAME=EVAL.json ...]] \
        [--samples-out samples.png --checkpoint NAME=CKPT.pt ... [--view-data SPEC] [--view INDEX] [--n 1000]]

``--recall-out``: one panel per scene; recall at 0.1 m/10 deg, 0.2 m/15 deg and 0.3 m/20 deg, one line per method.
Rows come from bench_accuracy.py outputs (``--accuracy``, keyed by scene and method) and from ``reloc evaluate
--json`` files (``--row ceiling:cvae=runs/e_L0.json``). A (scene, method) given by several files (seeds) is drawn
as the mean with min-max error bars.

``--samples-out``: one held-out view (default: the first with at least 4 true modes) and, per checkpoint, its
samples' camera positions from above, the true modes as circles of the loosest threshold (0.3 m) and the ground
truth as a star; each title gives the share of samples within 0.3 m / 20 deg of the ground truth and of any
true mode. Checkpoints with an importance critic sample with their own importance factor.

Reads JSON and checkpoints only; writes each PNG atomically.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from reloc.errors import RelocError  # noqa: E402
from reloc.evaluation.metrics import MODE_THRESHOLD, THRESHOLDS, nearest_pose, threshold_key, within  # noqa: E402
from reloc_io import OutputError, atomic_output  # noqa: E402
from sequences.errors import SequenceError  # noqa: E402

KEYS = [threshold_key(*t) for t in THRESHOLDS]
MIN_MODES = 4  # the default view: the first this ambiguous


class PlotInputError(Exception):
    """An input file that cannot be plotted; the message names the file and what was expected."""


# --- inputs ---------------------------------------------------------------------------------------------------

def read_json(path: Path) -> dict:
    if not path.is_file():
        raise PlotInputError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlotInputError(f"{path}: not a JSON file ({exc})") from None


def checkpoint_iterations(ckpt: str | Path | None) -> int | None:
    """The iteration a checkpoint was written at, from the YAML written beside it (None where there is none)."""
    sidecar = Path(f"{ckpt}.yaml") if ckpt else None
    if sidecar is None or not sidecar.is_file():
        return None
    try:
        meta = yaml.safe_load(sidecar.read_text())
    except (OSError, yaml.YAMLError):
        return None
    return meta.get("iteration") if isinstance(meta, dict) else None


def recall_of(ev, where: str) -> list[float]:
    try:
        return [float(ev["recall"][k]) for k in KEYS]
    except (KeyError, TypeError, ValueError):
        raise PlotInputError(f"{where}: expected recall.{{{', '.join(KEYS)}}} as numbers") from None


def accuracy_rows(path: Path) -> list[dict]:
    """bench_accuracy.py's rows of one file: scene, method, recall, gamma, iterations."""
    report = read_json(path)
    if not isinstance(report, dict) or not isinstance(report.get("results"), list):
        raise PlotInputError(f"{path}: expected a bench_accuracy.py output ({{'config': ..., 'results': [...]}})")
    config = report.get("config") or {}
    rows = []
    for i, r in enumerate(report["results"]):
        where = f"{path} [results.{i}]"
        if not isinstance(r, dict) or not {"scene", "method", "eval"} <= r.keys():
            raise PlotInputError(f"{where}: expected the fields scene, method and eval")
        gamma = r["eval"].get("gamma", (config.get("gamma") or {}).get(r["scene"]))
        rows.append({"scene": r["scene"], "method": r["method"], "recall": recall_of(r["eval"], where),
                     "gamma": gamma, "iters": config.get("iters")})
    return rows


def eval_row(item: str) -> dict:
    """``SCENE:NAME=EVAL.json`` (a ``reloc evaluate --json`` output) -> one row."""
    key, sep, path = item.partition("=")
    scene, sep2, name = key.partition(":")
    if not (sep and sep2 and scene and name and path):
        raise PlotInputError(f"--row {item!r}: expected SCENE:NAME=EVAL.json, e.g. ceiling:cvae=runs/e_L0.json")
    path = Path(path)
    ev = read_json(path)
    if not isinstance(ev, dict):
        raise PlotInputError(f"{path}: expected a 'reloc evaluate --json' output (an object)")
    ckpt = (ev.get("provenance") or {}).get("checkpoint")
    return {"scene": scene, "method": name, "recall": recall_of(ev, str(path)), "gamma": ev.get("gamma"),
            "iters": checkpoint_iterations(ckpt)}


def parse_named(items: list[str], flag: str) -> list[tuple[str, Path]]:
    pairs = []
    for item in items:
        name, sep, path = item.partition("=")
        if not (sep and name and path):
            raise PlotInputError(f"{flag} {item!r}: expected NAME=PATH")
        if not Path(path).is_file():
            raise PlotInputError(f"{flag} {item!r}: {path}: file not found")
        pairs.append((name, Path(path)))
    return pairs


# --- recall figure --------------------------------------------------------------------------------------------

def joined(values) -> str:
    distinct = sorted({v for v in values if v is not None})
    return " / ".join(f"{v:g}" for v in distinct) if distinct else "?"


def recall_figure(rows: list[dict]):
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[r["scene"], r["method"]].append(r)
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 4.2), squeeze=False)
    x = np.arange(len(KEYS))
    for ax, scene in zip(axes[0], scenes, strict=True):
        here = {m: g for (s, m), g in groups.items() if s == scene}
        scene_rows = [r for g in here.values() for r in g]
        # Name a line's own gamma or iterations only where the scene's lines differ in them.
        mixed = {f: len({r[f] for r in scene_rows} - {None}) > 1 for f in ("gamma", "iters")}  # None: not known
        for i, (method, group) in enumerate(here.items()):
            recall_KT = np.array([r["recall"] for r in group])
            mean = recall_KT.mean(0)
            label = method + (f" ({len(group)} seeds)" if len(group) > 1 else "")
            notes = [f"γ {joined(r['gamma'] for r in group)}" if mixed["gamma"] else "",
                     f"{joined(r['iters'] for r in group)} it." if mixed["iters"] else ""]
            label += "".join(f", {n}" for n in notes if n)
            dx = (i - (len(here) - 1) / 2) * 0.03  # keep overlapping error bars apart
            yerr = np.stack([mean - recall_KT.min(0), recall_KT.max(0) - mean]) if len(group) > 1 else None
            ax.errorbar(x + dx, mean, yerr=yerr, marker="o", ms=5, capsize=3, lw=1.4, label=label)
        ax.set_title(f"{scene}: γ = {joined(r['gamma'] for r in scene_rows)}, "
                     f"{joined(r['iters'] for r in scene_rows)} iterations", fontsize=10)
        ax.set_xticks(x, [f"{m:g} m / {d:g}°" for m, d in THRESHOLDS])
        ax.set_xlim(-0.3, len(KEYS) - 0.7)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("threshold")
        ax.set_ylabel("recall")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


# --- samples figure -------------------------------------------------------------------------------------------

def pick_view(seq, index: int | None) -> int:
    if index is not None:
        if not 0 <= index < len(seq):
            raise PlotInputError(f"--view {index}: the view data has {len(seq)} views (0 to {len(seq) - 1})")
        return index
    for i in range(len(seq)):
        modes = seq[i].true_modes_N44
        if modes is not None and len(modes) >= MIN_MODES:
            return i
    raise PlotInputError(f"no view of the view data has {MIN_MODES} or more true modes; pick one with --view")


def scene_extent(seq, points_N2: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """The xy box camera positions lie in, and whether it is the scene's room (else the points' extent, padded)."""
    scene = getattr(seq, "scene", None)
    if scene is not None and hasattr(scene, "bounds_lo_3"):
        return np.asarray(scene.bounds_lo_3, float)[:2], np.asarray(scene.bounds_hi_3, float)[:2], True
    return points_N2.min(0) - 1.0, points_N2.max(0) + 1.0, False


def draw_samples(checkpoints: list[tuple[str, Path]], view_data: str, view: int | None, n: int, seed: int):
    import torch

    from reloc.data import open_eval_data
    from reloc.inference.sampling import importance_factor_for, sample
    from reloc.models.checkpoint import load_checkpoint

    seq = open_eval_data(view_data)
    index = pick_view(seq, view)
    frame = seq[index]
    T_gt_44 = np.asarray(frame.T_world_cam, float)
    modes_K44 = np.asarray(frame.true_modes_N44 if frame.true_modes_N44 is not None else T_gt_44[None], float)
    lo_2, hi_2, is_room = scene_extent(seq, modes_K44[:, :2, 3])
    max_t, max_deg = MODE_THRESHOLD

    fig, axes = plt.subplots(1, len(checkpoints) + 1, figsize=(1.6 + 4.0 * len(checkpoints), 3.6),
                             gridspec_kw={"width_ratios": [0.6] + [1.0] * len(checkpoints)})
    axes[0].imshow(frame.image)
    axes[0].set_title(f"{view_data}\nview {index}: {len(modes_K44)} true modes", fontsize=8)
    axes[0].axis("off")
    for ax, (name, path) in zip(axes[1:], checkpoints, strict=True):
        model = load_checkpoint(path, torch.device("cpu"))
        factor = importance_factor_for(model, None) if getattr(model, "critic", None) is not None else 1
        generator = torch.Generator().manual_seed(seed)
        R_N33, t_N3 = (a[0] for a in sample(model, frame.image, n, generator=generator, importance_factor=factor))
        near_gt = within(R_N33, t_N3, T_gt_44[:3, :3], T_gt_44[:3, 3], max_t, max_deg).mean()
        near_mode = nearest_pose(R_N33, t_N3, modes_K44, MODE_THRESHOLD)[1].mean()  # the mode precision
        ax.scatter(t_N3[:, 0], t_N3[:, 1], s=2, alpha=0.35, color="tab:blue", lw=0, label=f"{n} samples")
        for k, T in enumerate(modes_K44):
            ax.add_patch(Circle(T[:2, 3], max_t, fill=False, color="tab:green", lw=1.3,
                                label=f"true modes ({max_t:g} m)" if k == 0 else None))
        ax.plot(*T_gt_44[:2, 3], marker="*", ms=12, color="tab:red", mec="black", mew=0.6, ls="none",
                label="ground truth")
        if is_room:
            ax.add_patch(Rectangle(lo_2, *(hi_2 - lo_2), fill=False, ls="--", lw=0.8, color="grey"))
        ax.set_xlim(lo_2[0] - max_t, hi_2[0] + max_t)  # the margin shows whole circles at the walls
        ax.set_ylim(lo_2[1] - max_t, hi_2[1] + max_t)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        iters = checkpoint_iterations(path)
        extra = ", ".join(s for s in (f"{iters} it." if iters is not None else "",
                                      f"importance ×{factor}" if factor > 1 else "") if s)
        ax.set_title(f"{name}" + (f" ({extra})" if extra else "")
                     + f"\nwithin {max_t:g} m/{max_deg:g}°: truth {near_gt:.0%}, any mode {near_mode:.0%}",
                     fontsize=9)
    legend = axes[1].legend(fontsize=7, loc="upper right")
    legend.legend_handles[0].set_sizes([15])  # the samples' dot, large enough to see
    legend.legend_handles[0].set_alpha(1)
    fig.tight_layout()
    return fig


def save(fig, path: Path) -> None:
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    print(f"wrote {path}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recall-out", type=Path, help="PNG of recall against threshold")
    ap.add_argument("--accuracy", nargs="+", action="extend", type=Path, default=[], help="bench_accuracy.py outputs")
    ap.add_argument("--row", nargs="+", action="extend", default=[],
                    help="SCENE:NAME=EVAL.json ('reloc evaluate --json' outputs)")
    ap.add_argument("--samples-out", type=Path, help="PNG of each method's samples for one view")
    ap.add_argument("--checkpoint", nargs="+", action="extend", default=[], help="NAME=CKPT.pt, one panel each")
    ap.add_argument("--view-data", default="synthetic:ceiling?n=200&seed=1000", help="data spec of the views")
    ap.add_argument("--view", type=int, help=f"view index (default: the first with >= {MIN_MODES} true modes)")
    ap.add_argument("--n", type=int, default=1000, help="samples per method")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if args.recall_out is None and args.samples_out is None:
        ap.error("nothing to draw: give --recall-out and/or --samples-out")
    if args.recall_out is not None and not (args.accuracy or args.row):
        ap.error("--recall-out needs --accuracy and/or --row")
    if args.samples_out is not None and not args.checkpoint:
        ap.error("--samples-out needs --checkpoint NAME=CKPT.pt")
    for flag, out in (("--recall-out", args.recall_out), ("--samples-out", args.samples_out)):
        if out is not None and out.is_dir():
            ap.error(f"{flag} {out}: a directory is in the way")
    if args.n < 1:
        ap.error(f"--n must be positive, got {args.n}")
    try:
        # Every input is read (or found) before anything is drawn, so a bad one costs no sampling time.
        rows = [r for p in args.accuracy for r in accuracy_rows(p)] + [eval_row(item) for item in args.row]
        checkpoints = parse_named(args.checkpoint, "--checkpoint")
        if args.recall_out is not None:
            save(recall_figure(rows), args.recall_out)
        if args.samples_out is not None:
            import torch

            torch.set_num_threads(args.threads)
            save(draw_samples(checkpoints, args.view_data, args.view, args.n, args.seed), args.samples_out)
    except (PlotInputError, OutputError, RelocError, SequenceError) as exc:
        ap.error(str(exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
