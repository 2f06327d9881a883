"""Training throughput and `act` latency of 3D Diffuser Actor on this machine (synthetic inputs).

Prints training samples/s (forward + backward + AdamW step on a batch of the preset's
`batch_size`) and ms per `act()` with DDIM-10 and with full DDPM (all diffusion steps).
Usage:
    python benchmarks/model_speed.py [--preset cpu] [--iters 5] [--batch-size N] [--device cpu] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.observation import CameraView, PosedObservation
from maniskill_dda.policies.base import make_config
from maniskill_dda.policies.diffuser_actor import DiffuserActor

STATS = DatasetStats(workspace_min=[-0.5, -0.6, 0.0], workspace_max=[0.5, 0.6, 0.8])


def synthetic_batch(config, batch_size: int, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    b, v, s, t, h = batch_size, len(config.cameras), config.image_size, config.traj_len, config.nhist
    lo, hi = torch.tensor(STATS.workspace_min), torch.tensor(STATS.workspace_max)
    xyz = lo.view(1, 1, 3, 1, 1) + torch.rand(b, v, 3, s, s, generator=gen) * (hi - lo).view(1, 1, 3, 1, 1)

    def poses(n: int) -> torch.Tensor:
        q = torch.randn(b, n, 4, generator=gen)
        return torch.cat([lo + torch.rand(b, n, 3, generator=gen) * (hi - lo), q / q.norm(dim=-1, keepdim=True),
                          torch.ones(b, n, 1)], -1)

    return {"rgb": torch.rand(b, v, 3, s, s, generator=gen), "xyz": xyz, "proprio": poses(h), "action": poses(t),
            "instruction": ["open the top drawer"] * b}


def observation(batch: dict, cameras) -> PosedObservation:
    views = {c: CameraView(rgb=(batch["rgb"][0, i].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                           xyz=batch["xyz"][0, i].permute(1, 2, 0).numpy(), intrinsic=np.eye(3), cam2world=np.eye(4))
             for i, c in enumerate(cameras)}
    return PosedObservation(views, batch["proprio"][0].numpy(), batch["instruction"][0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--iters", type=int, default=5, help="timed training steps (after 2 warm-up steps)")
    ap.add_argument("--act-iters", type=int, default=3)
    ap.add_argument("--batch-size", type=int, help="default: the preset's batch_size")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, help="torch.set_num_threads")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    config = make_config("3dda", args.preset)
    bs = args.batch_size or config.batch_size
    torch.manual_seed(0)
    model = DiffuserActor(config, STATS).to(dev).train()
    params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    batch = synthetic_batch(config, bs)
    times = []
    for i in range(2 + args.iters):
        sync()
        t0 = time.perf_counter()
        loss, _ = model.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sync()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    step_s = float(np.median(times))
    result = {"preset": args.preset, "device": str(dev), "threads": torch.get_num_threads(), "parameters": params,
              "batch_size": bs, "train_step_s": round(step_s, 4), "train_samples_per_s": round(bs / step_s, 2)}

    obs = observation(batch, config.cameras)
    for label, overrides in (("ddim10", dict(sampler="ddim", ddim_steps=10)), ("ddpm_all", dict(sampler="ddpm"))):
        acting = DiffuserActor(make_config("3dda", args.preset, **overrides), STATS).to(dev).eval()
        acting.load_state_dict(model.state_dict())
        acting.act(obs)  # warm-up
        ts = []
        for _ in range(args.act_iters):
            sync()
            t0 = time.perf_counter()
            acting.act(obs)
            sync()
            ts.append(time.perf_counter() - t0)
        result[f"act_ms_{label}"] = round(1000 * float(np.median(ts)), 1)
        result[f"act_calls_{label}"] = acting.last_num_denoiser_calls
    print(json.dumps(result))


if __name__ == "__main__":
    main()
