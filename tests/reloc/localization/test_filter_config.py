"""--filter-config: FilterConfig overrides from YAML, with one-line errors naming the file and the field."""

import pytest

from filter import FilterConfig
from reloc.config import load_filter_yaml
from reloc.errors import InputError


def test_overrides_apply_on_top_of_the_defaults_including_the_motion_model(tmp_path):
    path = tmp_path / "f.yaml"
    path.write_text("outlier_weight: 0.2\nmode_weight_power: 1\nmotion:\n  alpha1: 0.1\nkde_max_samples: null\n")
    cfg = load_filter_yaml(path)
    assert cfg.outlier_weight == 0.2 and cfg.mode_weight_power == 1.0 and cfg.kde_max_samples is None
    assert cfg.motion.alpha1 == 0.1 and cfg.motion.alpha2 == FilterConfig().motion.alpha2
    assert cfg.bandwidth_trans_m == FilterConfig().bandwidth_trans_m


@pytest.mark.parametrize("text, match", [
    ("outlier: 0.2\n", r"f\.yaml: FilterConfig: unknown key\(s\) outlier; expected some of n_particles"),
    ("outlier_weight: 2.0\n", r"f\.yaml: FilterConfig\.outlier_weight: expected a number in \(0, 1\)"),
    ("outlier_weight: high\n", r"f\.yaml: FilterConfig\.outlier_weight: expected a number in \(0, 1\), got 'high'"),
    ("motion:\n  alpha9: 1\n", r"f\.yaml: FilterConfig\.motion: unknown key\(s\) alpha9"),
    ("[1, 2\n", r"f\.yaml: not valid YAML"),
])
def test_bad_files_name_the_file_and_the_field(tmp_path, text, match):
    path = tmp_path / "f.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        load_filter_yaml(path)


def test_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="cannot read filter config"):
        load_filter_yaml(tmp_path / "nope.yaml")


@pytest.mark.parametrize("name", ["kidnap-modebal/filter_previous_defaults.yaml",
                                  "kidnap-gate/filter_ambiguity_gate.yaml", "kidnap-gate/filter_no_gate.yaml",
                                  "cpu-recipe/filter_gate0.8_outlier0.1.yaml",
                                  "cpu-recipe/filter_gate0.9_outlier0.2.yaml"])
def test_the_filter_configs_of_the_archive_load(name):
    """The archived kidnap commands pass these with --filter-config: they must stay valid FilterConfigs."""
    from pathlib import Path

    from reloc.config import load_filter_yaml

    cfg = load_filter_yaml(Path(__file__).resolve().parents[3] / "docs" / "experiments" / name)
    assert cfg.n_particles == 2000
    if name.startswith("cpu-recipe/"):  # the old and the new defaults
        gate, floor = (0.8, 0.1) if "gate0.8" in name else (0.9, 0.2)
        assert (cfg.injection_min_top_share, cfg.outlier_weight) == (gate, floor)
        assert (gate, floor) != (0.9, 0.2) or cfg == FilterConfig()
    elif name.endswith("filter_ambiguity_gate.yaml"):
        assert cfg.injection_min_top_share == 0.8
    else:  # the configurations of the results without the gate
        assert cfg.injection_min_top_share == 0.0


@pytest.mark.parametrize("command", ["localize", "kidnap"])
def test_flags_left_out_keep_the_filter_config_file(tmp_path, command):
    from reloc.cli import build_parser
    from reloc.cli.args import filter_config

    path = tmp_path / "f.yaml"
    path.write_text("n_particles: 500\ninjection: none\n")
    base = [command, "--checkpoint", "m.pt", "--json", "x.json", "--filter-config", str(path)]
    if command == "localize":
        base = [command, "--checkpoint", "m.pt", "--sequence", "s", "--filter-config", str(path)]
    cfg = filter_config(build_parser().parse_args(base))
    assert (cfg.n_particles, cfg.injection) == (500, "none")
    assert filter_config(build_parser().parse_args([*base, "--particles", "100"])).n_particles == 100
    default_gate = FilterConfig().injection_min_top_share
    assert filter_config(build_parser().parse_args(base)).injection_min_top_share == default_gate
