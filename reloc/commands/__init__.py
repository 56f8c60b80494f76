"""One module per subcommand. Each defines ``add_parser(subparsers)`` and ``run(args) -> int``.

Command modules only parse arguments and call library functions; they never hold algorithms.
"""

# Order is the order shown in `reloc --help`. A module listed here that does not exist yet is skipped.
COMMANDS = ["scene", "info", "train", "evaluate", "sample", "localize", "kidnap", "demo", "bench"]


def filter_config(args):
    """The FilterConfig of ``localize`` / ``kidnap``: defaults, then ``--filter-config``, then ``--particles``."""
    from dataclasses import replace

    from filter import FilterConfig

    from ..config import load_filter_yaml

    cfg = load_filter_yaml(args.filter_config) if args.filter_config is not None else FilterConfig()
    return replace(cfg, n_particles=args.particles)
