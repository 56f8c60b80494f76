"""Plots for the README from the benchmark outputs: the accuracy table (bench_accuracy.py) and kidnap tables.

    .venv/bin/python benchmarks/plot_results.py --accuracy runs/accuracy_colors/accuracy.json \
        runs/accuracy_ceiling/accuracy.json --kidnap apr=runs/kidnap_apr.json mdn=... --out docs/img/results.png

Left: recall at 0.3 m / 20 deg, mode coverage and mode precision per method, one group of bars per scene.
Right (when ``--kidnap`` is given): converging and recovery rates (median recovery and ATE written above) per
learned proposal, and uniform injection on the runs of the last kidnap file. Reads JSON only; writes the
PNG atomically.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from reloc_io import atomic_output  # noqa: E402

METRICS = (("recall@0.3m/20°", lambda e: e["recall"]["0.3m_20deg"]), ("mode coverage", lambda e: e["mode_coverage"]),
           ("mode precision", lambda e: e["mode_precision"]))


def _accuracy_panels(axes, reports: list[dict]) -> None:
    results = [r for rep in reports for r in rep["results"]]
    scenes = list(dict.fromkeys(r["scene"] for r in results))
    methods = list(dict.fromkeys(r["method"] for r in results))
    by = {(r["scene"], r["method"]): r["eval"] for r in results}
    width = 0.8 / len(methods)
    for ax, scene in zip(axes, scenes, strict=True):
        x = np.arange(len(METRICS))
        for i, m in enumerate(methods):
            if (scene, m) not in by:
                continue
            vals = [f(by[scene, m]) or 0.0 for _, f in METRICS]
            ax.bar(x + (i - (len(methods) - 1) / 2) * width, vals, width, label=m)
        iters = next(rep["config"]["iters"] for rep in reports if any(r["scene"] == scene for r in rep["results"]))
        ax.set_title(f"{scene}: {iters} iterations each")
        ax.set_xticks(x, [name for name, _ in METRICS])
        ax.set_ylim(0, 1.05)
        ax.axhline(0.9, color="grey", lw=0.8, ls="--")
        ax.legend(fontsize=8)


def _kidnap_panel(ax, kidnap: dict[str, dict]) -> None:
    """Converging and recovery rates per learned proposal; uniform injection from the last file's runs."""
    last_name, last = list(kidnap.items())[-1]
    rows = [(m, rep["proposals"]["cvae"]) for m, rep in kidnap.items()]
    rows.append((f"uniform\n({last_name})", last["proposals"]["uniform"]))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [s["converging_rate"] for _, s in rows], 0.4, label="converging rate")
    ax.bar(x + 0.2, [s["recovery_rate"] for _, s in rows], 0.4, label="recovery rate")
    for i, (_, s) in enumerate(rows):
        med, ate = s["median_recovery_frames"], s["ate_rmse_m"]
        text = ("recov. fail" if med is None else f"recov. {med:g} fr") + ("" if ate is None else f"\nATE {ate:.2f} m")
        ax.text(i, 1.07, text, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [name for name, _ in rows], fontsize=8)
    ax.set_ylim(0, 1.35)
    ax.set_title(f"kidnapped robot, {last['runs']} ceiling runs, learned proposals")
    ax.legend(fontsize=8, loc="center left")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--accuracy", nargs="+", type=Path, required=True)
    ap.add_argument("--kidnap", nargs="*", default=[], help="METHOD=kidnap.json (the 'cvae' row of each)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    reports = [json.loads(p.read_text()) for p in args.accuracy]
    kidnap = {}
    for item in args.kidnap:
        name, _, path = item.partition("=")
        kidnap[name] = json.loads(Path(path).read_text())
    n_scenes = len({r["scene"] for rep in reports for r in rep["results"]})
    fig, axes = plt.subplots(1, n_scenes + bool(kidnap), figsize=(5.5 * (n_scenes + bool(kidnap)), 4))
    axes = np.atleast_1d(axes)
    _accuracy_panels(axes[:n_scenes], reports)
    if kidnap:
        _kidnap_panel(axes[-1], kidnap)
    fig.tight_layout()
    with atomic_output(args.out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
