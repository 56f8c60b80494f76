"""Every setting is declared once (reloc_io.settings): the example settings file is generated from the declarations
and cannot go stale, it loads with the loaders that read each of its sections, and a bad value is one line of the
config's own error type naming the config, the field path, what was expected and what came."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from filter import FilterConfig, FilterError, MotionNoise
from reloc.cli import main
from reloc.cli.config import example_text, sections
from reloc.config import (
    ModelConfig,
    SampleConfig,
    SynthesisConfig,
    TrainConfig,
    load_filter_yaml,
    load_yaml,
    without_critic,
)
from reloc.errors import InputError
from reloc.localization.pipeline import LocalizeConfig
from reloc.visualization.recording_content import RecordingConfig, RecordingError
from reloc_io.settings import Settings, default_of, nested_settings, updated

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "settings.example.yaml"


def test_the_committed_example_is_what_the_declarations_generate(capsys):
    assert EXAMPLE.read_text() == example_text(), "regenerate: reloc config --example > docs/settings.example.yaml"
    assert main(["config", "--example"]) == 0
    assert capsys.readouterr().out == EXAMPLE.read_text()


def test_the_example_loads_with_the_loaders_of_its_sections(tmp_path):
    doc = yaml.safe_load(EXAMPLE.read_text())
    assert list(doc) == [name for name, _, _ in sections()]
    train_file = tmp_path / "train.yaml"
    train_file.write_text(yaml.safe_dump({k: doc[k] for k in ("model", "train", "sample")}))
    assert load_yaml(train_file, ModelConfig(), TrainConfig(), SampleConfig()) == \
        (ModelConfig(), TrainConfig(), SampleConfig())
    filter_file = tmp_path / "filter.yaml"
    filter_file.write_text(yaml.safe_dump(doc["filter"]))
    assert load_filter_yaml(filter_file) == FilterConfig()
    for name, cls, skip in sections():
        data = dict(doc[name])
        for key in skip:  # a nested config the example gives as its own section
            nested = nested_settings(cls.model_fields[key])
            data[key] = next(doc[n] for n, c, _ in sections() if c is nested) if default_of(cls, key) else None
        assert cls.model_validate(data) == cls(), name


def every_field(cls: type[Settings], prefix: str = ""):
    for name, info in cls.model_fields.items():
        yield f"{cls.__name__}.{prefix}{name}", info
        if nested_settings(info) is not None:
            yield from every_field(nested_settings(info), f"{prefix}{name}.")


@pytest.mark.parametrize("cls", [c for _, c, _ in sections()], ids=lambda c: c.__name__)
def test_every_setting_has_a_one_line_description_and_round_trips(cls):
    for where, info in every_field(cls):
        assert info.description and "\n" not in info.description, where
    assert cls.model_validate(cls().model_dump()) == cls()
    assert cls.__doc__, cls.__name__


@pytest.mark.parametrize("make, error, message", [
    (lambda: FilterConfig(outlier_weight=1.5), FilterError,
     "FilterConfig.outlier_weight: expected a number in (0, 1), got 1.5"),
    (lambda: FilterConfig(motion={"alpha1": "x"}), FilterError,
     "FilterConfig.motion.alpha1: expected a number, got 'x'"),
    (lambda: MotionNoise(floor_rot_deg=None), FilterError,
     "FilterConfig.motion.floor_rot_deg: expected a number, got None"),
    (lambda: FilterConfig(kde_max_samples=0), FilterError,
     "FilterConfig.kde_max_samples: expected null or an integer >= 1, got 0"),
    (lambda: FilterConfig(n_particles=2.0), FilterError, "FilterConfig.n_particles: expected an integer >= 1, got 2.0"),
    (lambda: TrainConfig(val_gamma=1.5), InputError,
     "train config [val_gamma]: expected a fraction in (0, 1], got 1.5"),
    (lambda: TrainConfig(synthesis={"mode": False}), InputError,
     "train config [synthesis.mode]: expected one of off, rotation, depth, got False (YAML reads an unquoted off, on, "
     "yes or no as a boolean: quote it, e.g. \"off\")"),
    (lambda: SynthesisConfig(sigma_deg=float("inf")), InputError,
     "train config [synthesis.sigma_deg]: expected a number >= 0, got inf"),
    (lambda: TrainConfig(augment={"hue": 0.1, "gamma": 1}), InputError,
     "train config [augment]: unknown key(s) hue, gamma; expected some of brightness, contrast, saturation, "
     "color_gain, blur_prob, blur_sigma_max, random_crop"),
    (lambda: ModelConfig(image_size=300), InputError,
     "model config [resize_size]: expected >= image_size (300), got 256"),
    (lambda: ModelConfig.model_validate([1], where="m.yaml: model"), InputError,
     "m.yaml: model: expected a mapping, got [1]"),
    (lambda: LocalizeConfig(filter={"n_particles": 0}), InputError,
     "localize config [filter.n_particles]: expected an integer >= 1, got 0"),
    (lambda: RecordingConfig(heavy_every=0), RecordingError,
     "recording config [heavy_every]: expected an integer >= 1, got 0"),
])
def test_a_bad_value_is_one_line_of_the_configs_own_error(make, error, message):
    with pytest.raises(error) as info:
        make()
    assert str(info.value) == message


def test_updated_validates_and_keeps_what_it_is_not_told():
    cfg = TrainConfig(synthesis=SynthesisConfig(mode="depth", fraction=0.25))
    changed = updated(cfg, iters=5, synthesis={"sigma_deg": 3.0})  # a mapping changes only the fields it names
    assert (changed.iters, changed.synthesis) == (5, SynthesisConfig(mode="depth", fraction=0.25, sigma_deg=3.0))
    assert cfg.iters == 30_000  # frozen, unchanged
    with pytest.raises(InputError, match=r"train config \[iters\]: expected an integer >= 1, got 0"):
        updated(cfg, iters=0)
    with pytest.raises(InputError, match=r"train config: unknown key\(s\) iterations"):
        updated(cfg, iterations=5)
    assert without_critic(ModelConfig(critic_depth=3), TrainConfig(critic_iters=9), SampleConfig(importance_factor=4)) \
        == (ModelConfig(), TrainConfig(), SampleConfig())


def test_configs_that_are_not_frozen_validate_assignments():
    cfg = LocalizeConfig()
    cfg.importance_factor = 4
    assert cfg.importance_factor == 4
    with pytest.raises(InputError, match=r"localize config \[proposal\]: expected one of cvae, uniform, got 'best'"):
        cfg.proposal = "best"
    with pytest.raises(FilterError, match=r"FilterConfig.injection"):
        cfg.filter.injection = "sometimes"
    with pytest.raises(Exception, match="frozen"):
        TrainConfig().iters = 5


def test_the_shipped_checkpoints_stored_configs_validate():
    meta = yaml.safe_load((ROOT / "reloc" / "assets" / "demo_ceiling.pt.yaml").read_text())
    assert ModelConfig.model_validate(meta["model_config"]).critic_depth == 3
    assert TrainConfig.model_validate(meta["train_config"]).synthesis == SynthesisConfig()  # stored before it existed
    assert SampleConfig.model_validate(meta["sample_config"]).importance_factor == 8
