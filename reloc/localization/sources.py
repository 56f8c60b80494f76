"""Open what the localization commands run on: sequences (files or synthetic specs) and posteriors."""

from __future__ import annotations

from urllib.parse import parse_qsl

from reloc.errors import InputError

# Keys of a synthetic sequence spec that shape the trajectory rather than the scene.
SEQUENCE_KEYS = {"frames": 300, "seed": 0, "kidnap_at": None, "rate_hz": None, "nuisances": False}


def open_localize_sequence(spec: str):
    """A path any reader opens, or ``synthetic:ceiling?layout_seed=0&frames=300&seed=3&kidnap_at=150``."""
    from reloc.data import _parse_value, is_synthetic, open_data

    if not is_synthetic(spec):
        return open_data(spec)
    from sequences.synthetic import Nuisances, make_scene

    body = spec[len("synthetic:"):]
    name, _, query = body.partition("?")
    try:
        options = {k: _parse_value(v) for k, v in parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))}
    except ValueError as exc:
        raise InputError(f"{spec!r}: options must read key=value&key=value") from exc
    seq_opts = {k: options.pop(k, default) for k, default in SEQUENCE_KEYS.items()}
    scene = make_scene(name, **options)
    kwargs = {"rate_hz": float(seq_opts["rate_hz"])} if seq_opts["rate_hz"] else {}
    return scene.sequence(int(seq_opts["frames"]), seed=int(seq_opts["seed"]),
                          kidnap_at=None if seq_opts["kidnap_at"] is None else int(seq_opts["kidnap_at"]),
                          nuisances=Nuisances.realistic() if seq_opts["nuisances"] else None, **kwargs)


def open_sample_source(checkpoint: str, *, n: int, seed: int, device: str = "auto", precision: str = "fp32",
                       model=None, importance_factor: int | None = None):
    """``oracle`` (a synthetic sequence's exact posterior) or a checkpoint's model, as a SampleSource.

    Pass ``model`` to reuse one already loaded from that checkpoint.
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
                        importance_factor=importance_factor), model


def scene_overrides_of(model, scene_name: str) -> dict:
    """The scene config a model was trained on, when its training data was that synthetic scene."""
    from reloc.data import is_synthetic, parse_synthetic_spec

    for spec in getattr(model, "data_specs", None) or []:
        if is_synthetic(spec):
            name, overrides, _ = parse_synthetic_spec(spec)
            if name == scene_name:
                return dict(overrides)
    return {}
