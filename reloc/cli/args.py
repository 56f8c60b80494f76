"""Argument groups that several subcommands share, the configs built from them, and the checks every argument
passes before a command does any work.

Checks come in two kinds. Value checks are argparse ``type=`` functions (``positive_int``, ``seed``,
``fraction``, ...): a bad value stops parsing with one line naming the flag. Resource checks
(``check_memory``) run first thing in a command's ``run``, before any model is loaded or array allocated:
they estimate what the request needs and refuse it, with the estimate, when it cannot fit.
"""

from __future__ import annotations

import argparse
import os

from reloc.errors import InputError

MAX_SEED = 2**63 - 1  # numpy and torch both take any seed in 0..2**63-1
MAX_FRAMES = 1_000_000  # of a rendered sequence or a kidnapped run (about 18 h at 15 Hz)
# The filter's cost grows with N: ~1.2 s per frame per million particles on one core of this project's CPU, and
# ~0.55 KB per particle (measured, localize on the ceiling); a million is 500 times the default.
MAX_PARTICLES = 1_000_000
PARTICLE_BYTES = 1024  # per particle: the measured 0.55 KB, doubled for the estimate
# Per decoded posterior sample: about 5 decoder layers x 128 float32 activations (measured ~1.2 KB with
# the importance factor 1, ~2.3 KB with the critic also scoring each sample); the kept ones also go through
# numpy (R 9 + t 3, float64, a few copies).
DECODED_SAMPLE_BYTES = 2560
KEPT_SAMPLE_BYTES = 300


# --- value checks (argparse types) -------------------------------------------------------------------------

def number_arg(kind: type = float, *, lo=None, hi=None, lo_open: bool = False, name: str | None = None):
    """An argparse ``type=`` for a number in a range (``sequences._common.checked_number``'s terms)."""
    from sequences._common import checked_number

    def parse(text: str):
        try:
            return checked_number(text, kind, lo=lo, hi=hi, lo_open=lo_open)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = name or kind.__name__
    return parse


positive_int = number_arg(int, lo=1, name="positive_int")
nonnegative_int = number_arg(int, lo=0, name="nonnegative_int")
seed = number_arg(int, lo=0, hi=MAX_SEED, name="seed")
positive_float = number_arg(float, lo=0, lo_open=True, name="positive_float")
nonnegative_float = number_arg(float, lo=0, name="nonnegative_float")
fraction = number_arg(float, lo=0, hi=1, lo_open=True, name="fraction")  # in (0, 1]
frame_count = number_arg(int, lo=1, hi=MAX_FRAMES, name="frame_count")
particle_count = number_arg(int, lo=1, hi=MAX_PARTICLES, name="particle_count")


# --- resource checks ---------------------------------------------------------------------------------------

def available_memory() -> int | None:
    """Bytes of memory a new allocation can get: MemAvailable of /proc/meminfo, else free physical pages."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if n >= size:
            return f"{n / size:.0f} {unit}" if n >= 10 * size else f"{n / size:.1f} {unit}"
    return f"{n / 1e3:.0f} kB"


def check_memory(what: str, need_bytes: float, available: int | None = None) -> None:
    """Refuse a request (``what``: the flags that make it large, with their values) that needs more memory
    than is available; an unknown amount available passes."""
    available = available_memory() if available is None else available
    if available is not None and need_bytes > available:
        raise InputError(f"{what}: needs about {format_bytes(need_bytes)}, {format_bytes(available)} available")


def sampling_bytes(n: int, importance_factor: int = 1, batch: int = 1) -> int:
    """Memory of drawing ``n`` samples for each of ``batch`` images at once (``importance_factor`` times as
    many decoded and scored)."""
    return batch * n * (importance_factor * DECODED_SAMPLE_BYTES + KEPT_SAMPLE_BYTES)


def check_importance_flag(args) -> None:
    """``--importance-factor`` a whole number >= 1 where given (whether the checkpoint has a critic is known
    only once it is loaded), and never above 1 for the oracle."""
    if args.importance_factor is None:
        return
    from reloc.inference.sampling import check_importance

    check_importance(args.importance_factor)
    if getattr(args, "checkpoint", None) == "oracle" and args.importance_factor != 1:
        raise InputError(f"--importance-factor {args.importance_factor}: needs a checkpoint with an importance "
                         "critic; the oracle has none")


def check_sampling_memory(n_flag: str, n: int, importance_factor: int | None, *, batch: int = 1,
                          batch_flag: str = "") -> None:
    """``check_memory`` of drawing ``n`` samples per image (``n_flag``: e.g. ``--n``)."""
    k = importance_factor or 1
    what = f"{n_flag} {n}" + (f" with {batch_flag} {batch}" if batch_flag else "")
    what += f" (x {k} importance factor)" if k > 1 else ""
    check_memory(what, sampling_bytes(n, k, batch))


def check_filter_resources(args, cfg, checkpoint_samples: bool, importance_factor: int | None = None) -> None:
    """``localize`` / ``kidnap``: the particle count of the resolved filter config within MAX_PARTICLES, and
    the particles plus one frame's posterior samples within the memory available (``importance_factor``:
    the one sampling uses, where it is known; else ``--importance-factor``)."""
    n = cfg.n_particles
    if args.particles is None and n > MAX_PARTICLES:  # --particles itself is checked by its type
        raise InputError(f"--filter-config {args.filter_config}: n_particles: expected an integer in "
                         f"1..{MAX_PARTICLES}, got {n}")
    source = (f"--particles {n}" if args.particles is not None
              else f"--filter-config {args.filter_config}: n_particles {n}")
    k = importance_factor or args.importance_factor or 1
    filter_bytes = n * PARTICLE_BYTES
    samples_bytes = sampling_bytes(args.samples, k) if checkpoint_samples else args.samples * KEPT_SAMPLE_BYTES
    what = source if filter_bytes >= samples_bytes else f"--samples {args.samples}" + (
        f" (x {k} importance factor)" if k > 1 and checkpoint_samples else "")
    check_memory(what, filter_bytes + samples_bytes)


def add_sampling_args(p) -> None:
    """``--precision``, ``--importance-factor``: how posterior samples are drawn."""
    from reloc.config import PRECISIONS

    p.add_argument("--precision", choices=PRECISIONS, default="fp32", help="backbone precision (auto: bf16 where "
                   "native and validated for the checkpoint)")
    # Checked in run (check_importance_flag), with the library's message: run returns 2 like for a checkpoint
    # without a critic.
    p.add_argument("--importance-factor", type=int, default=None, help="draw this many times the "
                   "samples and keep the requested number by resampling with the checkpoint's importance critic "
                   "(1: off; default: the checkpoint's own sampling setting)")
    p.add_argument("--engine", choices=["auto", "torch", "onnxruntime"], default="auto",
                   help="where the backbone runs on a CPU in fp32 (auto: ONNX Runtime when installed, the optional "
                   "'onnx' extra, else torch)")


def filter_config(args, **fields):
    """The FilterConfig of ``localize`` / ``kidnap``: defaults, then ``--filter-config``, then ``--particles`` and
    ``fields`` (flags such as ``--injection``); a flag left out (None) keeps the file's value."""
    from filter import FilterConfig
    from reloc.config import load_filter_yaml, updated

    cfg = load_filter_yaml(args.filter_config) if args.filter_config is not None else FilterConfig()
    given = {"n_particles": args.particles, **fields}
    return updated(cfg, **{k: v for k, v in given.items() if v is not None})


def fmt(value, spec: str = ".3f") -> str:
    """A number for a summary table; "-" where there is none (e.g. a filter that never converged)."""
    return "-" if value is None else format(value, spec)


def print_rows(rows: list[tuple[str, str]]) -> None:
    """A two-column summary table, the keys padded to one width."""
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")


def add_overwrite_arg(p) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing outputs (an output that is also an input of the run is always refused)")


def output_set(args, outputs: dict, inputs: dict, **kwargs):
    """The run's outputs (``{flag: path}``), checked against ``--overwrite`` and its inputs before any work
    (``reloc_io.OutputSet``)."""
    from reloc_io import OutputSet

    return OutputSet(outputs, inputs=inputs, overwrite=getattr(args, "overwrite", False), **kwargs)
