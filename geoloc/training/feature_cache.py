"""Frozen-backbone feature cache: the backbone's descriptors of every training pair, computed once.

A pretrained backbone is frozen in both stages, so its output depends on nothing that training changes. The cache
holds, per pair, exactly what :meth:`LorettaModel.forward` would compute: the backbone on the reference image and
on the sensed image after :func:`~geoloc.models.loretta.quarter_turns.cancel_turns` (for models trained with
quarter turns; the turn is a pure function of the pair's affine target), on whole pairs. One float32 ``.npy``
file per pair, under a folder named by a hash of the backbone configuration and a file name carrying a hash of
the pair's index record, so another backbone or a regenerated pair never reads a stale entry.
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
from geoloc.run.atomicio import atomic_path


def backbone_key(model) -> str:
    """Hash of what a pair's cached features depend on besides the pair: backbone config (and weights file)."""
    cfg = model.config
    weights = cfg.backbone_weights
    stat = os.stat(weights) if weights and os.path.isfile(weights) else None
    return hashlib.sha1(
        json.dumps(
            {
                "backbone": cfg.backbone,
                "normalization": cfg.normalization,
                "weights": [weights, stat.st_size if stat else None],
                "turns": cfg.quarter_turns,
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()[:16]


def _prepare(model, sample: dict) -> dict:
    return cancel_turns(sample) if model.config.quarter_turns else sample


@torch.no_grad()
def pair_features(model, sample: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The backbone descriptors (C, h, w) of one sample's reference and (turned) sensed image."""
    s = _prepare(model, sample)
    return tuple(f[0] for f in model.descriptors(s["ref"][None], s["sensed"][None]))


class CachedFeatures:
    """``dataset`` with ``f_ref``/``f_sen`` (C, h, w) float32 added to every sample (read from the cache).

    ``CachedFeatures(model, dataset, folder)`` computes the pairs missing from the cache (``progress(done,
    total)`` after each pair), so a dataset that grew only costs its new pairs. ``dataset`` items are trainer
    samples (``torch_dataset``); its ``records`` (the pairs.jsonl index) name the files, one
    ``<folder>/<backbone key>/<pair id>_<record hash>.npy`` (2, C, h, w) per pair, written atomically.
    """

    def __init__(self, model, dataset, folder, progress: Callable[[int, int], None] | None = None):
        if not model.config.backbone_frozen:
            raise InputError("a feature cache needs a frozen backbone (this one is trained)")
        self.dataset = dataset
        self.folder = Path(folder) / backbone_key(model)
        records = getattr(dataset, "records", None) or [{"id": f"pair{i}", "index": i} for i in range(len(dataset))]
        self.paths = [self.folder / f"{r.get('id', i)}_{_record_hash(r)}.npy" for i, r in enumerate(records)]
        missing = [i for i, p in enumerate(self.paths) if not p.is_file()]
        if missing:
            self._build(model, missing, progress)

    def _build(self, model, missing: list[int], progress) -> None:
        was_training = model.training
        model.eval()
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            for done, i in enumerate(missing, 1):
                if self.paths[i].is_file():  # another process building the same cache got here first
                    continue
                f_r, f_s = pair_features(model, self.dataset[i])
                with atomic_path(self.paths[i], ".npy") as tmp:
                    np.save(tmp, torch.stack([f_r, f_s]).numpy())
                if progress:
                    progress(done, len(missing))
        finally:
            model.train(was_training)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict:
        f = torch.from_numpy(np.load(self.paths[i]))
        return dict(self.dataset[i], f_ref=f[0], f_sen=f[1])


def _record_hash(record: dict) -> str:
    return hashlib.sha1(json.dumps(record, sort_keys=True).encode()).hexdigest()[:10]
