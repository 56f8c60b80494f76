"""The kidnapped-robot experiment: the same runs under each proposal (CVAE, uniform, no injection)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import ClassVar

import numpy as np
from pydantic import ConfigDict, Field
from tqdm import tqdm

from reloc.config import RelocSettings, updated
from reloc.localization.pipeline import LocalizeConfig, localize

# name -> (proposal, injection). "none" still seeds from the CVAE at the first frame.
PROPOSAL_SETUPS = {"cvae": ("cvae", "augmented"), "uniform": ("uniform", "augmented"), "none": ("cvae", "none")}


class KidnapConfig(RelocSettings):
    """The kidnapped-robot experiment: how many runs of which length, kidnapped where, localized how."""

    model_config = ConfigDict(frozen=False, validate_assignment=True)
    settings_where: ClassVar[str] = "kidnap config"

    runs: int = Field(10, description="kidnapped sequences, each run under every proposal setup")
    frames: int = Field(300, description="frames per run")
    kidnap_at: int | None = Field(None, description="the frame of the kidnapping (null: half-way)")
    first_seed: int = Field(1000, description="sequence seeds first_seed .. first_seed + runs - 1 (not those used "
                            "for tuning)")
    localize: LocalizeConfig | None = Field(None, strict=False, description="the localization of every run (null: "
                                            "the defaults)")


def _median_or_none(values: list[float | None]) -> float | None:
    """Median where a failure (None) counts as infinite; None when the median itself is infinite."""
    v = np.array([math.inf if x is None else float(x) for x in values])
    if len(v) == 0:
        return None
    m = float(np.median(v))
    return None if math.isinf(m) else m


def summarize_runs(metrics: list[dict]) -> dict:
    conv = [m["converged_frame"] for m in metrics]
    rec = [m["recovery_frames"][0] if m["recovery_frames"] else None for m in metrics]
    ate_num = sum(m["ate_rmse_m"] ** 2 * m["ate_frames"] for m in metrics if m["ate_rmse_m"] is not None)
    ate_den = sum(m["ate_frames"] for m in metrics if m["ate_rmse_m"] is not None)
    single = [m["single_frame_median_translation_after_convergence_m"] for m in metrics]
    # Per run: its ATE against its own single-image median. The pooled ATE is an RMSE over every run's frames,
    # so one run that follows a wrong copy of the room for a stretch can carry it; these say how many do.
    paired = [(m["ate_rmse_m"], s) for m, s in zip(metrics, single, strict=True)
              if m["ate_rmse_m"] is not None and s is not None]
    single = [s for s in single if s is not None]
    # The odometry alone from the first ground-truth pose, over every frame (it cannot see the kidnapping).
    dr = [(m["dead_reckoning_ate_rmse_m"], m["ground_truth_frames"]) for m in metrics
          if m.get("dead_reckoning_ate_rmse_m") is not None]
    return {
        "converging_rate": float(np.mean([c is not None for c in conv])),
        "recovery_rate": float(np.mean([r is not None for r in rec])),
        "median_convergence_frame": _median_or_none(conv),
        "median_recovery_frames": _median_or_none(rec),
        "ate_rmse_m": math.sqrt(ate_num / ate_den) if ate_den else None,
        "single_frame_median_translation_m": float(np.median(single)) if single else None,
        "median_run_ate_m": float(np.median([a for a, _ in paired])) if paired else None,
        "runs_ate_below_single_frame_median": float(np.mean([a < s for a, s in paired])) if paired else None,
        "dead_reckoning_ate_rmse_m": math.sqrt(sum(a * a * k for a, k in dr) / sum(k for _, k in dr)) if dr else None,
        "median_run_dead_reckoning_ate_m": float(np.median([a for a, _ in dr])) if dr else None,
        "convergence_frames": conv,
        "recovery_frames": rec,
    }


def kidnap_experiment(scene, make_samples: Callable[[int], Callable], cfg: KidnapConfig, *,
                      setups: dict[str, tuple[str, str]] | None = None, progress: bool = True) -> dict:
    """Run ``cfg.runs`` kidnapped sequences of ``scene``; each proposal setup sees the same samples.

    ``make_samples(run)`` returns a fresh sample source for that run's sequence, caching its samples
    (``SampleSource(cache=True)``): every setup replays the same frames.
    """
    setups = setups or PROPOSAL_SETUPS
    base = cfg.localize or LocalizeConfig()
    kidnap_at = cfg.kidnap_at if cfg.kidnap_at is not None else cfg.frames // 2
    per_setup: dict[str, list[dict]] = {name: [] for name in setups}
    for r in tqdm(range(cfg.runs), desc="kidnap runs", unit="run", disable=not progress):
        seq = scene.sequence(cfg.frames, seed=cfg.first_seed + r, kidnap_at=kidnap_at)
        samples = make_samples(r)
        for name, (proposal, injection) in setups.items():
            lcfg = updated(base, proposal=proposal, filter=updated(base.filter, injection=injection),
                           seed=base.seed + r)
            m = localize(seq, samples, lcfg, progress=False).metrics
            m.pop("per_frame")
            per_setup[name].append(m)
    return {
        "runs": cfg.runs,
        "frames": cfg.frames,
        "kidnap_at": kidnap_at,
        "sequence_seeds": [cfg.first_seed + r for r in range(cfg.runs)],
        "proposals": {name: summarize_runs(ms) for name, ms in per_setup.items()},
        "per_run": per_setup,
        "config": updated(cfg, localize=base, kidnap_at=kidnap_at).model_dump(),  # filter and sampling settings
    }


def format_table(result: dict) -> str:
    def f(v, spec):
        return "fail" if v is None else format(v, spec)

    lines = [f"{'proposal':<10} {'converging':>10} {'recovered':>10} {'median conv.':>13} {'median recov.':>14} "
             f"{'ATE (m)':>8} {'run median':>10} {'runs < single':>13}"]
    for name, s in result["proposals"].items():
        below = s.get("runs_ate_below_single_frame_median")
        lines.append(f"{name:<10} {s['converging_rate']:>10.0%} {s['recovery_rate']:>10.0%} "
                     f"{f(s['median_convergence_frame'], '.1f'):>13} {f(s['median_recovery_frames'], '.1f'):>14} "
                     f"{f(s['ate_rmse_m'], '.3f'):>8} {f(s.get('median_run_ate_m'), '.3f'):>10} "
                     f"{f(below, '.0%'):>13}")
    first, s = next(iter(result["proposals"].items()))
    dr_ate, dr_median = s.get("dead_reckoning_ate_rmse_m"), s.get("median_run_dead_reckoning_ate_m")
    lines.append(f"{'odometry':<10} {'dead reckoning from the first ground-truth pose, every frame:':>49} "
                 f"{f(dr_ate, '.3f'):>22} {f(dr_median, '.3f'):>10}")
    lines.append(f"single-image median error after convergence ({first} runs, median over runs): "
                 f"{f(s.get('single_frame_median_translation_m'), '.3f')} m; 'runs < single': runs whose ATE is "
                 "below their own single-image median")
    return "\n".join(lines)
