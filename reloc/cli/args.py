"""Argument groups that several subcommands share, and the configs built from them."""


def add_sampling_args(p) -> None:
    """``--precision``, ``--importance-factor``: how posterior samples are drawn."""
    from reloc.config import PRECISIONS

    p.add_argument("--precision", choices=PRECISIONS, default="fp32", help="backbone precision (auto: bf16 where "
                   "native and validated for the checkpoint)")
    p.add_argument("--importance-factor", type=int, default=None, help="draw this many times the samples and keep "
                   "the requested number by resampling with the checkpoint's importance critic (1: off; default: "
                   "the checkpoint's own sampling setting)")


def filter_config(args, **fields):
    """The FilterConfig of ``localize`` / ``kidnap``: defaults, then ``--filter-config``, then ``--particles`` and
    ``fields`` (flags such as ``--injection``); a flag left out (None) keeps the file's value."""
    from dataclasses import replace

    from filter import FilterConfig
    from reloc.config import load_filter_yaml

    cfg = load_filter_yaml(args.filter_config) if args.filter_config is not None else FilterConfig()
    given = {"n_particles": args.particles, **fields}
    return replace(cfg, **{k: v for k, v in given.items() if v is not None})


def fmt(value, spec: str = ".3f") -> str:
    """A number for a summary table; "-" where there is none (e.g. a filter that never converged)."""
    return "-" if value is None else format(value, spec)


def print_rows(rows: list[tuple[str, str]]) -> None:
    """A two-column summary table, the keys padded to one width."""
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
