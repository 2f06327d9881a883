"""Data-parallel training on the CPU: 2 gloo processes match one process on the whole batch."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from torch import nn

from maniskill_dda.distributed import average_gradients, shard_indices

WORLD = 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(5, 16), nn.Tanh(), nn.Linear(16, 3), nn.Linear(3, 3))


def _batch() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return torch.randn(8, 5, generator=g), torch.randn(8, 3, generator=g)


def _grad_worker(rank: int, port: int, out: str) -> None:
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=WORLD)
    try:
        net = _net()
        net[3].weight.requires_grad_(True)
        x, y = _batch()
        idx = shard_indices(np.arange(len(x)), rank, WORLD)
        loss = (net(x[idx]) - y[idx]).square().mean()
        if rank == 1:
            loss = loss + 0 * net[3].weight.sum()  # graph differences between ranks must not matter
        loss.backward()
        average_gradients(net, WORLD)
        torch.save({n: p.grad for n, p in net.named_parameters()}, f"{out}/grads{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_averaged_shard_gradients_equal_the_whole_batch_gradient(tmp_path):
    mp.spawn(_grad_worker, args=(_free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    net = _net()
    x, y = _batch()
    (net(x) - y).square().mean().backward()
    for rank in range(WORLD):
        grads = torch.load(tmp_path / f"grads{rank}.pt")
        for name, p in net.named_parameters():
            torch.testing.assert_close(grads[name], p.grad, rtol=1e-5, atol=1e-6)


def test_shards_cover_the_batch_and_an_uneven_split_is_a_clear_error():
    idx = np.array([5, 1, 9, 9, 2, 7])
    assert np.array_equal(np.concatenate([shard_indices(idx, r, 3) for r in range(3)]), idx)
    with pytest.raises(ValueError, match="does not split evenly over 4 processes"):
        shard_indices(idx, 0, 4)


def _train_worker(rank: int, port: int, out: str) -> None:
    os.environ.update(WORLD_SIZE=str(WORLD), RANK=str(rank), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    import test_train_loop as toy
    import torch.distributed as dist
    from safetensors.torch import save_file

    from maniskill_dda import train as train_mod

    def load(paths, split, config, augment, **augment_settings):
        return toy.SyntheticDataset(32 if split == "train" else 8, 0 if split == "train" else 1), toy.STATS, \
            toy.SyntheticDataset.collate

    train_mod.load_datasets = load
    result = train_mod.train("_toy", [Path(out) / "data"], Path(out) / "run", preset="cpu", steps=4, seed=0,
                             overrides={"cameras": ("front",), "image_size": 16}, progress=False)
    save_file({k: v.contiguous() for k, v in result.model.state_dict().items()}, f"{out}/rank{rank}.safetensors")
    dist.destroy_process_group()


def test_two_process_training_keeps_the_ranks_identical_and_rank0_writes_the_run(tmp_path):
    from safetensors.torch import load_file

    mp.spawn(_train_worker, args=(_free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    a, b = (load_file(tmp_path / f"rank{r}.safetensors") for r in range(WORLD))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    run = tmp_path / "run"
    assert (run / "last" / "model.safetensors").is_file()
    saved = load_file(run / "last" / "model.safetensors")
    assert saved.keys() == a.keys() and all(torch.equal(saved[k], a[k]) for k in saved)
    assert json.loads((run / "run.json").read_text())["processes"] == WORLD
