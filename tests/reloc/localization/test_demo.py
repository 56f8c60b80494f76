import json

import pytest

from reloc.evaluation.evaluate import evaluate, protocol_gamma
from reloc.localization.demo import SHIPPED_CHECKPOINT, DemoConfig, run_demo, shipped_provenance
from reloc.localization.pipeline import LocalizeConfig
from reloc.models.checkpoint import load_checkpoint
from reloc_io import OutputExistsError
from sequences.synthetic import make_scene

needs_shipped = pytest.mark.skipif(not SHIPPED_CHECKPOINT.is_file(), reason="no shipped demo checkpoint")


def test_retrained_demo_end_to_end_and_cache(tmp_path):
    # The demo recipe, shrunk to seconds: a 4-step CVAE and a 3-step critic stage on a small pool.
    small = {"iters": 4, "critic_iters": 3, "critic_pool": 64, "val_every": 0, "batch_size": 4}
    cfg = DemoConfig(train_overrides=small, frames=30, kidnap_at=15, eval_views=4,
                     localize=LocalizeConfig(n_samples=100))
    s1 = run_demo(tmp_path, cfg, device="cpu", retrain=True, progress=False)
    assert s1["trained_now"] and not s1["shipped"]
    for name in ("demo.rrd", "demo.json", "demo.png", "demo.tum", "demo.config.json", "demo_summary.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    m = json.loads((tmp_path / "demo.json").read_text())
    assert m["frames"] == 30 and m["kidnap_frames"] == [15]
    before = sorted((p.name, p.stat().st_size) for p in tmp_path.iterdir())
    with pytest.raises(OutputExistsError, match="--out .*demo.rrd: already exists"):  # before any work
        run_demo(tmp_path, cfg, device="cpu", retrain=True, progress=False)
    assert sorted((p.name, p.stat().st_size) for p in tmp_path.iterdir()) == before
    s2 = run_demo(tmp_path, cfg, device="cpu", retrain=True, progress=False, overwrite=True)
    assert not s2["trained_now"] and s2["checkpoint"] == s1["checkpoint"]


@needs_shipped
def test_the_shipped_checkpoint_loads_and_samples_what_its_provenance_claims():
    """The figures in demo_ceiling.json were measured on the demo's 200 held-out views; the first 30 of them must
    still reach the recorded recall within two views' worth, and the critic's sampling is the default."""
    p = shipped_provenance()
    model = load_checkpoint(SHIPPED_CHECKPOINT)
    assert model.sample_config.importance_factor == p["sample_config"]["importance_factor"] == 8
    scene = make_scene("ceiling", layout_seed=0)
    views = scene.training_set(DemoConfig().eval_views, seed=DemoConfig().eval_seed)
    first = [views[i] for i in range(30)]
    r = evaluate(model, first, n=1000, gamma=protocol_gamma(views), seed=0)
    claimed = p["first_30_views"]
    for key, value in claimed["recall"].items():
        assert abs(r.recall[key] - value) <= 2 / 30 + 1e-9, key
    assert abs(r.mode_coverage - claimed["mode_coverage"]) <= 0.05
    assert abs(r.mode_precision - claimed["mode_precision"]) <= 0.05
    assert r.recall["0.3m_20deg"] >= 0.85


@needs_shipped
def test_the_shipped_demo_runs_from_the_package(tmp_path):
    cfg = DemoConfig(frames=40, kidnap_at=20, eval_views=4, localize=LocalizeConfig(n_samples=200))
    s = run_demo(tmp_path, cfg, device="cpu", progress=False)
    assert s["shipped"] and s["importance_factor"] == 8
    assert (tmp_path / "demo.rrd").stat().st_size > 0


def test_demo_scenario_kidnaps_into_an_ambiguous_place_that_a_view_soon_names():
    """The demo's sequence was chosen on ground truth alone: the kidnapping lands where the view fits >= 4
    copies of the room, and the first view that names the place comes 3-10 frames later."""
    cfg = DemoConfig()
    scene = make_scene(cfg.scene, layout_seed=cfg.layout_seed)
    seq = scene.sequence(cfg.frames, seed=cfg.sequence_seed, kidnap_at=cfg.kidnap_at)
    n_modes = [len(seq[i].true_modes_N44) for i in range(cfg.kidnap_at, cfg.frames)]
    first_unique = n_modes.index(1)
    assert seq[cfg.kidnap_at].kidnapped and n_modes[0] >= 4 and 3 <= first_unique <= 10
