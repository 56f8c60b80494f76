"""The demo: a kidnapped robot under a repetitive ceiling, localized by the CVAE-seeded particle filter.

By default it runs the checkpoint shipped with the package (``reloc/assets/demo_ceiling.pt``: the ``demo`` recipe,
trained by ``reloc train``; its provenance is in ``demo_ceiling.json`` beside it). ``retrain=True`` trains the
same recipe from scratch instead, cached under ``<out>/cache`` by a hash of its config, so a second run skips
training. Everything after the model is deterministic from :class:`DemoConfig`.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import ClassVar

from pydantic import ConfigDict, Field

from reloc.config import ModelConfig, RelocSettings, SampleConfig, TrainConfig, load_recipe, updated
from reloc.errors import InputError
from reloc.localization.pipeline import LocalizeConfig
from reloc_io import OutputError, OutputSet

ASSETS = Path(__file__).resolve().parents[1] / "assets"
SHIPPED_CHECKPOINT = ASSETS / "demo_ceiling.pt"
SHIPPED_PROVENANCE = ASSETS / "demo_ceiling.json"


class DemoConfig(RelocSettings):
    """The demo: the scene, the recipe --retrain trains, the test sequence, the single-image evaluation."""

    model_config = ConfigDict(frozen=False, validate_assignment=True)
    settings_where: ClassVar[str] = "demo config"

    scene: str = Field("ceiling", description="the synthetic scene")
    layout_seed: int = Field(0, description="its layout")
    recipe: str = Field("demo", description="what retrain trains (the shipped checkpoint was trained with it)")
    # With ``retrain``: TrainConfig fields replaced on the recipe's (e.g. {"iters": 50} for a smoke test).
    train_overrides: dict = Field(default_factory=dict, description="with retrain: TrainConfig fields replaced on "
                                  "the recipe's")
    # The test sequence (never used for training or tuning), chosen from the scene's ground truth alone (no
    # model or filter run): the first seed from 2025 up whose kidnapping lands where the view fits >= 4 copies
    # of the room and a view that names the place comes 3-10 frames later (6 copies, unique from frame 154), so
    # the demo shows the gate waiting through the ambiguity and the re-injection that follows.
    # tests/reloc/localization/test_demo.py checks it. Seed 2024 lands in a stretch with no unique view
    # for 64 frames (the kidnapped-robot benchmark's evaluation sequences hold both kinds).
    sequence_seed: int = Field(2040, description="the test sequence (never used for training or tuning)")
    frames: int = Field(300, description="its frames")
    kidnap_at: int = Field(150, description="the frame of its kidnapping")
    # The single-image evaluation: the held-out views of `reloc evaluate` (synthetic:ceiling?n=200&seed=1000),
    # so that the demo prints the figures the README reports for its checkpoint.
    eval_views: int = Field(200, description="held-out views of the single-image evaluation")
    eval_seed: int = Field(1000, description="their seed")
    seed: int = Field(0, description="seeds training (with retrain), sampling and the filter")
    localize: LocalizeConfig = Field(default_factory=LocalizeConfig, strict=False, description="the localization "
                                     "of the test sequence")

    def data_spec(self) -> str:
        return f"synthetic:{self.scene}?layout_seed={self.layout_seed}"

    def configs(self) -> tuple[ModelConfig, TrainConfig, SampleConfig]:
        recipe = load_recipe(self.recipe)
        return recipe.model, updated(recipe.train, seed=self.seed, **self.train_overrides), recipe.sample

    def cache_key(self) -> str:
        model, train, sample = self.configs()
        blob = json.dumps({"data": self.data_spec(), "model": model.model_dump(), "train": train.model_dump(),
                           "sample": sample.model_dump()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


def shipped_provenance() -> dict:
    """What the shipped checkpoint is: its command, commit, CPU, training time and measured figures."""
    try:
        return json.loads(SHIPPED_PROVENANCE.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{SHIPPED_PROVENANCE}: cannot read the shipped checkpoint's provenance ({exc})") from exc


DEMO_OUTPUTS = {"--rrd": "demo.rrd", "--json": "demo.json", "--json (config)": "demo.config.json",
                "--tum": "demo.tum", "--figure": "demo.png", "summary": "demo_summary.json"}


def run_demo(out: str | Path, cfg: DemoConfig | None = None, *, device: str = "auto", retrain: bool = False,
             progress: bool = True, recorder_kwargs: dict | None = None, overwrite: bool = False) -> dict:
    """Run the demo into the folder ``out``. Its outputs (``DEMO_OUTPUTS``) are checked before any work (an
    existing one is refused unless ``overwrite``) and appear together at the end; ``out/cache`` keeps a
    retrained model between runs."""
    cfg = cfg or DemoConfig()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: a file is in the way of the output folder")
    outputs = OutputSet({flag: out / name for flag, name in DEMO_OUTPUTS.items()}, overwrite=overwrite,
                        labels=dict.fromkeys(DEMO_OUTPUTS, "--out"))
    with outputs:
        summary = _run_demo(out, outputs, cfg, device, retrain, progress, recorder_kwargs)
        outputs.commit()
    return summary


def _run_demo(out, outputs, cfg, device, retrain, progress, recorder_kwargs) -> dict:
    from reloc.device import resolve_device
    from reloc.evaluation.evaluate import evaluate, protocol_gamma
    from reloc.localization.pipeline import SampleSource, localize, log_scene, write_outputs
    from reloc.models.checkpoint import load_checkpoint, read_checkpoint
    from reloc.outputs import provenance, write_json
    from reloc.training.train import train
    from reloc.visualization.recording_lifecycle import make_recorder
    from sequences.synthetic import make_scene

    dev = resolve_device(device)
    t0 = time.perf_counter()
    trained = False
    if retrain:
        ckpt = out / "cache" / f"cvae-{cfg.scene}-{cfg.cache_key()}.pt"
        model_cfg, train_cfg, sample_cfg = cfg.configs()
        done = read_checkpoint(ckpt)["iteration"] if ckpt.exists() else 0
        if done < train_cfg.iters + train_cfg.critic_iters:  # an interrupted run continues where it stopped
            train([cfg.data_spec()], ckpt, model_cfg, train_cfg, sample_cfg, device=dev, resume=done > 0,
                  progress=progress)
            trained = True
    else:
        ckpt = SHIPPED_CHECKPOINT
        if not ckpt.is_file():
            raise InputError(f"{ckpt}: the shipped demo checkpoint is missing; reinstall the package or run "
                             "`reloc demo --retrain`")
    train_s = time.perf_counter() - t0
    model = load_checkpoint(ckpt, dev)

    scene = make_scene(cfg.scene, layout_seed=cfg.layout_seed)
    held_out = scene.training_set(cfg.eval_views, seed=cfg.eval_seed)
    single = evaluate(model, held_out, n=cfg.localize.n_samples, gamma=protocol_gamma(held_out), seed=cfg.seed)

    seq = scene.sequence(cfg.frames, seed=cfg.sequence_seed, kidnap_at=cfg.kidnap_at)
    samples = SampleSource(model, cfg.localize.n_samples, seed=cfg.seed,
                           importance_factor=cfg.localize.importance_factor)
    lcfg = updated(cfg.localize, importance_factor=samples.importance_factor)  # the setting used, in the outputs
    t1 = time.perf_counter()
    with make_recorder(outputs.tmp("--rrd"), recording_name="cvae-reloc demo", label=str(out / "demo.rrd"),
                       **(recorder_kwargs or {})) as rec:
        log_scene(rec, seq)
        result = localize(seq, samples, lcfg, recorder=rec, progress=progress)
        rec.wait_while_serving()
    localize_s = time.perf_counter() - t1
    write_outputs(result, lcfg, outputs, extra_config={"demo": cfg.model_dump(), "checkpoint": str(ckpt)},
                  checkpoint=ckpt)
    summary = {
        "checkpoint": str(ckpt),
        "shipped": not retrain,
        "trained_now": trained,
        "train_seconds": train_s if trained else None,
        "localize_seconds": localize_s,
        "importance_factor": samples.importance_factor,
        "single_image": single.to_dict(),
        "filter": {k: v for k, v in result.metrics.items() if k != "per_frame"},
        "provenance": provenance(ckpt),
    }
    write_json(outputs.tmp("summary"), summary)
    return summary
