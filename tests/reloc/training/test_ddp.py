"""Distributed data parallel on CPU: two gloo processes train and end with identical parameters.

The model has an importance critic and the run ends with a critic stage (train.critic_iters): that stage
bypasses the DDP wrapper and averages the critic's gradients itself, each rank on its own pool of views, so
identical critics at the end show that the averaging happened."""

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from reloc.config import AugmentConfig, ModelConfig, TrainConfig
from reloc.training.train import train
from tests.reloc.models.test_model import TINY

COLORS = "synthetic:colors?repeats=2&image_size=16"


def _worker(rank: int, world: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        cfg = TrainConfig(iters=4, batch_size=4, latent_samples=4, val_every=0, ckpt_every=2, log_every=1,
                          augment=AugmentConfig(random_crop=False), critic_negatives=3, critic_iters=2,
                          critic_pool=8)
        model_cfg = ModelConfig(**{**TINY.__dict__, "critic_depth": 2})
        result = train([COLORS], f"{out_dir}/ddp.pt", model_cfg, cfg, device="cpu")
        torch.save({k: v.clone() for k, v in result.model.state_dict().items()}, f"{out_dir}/rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_two_processes_end_identical(tmp_path):
    mp.spawn(_worker, args=(2, str(tmp_path / "init"), str(tmp_path)), nprocs=2, join=True)
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    start = TINY  # training moved the weights away from their (shared, seeded) initialisation
    from reloc.models import build_model
    from reloc.models.base import PoseNormalization

    torch.manual_seed(0)
    init = build_model("cvae", start, PoseNormalization((0.0, 0.0, 0.0), 1.0)).state_dict()
    assert not torch.equal(a["decoder.0.0.weight"], init["decoder.0.0.weight"])
    ckpt = torch.load(tmp_path / "ddp.pt", weights_only=True)  # written once, by rank 0
    assert ckpt["iteration"] == 6 and set(ckpt["rng"]) == {"rank0", "rank1"}
    # each rank drew its own poses: their pose generators are in different states
    assert ckpt["rng"]["rank0"]["data"]["state"] != ckpt["rng"]["rank1"]["data"]["state"]
