"""Training samples with their frozen image features computed once: :class:`CachedImageFeatures`.

A frozen trunk is a fixed function of the image, so when the images of a sample do not change
between draws (no augmentation, or augmentation in 3D that moves the scene and leaves the
images alone) its features can be computed once per sample instead of at every step. The
training loop wraps its training set in :class:`CachedImageFeatures` when
``cache_image_features`` is set; the policy's ``compute_loss`` finds the features as
``batch["image_features"]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from maniskill_dda.data.keypose_dataset import sample_column

ImageFeatureFn = Callable[[torch.Tensor], "tuple[torch.Tensor, ...] | None"]


class CachedImageFeatures(Dataset):
    """``dataset``'s samples, each with ``"image_features"``: ``compute(rgb)`` of its images, precomputed.

    ``compute`` maps a batch of images (B, V, 3, H, W) to a tuple of (B, ...) tensors (a policy's
    ``image_features``); it is called once per chunk of ``chunk`` samples, at construction,
    and the results are kept in memory as float32 on the CPU. ``keypose_index`` and ``task_names``
    are the inner dataset's, so batch-drawing weights read the same.
    """

    def __init__(self, dataset: Any, compute: ImageFeatureFn, chunk: int = 16, progress: bool = True) -> None:
        if len(dataset) == 0:
            raise ValueError("cannot cache the image features of an empty dataset")
        self.dataset = dataset
        self.keypose_index = sample_column(dataset, "keypose_index", -1)
        self.task_names = sample_column(dataset, "task_names", None)
        stages: list[list[torch.Tensor]] | None = None
        for start in tqdm(range(0, len(dataset), chunk), desc="cache image features", disable=not progress):
            rgb = torch.stack([dataset[i]["rgb"] for i in range(start, min(start + chunk, len(dataset)))])
            feats = compute(rgb)
            if feats is None:
                raise ValueError("this policy has no frozen image features to cache (a trained trunk, or none); "
                                 "set cache_image_features=false")
            if stages is None:
                stages = [[] for _ in feats]
            for store, f in zip(stages, feats, strict=True):
                store.append(f.detach().to("cpu", torch.float32))
        assert stages is not None
        self.features = tuple(torch.cat(s) for s in stages)

    def __len__(self) -> int:
        return len(self.dataset)

    @property
    def nbytes(self) -> int:
        """Memory held by the cached features (bytes)."""
        return sum(f.numel() * f.element_size() for f in self.features)

    def __getitem__(self, i: int) -> dict[str, Any]:
        sample = dict(self.dataset[i])
        sample["image_features"] = tuple(f[i] for f in self.features)
        return sample
