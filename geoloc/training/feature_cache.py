"""Frozen-backbone feature cache: the backbone's descriptors of every training pair, computed once.

A pretrained backbone is frozen in both stages, so its output depends on nothing that training changes. The cache
holds, per pair, exactly what :meth:`LorettaModel.forward` would compute: the backbone on the reference image and
on the sensed image after :func:`~geoloc.models.loretta.quarter_turns.cancel_turns` (for models trained with
quarter turns; the turn is a pure function of the pair's affine target), on whole pairs. One float32 ``.npy``
array (N, 2, C, h, w) is memory-mapped from ``<folder>/features_<key>.npy``; the key hashes the backbone
configuration and the dataset index, so another backbone or another dataset never reads a stale cache. Entries
are computed in a fixed order and the file is renamed into place only when complete.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from geoloc.errors import InputError
from geoloc.models.loretta.quarter_turns import cancel_turns


def cache_key(model, records) -> str:
    """Hash of what the cached features depend on: backbone config (and weights file) and the pair index."""
    cfg = model.config
    weights = cfg.backbone_weights
    stat = os.stat(weights) if weights and os.path.isfile(weights) else None
    h = hashlib.sha1(json.dumps({"backbone": cfg.backbone, "normalization": cfg.normalization,
                                 "weights": [weights, stat.st_size if stat else None],
                                 "turns": cfg.quarter_turns}, sort_keys=True).encode())
    for r in records:
        h.update(json.dumps(r, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _prepare(model, sample: dict) -> dict:
    return cancel_turns(sample) if model.config.quarter_turns else sample


@torch.no_grad()
def pair_features(model, sample: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The backbone descriptors (C, h, w) of one sample's reference and (turned) sensed image."""
    s = _prepare(model, sample)
    return tuple(f[0] for f in model.descriptors(s["ref"][None], s["sensed"][None]))


class CachedFeatures:
    """``train_set`` with ``f_ref``/``f_sen`` (C, h, w) float32 added to every sample (read from the cache).

    ``CachedFeatures(model, dataset, folder)`` builds the cache when it is missing (``progress(done, total)``
    after each pair) and then memory-maps it; ``dataset`` items are trainer samples (``torch_dataset``).
    """

    def __init__(self, model, dataset, folder, progress: Callable[[int, int], None] | None = None):
        if not model.config.backbone_frozen:
            raise InputError("a feature cache needs a frozen backbone (this one is trained)")
        self.dataset = dataset
        self.folder = Path(folder)
        records = getattr(dataset, "records", None)
        if records is None:
            records = [{"index": i} for i in range(len(dataset))]
        self.path = self.folder / f"features_{cache_key(model, records)}.npy"
        if not self.path.is_file():
            self._build(model, progress)
        self.features = np.load(self.path, mmap_mode="r")
        if len(self.features) != len(dataset):
            raise InputError(f"feature cache holds {len(self.features)} pairs, the dataset {len(dataset)}",
                             path=self.path, hint="delete the cache file to rebuild it")

    def _build(self, model, progress) -> None:
        was_training = model.training
        model.eval()
        n = len(self.dataset)
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(f".tmp{os.getpid()}.npy")
        out = None
        try:
            for i in range(n):
                f_r, f_s = pair_features(model, self.dataset[i])
                if out is None:
                    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(n, 2, *f_r.shape))
                out[i, 0], out[i, 1] = f_r.numpy(), f_s.numpy()
                if progress:
                    progress(i + 1, n)
            out.flush()
            del out
            os.replace(tmp, self.path)
        finally:
            model.train(was_training)
            if tmp.exists():
                tmp.unlink()

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict:
        s = self.dataset[i]
        return dict(s, f_ref=torch.from_numpy(np.array(self.features[i, 0])),
                    f_sen=torch.from_numpy(np.array(self.features[i, 1])))
