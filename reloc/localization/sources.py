"""Open what the localization commands run on: sequences (files or synthetic specs) and posteriors."""

from __future__ import annotations

from urllib.parse import parse_qsl

from reloc.errors import InputError

# Keys of a synthetic sequence spec that shape the trajectory rather than the scene, and what they take
# (sequences._common.checked_number's kind / lo / hi; nuisances is true or false, kidnap_at a frame index).
SEQUENCE_KEYS = {"frames": 300, "seed": 0, "kidnap_at": None, "rate_hz": None, "nuisances": False}
SEQUENCE_RULES = {"frames": {"kind": int, "lo": 1, "hi": 1_000_000}, "seed": {"kind": int, "lo": 0, "hi": 2**63 - 1},
                  "rate_hz": {"lo": 0, "lo_open": True}}


def open_localize_sequence(spec: str):
    """A path any reader opens, or ``synthetic:ceiling?layout_seed=0&frames=300&seed=3&kidnap_at=150``."""
    from reloc.data import _parse_value, is_synthetic, make_spec_scene, open_data, spec_option

    if not is_synthetic(spec):
        return open_data(spec)
    from sequences.synthetic import Nuisances

    body = spec[len("synthetic:"):]
    name, _, query = body.partition("?")
    try:
        options = {k: _parse_value(v) for k, v in parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))}
    except ValueError as exc:
        raise InputError(f"{spec!r}: options must read key=value&key=value") from exc
    seq_opts = {k: options.pop(k, default) for k, default in SEQUENCE_KEYS.items()}
    for key, rule in SEQUENCE_RULES.items():
        if seq_opts[key] is not None:
            seq_opts[key] = spec_option(spec, key, seq_opts[key], **rule)
    frames, kidnap_at = seq_opts["frames"], seq_opts["kidnap_at"]
    if kidnap_at is not None:
        kidnap_at = spec_option(spec, "kidnap_at", kidnap_at, kind=int, lo=1, hi=max(1, frames - 1))
        if frames < 2:
            raise InputError(f"{spec!r}: option kidnap_at: needs frames >= 2, got frames={frames}")
    if not isinstance(seq_opts["nuisances"], bool):
        raise InputError(f"{spec!r}: option nuisances: expected true or false, got {seq_opts['nuisances']!r}")
    scene = make_spec_scene(spec, name, options)
    kwargs = {"rate_hz": seq_opts["rate_hz"]} if seq_opts["rate_hz"] is not None else {}
    return scene.sequence(frames, seed=seq_opts["seed"], kidnap_at=kidnap_at,
                          nuisances=Nuisances.realistic() if seq_opts["nuisances"] else None, **kwargs)


def open_sample_source(checkpoint: str, *, n: int, seed: int, device: str = "auto", precision: str = "fp32",
                       model=None, importance_factor: int | None = None, cache: bool = False):
    """``oracle`` (a synthetic sequence's exact posterior) or a checkpoint's model, as a SampleSource.

    Pass ``model`` to reuse one already loaded from that checkpoint. ``cache``: keep every frame's samples, for
    a caller that runs the same frames again (``SampleSource``; the oracle keeps none).
    """
    from reloc.localization.pipeline import OracleSamples, SampleSource

    if checkpoint == "oracle":
        if importance_factor not in (None, 1):
            raise InputError("--importance-factor needs a checkpoint with an importance critic; the oracle has none")
        return OracleSamples(n, seed=seed), None
    from reloc.device import resolve_device
    from reloc.inference.sampling import resolve_precision
    from reloc.models.checkpoint import load_checkpoint

    if model is None:
        model = load_checkpoint(checkpoint, resolve_device(device))
    return SampleSource(model, n, seed=seed, precision=resolve_precision(precision, model),
                        importance_factor=importance_factor, cache=cache), model


def scene_overrides_of(model, scene_name: str) -> dict:
    """The scene config a model was trained on, when its training data was that synthetic scene."""
    from reloc.data import is_synthetic, parse_synthetic_spec

    for spec in getattr(model, "data_specs", None) or []:
        if is_synthetic(spec):
            name, overrides, _ = parse_synthetic_spec(spec)
            if name == scene_name:
                return dict(overrides)
    return {}
