"""Fit an importance critic to a trained CVAE checkpoint, everything else frozen (a quick experiment tool).

    .venv/bin/python benchmarks/fit_critic.py --checkpoint runs/ceiling.pt --out runs/ceiling_critic.pt \
        [--iters 8000] [--pool 20000] [--depth 3] [--lr 1e-3] [--negatives 64] [--jitter-t 0.04] \
        [--jitter-deg 6] [--fresh] [--threads 2]

`reloc train` with ``train.critic_iters`` > 0 runs this same stage at the end of training (reloc.training.train: the
``CriticPool`` of views with their features computed once, ``critic_step``); this script runs it on a finished
checkpoint, to try a critic without retraining the CVAE. The checkpoint's own critic is fine-tuned when it
has the same layers (``--fresh`` starts anew). Prints the wall-clock time it took.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch
from tqdm import tqdm

from reloc.config import updated
from reloc.errors import RelocError
from reloc.models import build_model
from reloc.models.checkpoint import load_checkpoint, save_checkpoint
from reloc.training.train import CriticPool, DistContext, critic_step, derived_seed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--iters", type=int, default=8000)
    ap.add_argument("--pool", type=int, default=20000, help="views in the critic's pool (train.critic_pool)")
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--fresh", action="store_true", help="do not start from the checkpoint's own critic")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--negatives", type=int, default=64)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--jitter-t", type=float, default=0.04)
    ap.add_argument("--jitter-deg", type=float, default=6.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    if Path(args.out).exists():
        raise SystemExit(f"{args.out}: already exists; choose another --out")
    if args.pool < 1:
        raise SystemExit(f"--pool: expected a positive number of views, got {args.pool}")
    try:
        base = load_checkpoint(args.checkpoint)
    except RelocError as exc:
        raise SystemExit(str(exc)) from None
    if base.method != "cvae":
        raise SystemExit(f"{args.checkpoint} [method]: the critic needs a cvae checkpoint, got {base.method!r}")
    cfg = updated(base.config, critic_depth=args.depth)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derived_seed(args.seed, 0, "critic"))
        model = build_model(base.method, cfg, base.normalization)
    own = model.state_dict()
    state = {k: v for k, v in base.state_dict().items()
             if not k.startswith("critic") or (not args.fresh and k in own and own[k].shape == v.shape)}
    missing, unexpected = model.load_state_dict(state, strict=False)
    assert not unexpected and all(k.startswith("critic") for k in missing), (missing, unexpected)
    model.inference_precision, model.data_specs = base.inference_precision, base.data_specs
    train_cfg = updated(base.train_config, seed=args.seed, batch_size=args.batch_size,
                                    critic_negatives=args.negatives, critic_jitter_t=args.jitter_t,
                                    critic_jitter_deg=args.jitter_deg, critic_iters=args.iters,
                                    critic_pool=args.pool, critic_lr=args.lr)
    optimizer = torch.optim.AdamW([p for name, p in model.named_parameters() if name.startswith("critic")],
                                  lr=args.lr, weight_decay=train_cfg.weight_decay)
    device, ctx = torch.device("cpu"), DistContext()
    pool = CriticPool(model, base.data_specs, cfg, train_cfg, device, ctx)
    generator = torch.Generator().manual_seed(derived_seed(args.seed, 0, "critic"))
    bar = tqdm(range(args.iters), desc="critic", unit="it", dynamic_ncols=True)
    running = None
    for it in bar:
        row = critic_step(model, pool.batch(args.batch_size, generator), optimizer, train_cfg, it, generator,
                          device, ctx)
        running = row["critic"] if running is None else 0.98 * running + 0.02 * row["critic"]
        if it % 20 == 0:
            bar.set_postfix(critic=f"{running:.3f}", refresh=False)
    save_checkpoint(args.out, model, train_cfg, iteration=train_cfg.iters + args.iters, data=base.data_specs,
                    inference_precision=base.inference_precision)
    print(f"critic fitted in {time.perf_counter() - start:.0f} s; final InfoNCE {running:.3f} "
          f"(chance: log {args.negatives + 1} = {math.log(args.negatives + 1):.3f}); wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
