"""Fit an importance critic to a trained CVAE checkpoint, everything else frozen (a quick experiment tool).

    .venv/bin/python benchmarks/fit_critic.py --checkpoint runs/ceiling.pt --out runs/ceiling_critic.pt \
        [--iters 2000] [--depth 3] [--lr 1e-3] [--negatives 64] [--threads 2]

`reloc train` with ``model.critic_depth > 0`` trains the critic beside the CVAE (on detached features, so the
CVAE trains exactly as without it); this script fits one afterwards to a frozen model, to try the critic on a
checkpoint without retraining it. Same loss (``CVAEPosePosterior.critic_loss``), same training stream as the
checkpoint's, features from the frozen backbone in eval mode; prints the wall-clock time it took.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

import torch
from tqdm import tqdm

from reloc.checkpoint import load_checkpoint, save_checkpoint
from reloc.data import make_stream, to_float
from reloc.errors import RelocError
from reloc.model import build_model
from reloc.sampling import image_features
from reloc.train import derived_seed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--iters", type=int, default=2000)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--fresh", action="store_true", help="do not start from the checkpoint's own critic")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--negatives", type=int, default=64)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--jitter-t", type=float, default=0.0125)
    ap.add_argument("--jitter-deg", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    if Path(args.out).exists():
        raise SystemExit(f"{args.out}: already exists; choose another --out")
    try:
        base = load_checkpoint(args.checkpoint)
    except RelocError as exc:
        raise SystemExit(str(exc)) from None
    if base.method != "cvae":
        raise SystemExit(f"{args.checkpoint} [method]: the critic needs a cvae checkpoint, got {base.method!r}")
    cfg = dataclasses.replace(base.config, critic_depth=args.depth)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derived_seed(args.seed, 0, "critic"))
        model = build_model(base.method, cfg, base.normalization)
    # the checkpoint's own critic is fine-tuned when its layers fit this one (--fresh: start anew)
    own = model.state_dict()
    state = {k: v for k, v in base.state_dict().items()
             if not k.startswith("critic") or (not args.fresh and k in own and own[k].shape == v.shape)}
    missing, unexpected = model.load_state_dict(state, strict=False)
    assert not unexpected and all(k.startswith("critic") for k in missing), (missing, unexpected)
    model.inference_precision, model.data_specs = base.inference_precision, base.data_specs
    params = [p for name, p in model.named_parameters() if name.startswith("critic")]
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith("critic"))
    train_cfg = dataclasses.replace(base.train_config, critic_negatives=args.negatives,
                                    critic_jitter_t=args.jitter_t, critic_jitter_deg=args.jitter_deg)
    # cosine decay to 2 % over this fit, no warm-up (TrainConfig.lr_at)
    schedule = dataclasses.replace(train_cfg, lr=args.lr, iters=args.iters, lr_schedule="cosine", lr_min_ratio=0.02,
                                   lr_warmup_iters=0)
    stream, _ = make_stream(base.data_specs, base.config, args.batch_size, seed=derived_seed(args.seed + 1, 0, "data"),
                            ambiguous_fraction=train_cfg.ambiguous_fraction,
                            fragment_fraction=train_cfg.fragment_fraction)
    generator = torch.Generator().manual_seed(derived_seed(args.seed, 0, "latent"))
    optimizer = torch.optim.AdamW(params, lr=args.lr, weight_decay=train_cfg.weight_decay)
    model.eval()
    bar = tqdm(range(args.iters), desc="critic", unit="it", dynamic_ncols=True)
    running = None
    for it in bar:
        for group in optimizer.param_groups:
            group["lr"] = schedule.lr_at(it)
        batch = stream.next_batch()
        feats = image_features(model, to_float(batch.images, "cpu")).clone()
        loss = model.critic_loss(feats, batch.R_B33, model.normalize_t(batch.t_B3), args.negatives, generator,
                                 train_cfg.critic_jitter_t, train_cfg.critic_jitter_deg)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        running = float(loss) if running is None else 0.98 * running + 0.02 * float(loss)
        if it % 20 == 0:
            bar.set_postfix(critic=f"{running:.3f}", refresh=False)
    for p in model.parameters():
        p.requires_grad_(True)
    save_checkpoint(args.out, model, train_cfg, iteration=args.iters, data=base.data_specs,
                    inference_precision=base.inference_precision)
    print(f"critic fitted in {time.perf_counter() - start:.0f} s; final InfoNCE {running:.3f} "
          f"(chance: log {args.negatives + 1} = {math.log(args.negatives + 1):.3f}); wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
