"""One module per subcommand. Each defines ``add_parser(subparsers)`` and ``run(args) -> int``.

Command modules only parse arguments and call library functions; they never hold algorithms.
"""

# Order is the order shown in `reloc --help`. A module listed here that does not exist yet is skipped.
COMMANDS = ["scene", "info", "train", "evaluate", "sample", "localize", "kidnap", "demo", "bench"]


def add_sampling_args(p) -> None:
    """``--precision``, ``--refine-steps``, ``--refine-temperature``, ``--importance-factor``: how posterior
    samples are drawn."""
    from ..config import DEFAULT_REFINE_TEMPERATURE, PRECISIONS

    p.add_argument("--precision", choices=PRECISIONS, default="fp32", help="backbone precision (auto: bf16 where "
                   "native and validated for the checkpoint)")
    p.add_argument("--refine-steps", type=int, default=0, help="rounds of the CVAE latent chain z ~ q(z|y), "
                   "y = f(z, x) after the prior draws (0: the paper's plain sampling)")
    p.add_argument("--refine-temperature", type=float, default=DEFAULT_REFINE_TEMPERATURE,
                   help="scale of q(z|y)'s spread in the chain (1: the chain itself; 0: its mean)")
    p.add_argument("--importance-factor", type=int, default=None, help="draw this many times the samples and keep "
                   "the requested number by resampling with the checkpoint's importance critic (1: off; default: "
                   "the checkpoint's own sampling setting)")


def add_measurement_args(p) -> None:
    """``--measurement``, ``--likelihood-samples``, ``--likelihood-temperature``: how particles are weighted."""
    from ..config import DEFAULT_LIKELIHOOD_TEMPERATURE

    p.add_argument("--measurement", choices=["kde", "cvae"], default="kde",
                   help="weight particles by a KDE of the frame's samples, or by the CVAE's own likelihood of "
                   "each particle's pose (importance sampling with its encoder q(z|y))")
    p.add_argument("--likelihood-samples", type=int, default=1, help="latents of q(z|y) per particle "
                   "(--measurement cvae)")
    p.add_argument("--likelihood-temperature", type=float, default=DEFAULT_LIKELIHOOD_TEMPERATURE,
                   help="T of the decoder likelihood exp(-d_pose / T) (--measurement cvae; 1: the training loss)")


def measurement_kwargs(args) -> dict:
    return {"measurement": args.measurement, "likelihood_samples": args.likelihood_samples,
            "likelihood_temperature": args.likelihood_temperature}


def filter_config(args):
    """The FilterConfig of ``localize`` / ``kidnap``: defaults, then ``--filter-config``, then ``--particles``."""
    from dataclasses import replace

    from filter import FilterConfig

    from ..config import load_filter_yaml

    cfg = load_filter_yaml(args.filter_config) if args.filter_config is not None else FilterConfig()
    return replace(cfg, n_particles=args.particles)
