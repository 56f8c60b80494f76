"""`reloc config --example`: every setting at its default, as annotated YAML, generated from the declarations.

docs/settings.example.yaml is its output; tests/test_settings.py regenerates it and compares, so the file cannot
go stale, and loads each of its sections with the loader that reads it.
"""

from __future__ import annotations

import argparse
import inspect

HEADER = """\
# Every setting of cvae-reloc at its default, generated from the declarations by `reloc config --example`
# (tests/test_settings.py fails when this file and the code disagree: regenerate it, do not edit it).
# Above each field its description, after it what it takes.
#
# model, train, sample: what `reloc train --config FILE` reads (any subset, applied on the --preset recipe).
# filter: what `--filter-config FILE` of `reloc localize` and `reloc kidnap` reads (its fields, at the top level).
# localize, recording, kidnap, demo: the settings of those runs (set by the commands' flags); their filter and
# localization are the sections above.
"""


def sections() -> list[tuple[str, type, tuple[str, ...]]]:
    """(section name, config class, fields left to another section) of the example, in its order."""
    from filter import FilterConfig
    from reloc.config import ModelConfig, SampleConfig, TrainConfig
    from reloc.localization.demo import DemoConfig
    from reloc.localization.kidnap import KidnapConfig
    from reloc.localization.pipeline import LocalizeConfig
    from reloc.visualization.recording_content import RecordingConfig

    return [("model", ModelConfig, ()), ("train", TrainConfig, ()), ("sample", SampleConfig, ()),
            ("filter", FilterConfig, ()), ("localize", LocalizeConfig, ("filter",)),
            ("recording", RecordingConfig, ()), ("kidnap", KidnapConfig, ("localize",)),
            ("demo", DemoConfig, ("localize",))]


def example_text() -> str:
    from reloc.config import example_yaml

    lines = [HEADER.rstrip("\n")]
    for name, cls, skip in sections():
        summary = " ".join(inspect.cleandoc(cls.__doc__).split("\n\n")[0].split())
        lines += ["", f"# {summary}", f"{name}:", *example_yaml(cls, indent=2, skip=skip)]
    return "\n".join(lines) + "\n"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("config", help="print every setting at its default as annotated YAML (--example)")
    p.add_argument("--example", action="store_true", required=True,
                   help="print the example settings file (docs/settings.example.yaml)")
    return p


def run(args) -> int:
    print(example_text(), end="")
    return 0
