"""Training throughput, `act` latency and peak memory of a policy (default 3D Diffuser Actor; synthetic inputs).

For each camera count (default: 4 and 1) at the preset's image size (128 x 128 for ``cpu``)
this prints training samples/s (forward + backward + AdamW step on a batch of the preset's
``batch_size``), ms per keypose from ``act()`` with full DDPM (all ``diffusion_steps``,
100) and with DDIM-10, and the peak resident memory. Every configuration runs in its own
subprocess, so each peak RSS (``resource.getrusage(...).ru_maxrss``) is that
configuration's alone: ``rss_base_mb`` after the imports and the (real, offline) MiniLM text
encoder are loaded, ``peak_rss_act_mb`` after the `act` timings (the model, eval, no grad),
``peak_rss_train_mb`` after the training steps (model + activations + gradients + AdamW
state). The `act` timings run first, on the freshly initialised model: the cost does not
depend on the weights.

Times are medians over a few repetitions after a warm-up. On the CPU the default is ONE torch
thread: on a 2-core machine busy with other work, torch's default (2 threads) was measured
25x slower for training (0.7 vs 17.4 samples/s, 4 cameras) because its threads wait on each
other; ``--threads 0`` keeps torch's default, ``--threads N`` sets N. The printed load
average says how busy the machine was.

``--set KEY=VALUE`` (repeatable, JSON values) overrides config keys, e.g. to time the
previous ``cpu`` preset against the current one in the same run. ``train samples/s`` counts
encoded scenes; with ``noise_samples`` = k each scene also trains k noise draws
(``noise samples/s``).

Usage:
    python benchmarks/model_speed.py [--policy 3dda|act3d|2dda|dp3] [--preset cpu] [--cameras 4,1]
        [--image-size N] [--iters 5] [--act-iters 3] [--batch-size N] [--device cpu] [--threads N] [--set KEY=VALUE ...]

The localisation-fix comparison quoted in the project notes:
    python benchmarks/model_speed.py --cameras 2 --set backbone='"resnet"' --set backbone_width=16 \
        --set fps_space='"features"' --set num_cross_layers=1 --set num_traj_lang_layers=0 \
        --set position_values=false --set target_loss_weight=0 --set noise_samples=1 --set workspace_mask=false
    python benchmarks/model_speed.py --cameras 2
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Annotated, NoReturn

import numpy as np
import tyro

CAMERA_NAMES = ("front", "left_shoulder", "right_shoulder", "wrist", "overhead", "back")
WORKSPACE_MIN, WORKSPACE_MAX = [-0.5, -0.6, 0.0], [0.5, 0.6, 0.8]
INSTRUCTION = "open the top drawer"


def _rss_mb() -> float:
    """Current resident set size (MiB), from /proc (Linux); NaN elsewhere."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        return float("nan")


def _peak_rss_mb() -> float:
    """Peak resident set size of this process so far (MiB); ru_maxrss is KiB on Linux, bytes on macOS."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def synthetic_batch(config, batch_size: int, seed: int = 0) -> dict:
    """A seeded random training batch in `config`'s layout: scenes in the workspace box, unit quaternions."""
    import torch

    gen = torch.Generator().manual_seed(seed)
    b, v, s, t, h = batch_size, len(config.cameras), config.image_size, config.traj_len, config.nhist
    lo, hi = torch.tensor(WORKSPACE_MIN), torch.tensor(WORKSPACE_MAX)
    xyz = lo.view(1, 1, 3, 1, 1) + torch.rand(b, v, 3, s, s, generator=gen) * (hi - lo).view(1, 1, 3, 1, 1)

    def poses(n: int) -> torch.Tensor:
        q = torch.randn(b, n, 4, generator=gen)
        return torch.cat([lo + torch.rand(b, n, 3, generator=gen) * (hi - lo), q / q.norm(dim=-1, keepdim=True),
                          torch.ones(b, n, 1)], -1)

    action = poses(t)
    return {"rgb": torch.rand(b, v, 3, s, s, generator=gen), "xyz": xyz, "proprio": poses(h), "action": action,
            "referent_position": action[:, -1, :3].clone(), "instruction": [INSTRUCTION] * b}


def observation(batch: dict, cameras):
    """The first scene of `batch` as the `PosedObservation` that `act` takes."""
    from maniskill_dda.observation import CameraView, PosedObservation

    views = {c: CameraView(rgb=(batch["rgb"][0, i].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                           xyz=batch["xyz"][0, i].permute(1, 2, 0).numpy(), intrinsic=np.eye(3), cam2world=np.eye(4))
             for i, c in enumerate(cameras)}
    return PosedObservation(views, batch["proprio"][0].numpy(), batch["instruction"][0])


def run_one(args: SimpleNamespace, num_cameras: int) -> dict:
    """Benchmark one configuration in this process (`args`: `main`'s settings); returns the result row."""
    import torch

    from maniskill_dda.data.stats import DatasetStats
    from maniskill_dda.nn.text import TextEncoder
    from maniskill_dda.policies.base import get_policy_entry, make_configs
    from maniskill_dda.train import autocast, forward_precision

    threads = args.threads if args.threads is not None else (1 if args.device == "cpu" else 0)
    if threads > 0:
        torch.set_num_threads(threads)
    dev = torch.device(args.device)

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize()

    overrides = {"cameras": list(CAMERA_NAMES[:num_cameras])}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key.strip()] = json.loads(value)
    if args.image_size:
        overrides["image_size"] = args.image_size
    config, train_config = make_configs(args.policy, args.preset, **overrides)
    bs = args.batch_size or train_config.batch_size
    stats = DatasetStats(workspace_min=WORKSPACE_MIN, workspace_max=WORKSPACE_MAX)
    text = TextEncoder(max_length=config.text_max_length)
    text.encode_batch([INSTRUCTION])  # load MiniLM and cache the instruction before the baseline
    batch = synthetic_batch(config, bs)
    obs = observation(batch, config.cameras)
    result: dict = {"policy": args.policy, "preset": args.preset, "cameras": num_cameras,
                    "image_size": config.image_size,
                    "device": str(dev), "threads": torch.get_num_threads(), "batch_size": bs,
                    "rss_base_mb": round(_rss_mb(), 1)}

    torch.manual_seed(0)
    model = get_policy_entry(args.policy).policy_cls(config, stats, text_encoder=text).to(dev)
    result["parameters"] = sum(p.numel() for p in model.parameters())

    model.eval()
    samplers = [(label, sampler, steps) for label, sampler, steps in (("ddpm", "ddpm", None), ("ddim10", "ddim", 10))
                if sampler in model.samplers] or [("act", None, None)]  # no sampler: one plain timing
    for label, sampler, steps in samplers:
        if sampler is not None:
            model.set_sampler(sampler, steps)
        model.act(obs)  # warm-up
        ts = []
        for _ in range(args.act_iters):
            sync()
            t0 = time.perf_counter()
            model.act(obs)
            sync()
            ts.append(time.perf_counter() - t0)
        result[f"act_ms_{label}"] = round(1000 * float(np.median(ts)), 1)
        result[f"act_calls_{label}"] = getattr(model, "last_num_denoiser_calls", None)  # 3DDA counts its calls
    result["peak_rss_act_mb"] = round(_peak_rss_mb(), 1)

    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    precision = forward_precision(train_config.autocast, dev)
    result["forward_precision"] = precision
    if train_config.cache_image_features:  # what the training loop does: the features once, outside the steps
        feats = model.image_features(batch["rgb"])
        if feats is None:
            raise SystemExit(f"{args.policy} has no frozen image features to cache; drop cache_image_features")
        batch = {**batch, "image_features": feats}
    result["cache_image_features"] = bool(train_config.cache_image_features)
    compute_loss = torch.compile(model.compute_loss) if args.compile else model.compute_loss
    times = []
    for i in range(1 + args.iters):  # one warm-up step (also allocates the AdamW state; compiles with --compile)
        sync()
        t0 = time.perf_counter()
        with autocast(precision, dev):
            loss, _ = compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sync()
        if i >= 1:
            times.append(time.perf_counter() - t0)
    step_s = float(np.median(times))
    result.update(train_step_s=round(step_s, 3), train_samples_per_s=round(bs / step_s, 2),
                  noise_samples_per_s=round(bs * getattr(config, "noise_samples", 1) / step_s, 2),
                  peak_rss_train_mb=round(_peak_rss_mb(), 1))
    if dev.type == "cuda":
        result["cuda_peak_allocated_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return result


def worker_flags(settings: SimpleNamespace) -> list[str]:
    """`settings` (`main`'s parameters but --cameras) as this script's flags, for a configuration's process."""
    flags = []
    for key, value in vars(settings).items():
        for item in value if isinstance(value, tuple) else (value,):
            if item is True:  # a switch
                flags.append(f"--{key.replace('_', '-')}")
            elif item is not None:  # None: the flag's default
                flags += [f"--{key.replace('_', '-')}", str(item)]
    return flags


def _usage_error(message: str) -> NoReturn:
    print(f"{Path(__file__).name}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(
    policy: str = "3dda",
    preset: str = "cpu",
    cameras: str = "4,1",
    image_size: int | None = None,
    iters: int = 5,
    act_iters: int = 3,
    batch_size: int | None = None,
    device: str = "cpu",
    threads: int | None = None,
    set: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = (),  # noqa: A002  (the flag is --set)
    compile: bool = False,  # noqa: A002  (the flag is --compile)
    worker: int | None = None,
) -> None:
    """Time each camera count of --cameras in its own process and print one JSON row each, then the table.

    Args:
        policy: any registered trainable policy (3dda, act3d, 2dda, dp3).
        preset: the policy's preset.
        cameras: comma-separated camera counts, one subprocess each.
        image_size: square image side in pixels; none given: the preset's (128 for cpu).
        iters: timed training steps (after 1 warm-up step).
        act_iters: timed act() calls per sampler (after 1 warm-up).
        batch_size: training batch size; none given: the preset's.
        device: the torch device, e.g. cpu or cuda.
        threads: torch threads; none given: 1 on the CPU, torch's default elsewhere; 0: torch's default.
        set: KEY=VALUE config override, JSON value (repeat the flag for several); training keys apply
            as in `mdda train` (``autocast``, ``cache_image_features``).
        compile: time the training step with ``torch.compile`` of the policy's ``compute_loss`` (the
            warm-up step compiles; its time is left out).
        worker: internal: time this camera count in this process and print its JSON row.
    """
    settings = SimpleNamespace(policy=policy, preset=preset, image_size=image_size, iters=iters, act_iters=act_iters,
                               batch_size=batch_size, device=device, threads=threads, set=tuple(set),
                               compile=compile or None)
    if worker is not None:
        print(json.dumps(run_one(settings, worker)), flush=True)
        return

    try:
        counts = [int(c) for c in cameras.split(",") if c.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1 or max(counts) > len(CAMERA_NAMES):
        _usage_error(f"--cameras must be counts in 1..{len(CAMERA_NAMES)}, got {cameras!r}")
    forwarded = worker_flags(settings)
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"# {policy} preset={preset}, one subprocess per configuration; load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs", flush=True)
    rows = []
    for n in counts:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, os.path.abspath(__file__), *forwarded, "--worker", str(n)],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr)
            raise SystemExit(f"configuration with {n} camera(s) failed (exit {proc.returncode})")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)

    print()
    head = (f"{'cameras':>7} {'size':>4} {'params':>8} {'train samples/s':>15} {'noise samples/s':>15} "
            f"{'act ms DDPM':>11} "
            f"{'act ms DDIM-10':>14} {'RSS base MB':>11} {'peak act MB':>11} {'peak train MB':>13}")
    print(head)
    for r in rows:
        print(f"{r['cameras']:>7} {r['image_size']:>4} {r['parameters']:>8} {r['train_samples_per_s']:>15.2f} "
              f"{r['noise_samples_per_s']:>15.2f} "
              f"{r.get('act_ms_ddpm', float('nan')):>11.1f} {r.get('act_ms_ddim10', r.get('act_ms_act')):>14.1f} "
              f"{r['rss_base_mb']:>11.1f} "
              f"{r['peak_rss_act_mb']:>11.1f} {r['peak_rss_train_mb']:>13.1f}")
    print(f"(training forward in {rows[0]['forward_precision']}; cached image features: "
          f"{rows[0]['cache_image_features']}; torch.compile: {bool(compile)}; "
          f"DDPM = {rows[0].get('act_calls_ddpm')} denoiser calls, DDIM-10 = {rows[0].get('act_calls_ddim10')}; "
          "a policy without a sampler has its one act() timing in the DDIM-10 column; "
          f"batch {rows[0]['batch_size']}; {rows[0]['threads']} torch thread(s); device {rows[0]['device']})")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
