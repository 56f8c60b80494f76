"""The embedded demo: train a CPU-sized CVAE on the ceiling scene, then localize a kidnapped robot.

Everything is deterministic from its config; the trained model is cached under ``<out>/cache`` keyed by
a hash of that config, so a second run skips training.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from filter import FilterConfig

from .config import ModelConfig, TrainConfig, load_recipe
from .pipeline import LocalizeConfig


@dataclass
class DemoConfig:
    scene: str = "ceiling"
    layout_seed: int = 0
    train_iters: int = 2200  # 259 s of training on 2 CPU cores (see README)
    sequence_seed: int = 2024  # the test sequence (never used for training or tuning)
    frames: int = 300
    kidnap_at: int = 150
    eval_views: int = 100  # held-out single-image evaluation
    seed: int = 0
    # The demo's 5-minute model is weak (mode precision ~0.06): its samples almost never put 80 % in one mode,
    # so the default ambiguity gate would hold re-injection back for good after the kidnapping (measured: no
    # recovery, median error 0.82 m). The demo lets the gate give way after 10 frames held back (recovery
    # after 87 frames, ATE 0.170 m; gate off: 80 frames, 0.205 m; README, The demo).
    localize: LocalizeConfig = field(default_factory=lambda: LocalizeConfig(
        filter=FilterConfig(injection_gate_patience=10)))

    def data_spec(self) -> str:
        return f"synthetic:{self.scene}?layout_seed={self.layout_seed}"

    def model_and_train(self) -> tuple[ModelConfig, TrainConfig]:
        recipe = load_recipe("cpu")
        model, train = recipe.model, recipe.train
        # lr 1e-3 instead of the preset's 3e-4: at this 5-minute budget it took held-out recall@0.3m/20deg from
        # 0.00 to 0.36 (one run each, README); the 30-minute run keeps the preset's rate.
        train = replace(train, iters=self.train_iters, lr=1e-3, val_every=0, ckpt_every=500, seed=self.seed)
        return model, train

    def cache_key(self) -> str:
        model, train = self.model_and_train()
        blob = json.dumps({"data": self.data_spec(), "model": asdict(model), "train": asdict(train)}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


def run_demo(out: str | Path, cfg: DemoConfig | None = None, *, device: str = "auto", retrain: bool = False,
             progress: bool = True, recorder_kwargs: dict | None = None) -> dict:
    from sequences.synthetic import make_scene

    from .checkpoint import load_checkpoint
    from .device import resolve_device
    from .evaluate import evaluate
    from .pipeline import SampleSource, localize, write_json, write_outputs
    from .recording import make_recorder
    from .train import train

    cfg = cfg or DemoConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(device)
    ckpt = out / "cache" / f"cvae-{cfg.scene}-{cfg.cache_key()}.pt"
    t0 = time.perf_counter()
    trained = False
    if retrain or not ckpt.exists():
        model_cfg, train_cfg = cfg.model_and_train()
        train([cfg.data_spec()], ckpt, model_cfg, train_cfg, device=dev, overwrite=True, progress=progress)
        trained = True
    train_s = time.perf_counter() - t0
    model = load_checkpoint(ckpt, dev)

    scene = make_scene(cfg.scene, layout_seed=cfg.layout_seed)
    held_out = scene.training_set(cfg.eval_views, seed=cfg.sequence_seed)
    single = evaluate(model, held_out, n=cfg.localize.n_samples, gamma=0.05, seed=cfg.seed)

    seq = scene.sequence(cfg.frames, seed=cfg.sequence_seed, kidnap_at=cfg.kidnap_at)
    samples = SampleSource(model, cfg.localize.n_samples, seed=cfg.seed)
    from .commands.localize import log_scene

    with make_recorder(out / "demo.rrd", recording_name="cvae-reloc demo", **(recorder_kwargs or {})) as rec:
        log_scene(rec, seq)
        result = localize(seq, samples, cfg.localize, recorder=rec, progress=progress)
        rec.wait_while_serving()
    write_outputs(result, cfg.localize, json_path=out / "demo.json", tum_path=out / "demo.tum",
                  figure_path=out / "demo.png", extra_config={"demo": asdict(cfg), "checkpoint": str(ckpt)})
    summary = {
        "checkpoint": str(ckpt),
        "trained_now": trained,
        "train_seconds": train_s if trained else None,
        "single_image": single.to_dict() if hasattr(single, "to_dict") else single,
        "filter": {k: v for k, v in result.metrics.items() if k != "per_frame"},
    }
    write_json(out / "demo_summary.json", summary)
    return summary
