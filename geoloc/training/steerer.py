"""Fit a backbone's quarter-turn steerer (geoloc.models.loretta.steerer) on the images of a LEVIR-GM train split.

Both images of each pair count, at the two resolutions the search runs the backbone at: pairs alternate between
the model grid (512², resized as the aligner resizes) and half of it (the search's scale ½, resampled from the
model grid as the search does). The last ``held_out`` pairs are left out of the fit
and scored instead (:func:`~geoloc.models.loretta.steerer.steering_cosines`).
"""

from __future__ import annotations

import json
import os

from geoloc.errors import InputError
from geoloc.levirgm.dataset import LevirGMDataset

SIDES = (512, 256)  # the model grid and the search's scale ½


def _images(ds: LevirGMDataset, indices):
    from geoloc.aligners.loretta import _to_tensor
    from geoloc.models.loretta.model import _rescale

    for i in indices:
        pair = ds[i]
        for img in (pair.ref, pair.sen):
            yield _rescale(_to_tensor(img, (SIDES[0], SIDES[0])), SIDES[i % len(SIDES)] / SIDES[0])


def _data_meta(ds: LevirGMDataset) -> dict:
    """What the fit's data was: the dataset's seed, train pairs and whether sensed images have the photo gap."""
    index = ds.root / "dataset.json"
    summary = json.loads(index.read_text()) if index.is_file() else {}
    return {"seed": summary.get("seed"), "train_pairs": len(ds), "photo_gap": summary.get("appearance") is not None}


def fit_split_steerer(data: str | os.PathLike, backbone: str = "xfeat", pairs: int = 150, held_out: int = 20):
    """(steerer, report) for ``backbone`` fitted on the first ``pairs`` train pairs of ``data``, scored on the
    ``held_out`` pairs after them. ``report``: what the steerer's file keeps as its meta."""
    import torch

    from geoloc.models.loretta.backbones import build_backbone
    from geoloc.models.loretta.config import DENSE_PRETRAINED, LorettaConfig
    from geoloc.models.loretta.steerer import RIDGE, fit_steerer, steering_cosines

    if backbone not in DENSE_PRETRAINED:
        raise InputError(
            f"steerers are fitted for frozen CNN backbones, not {backbone!r}",
            hint=f"one of: {', '.join(DENSE_PRETRAINED)}",
        )
    ds = LevirGMDataset(data, "train")
    if len(ds) < pairs + held_out:
        raise InputError(
            f"the train split has {len(ds)} pairs; {pairs} to fit and {held_out} to score need more",
            path=ds.folder,
            hint="lower --pairs / --held-out or make more pairs",
        )
    net = build_backbone(LorettaConfig(backbone=backbone)).eval()
    with torch.inference_mode():
        steerer = fit_steerer(net, _images(ds, range(pairs)))
        cosines = steering_cosines(net, steerer, _images(ds, range(pairs, pairs + held_out)))
    report = {
        "backbone": backbone,
        "pairs": pairs,
        "held_out": held_out,
        "sides": list(SIDES),
        "ridge": RIDGE,
        "held_out_cosine": {str(k): v for k, v in cosines.items()},
        "data": _data_meta(ds),
    }
    return steerer, report


def save_steerer(steerer, path: str | os.PathLike, meta: dict) -> None:
    """Write a QuarterTurnSteerer's matrices and ``meta`` (plain JSON-like values: how it was fitted) atomically; read
    back by :func:`geoloc.models.loretta.steerer.load_steerer`."""
    from geoloc.models.loretta.checkpoint import atomic_torch_save

    atomic_torch_save({"matrices": steerer.matrices.clone(), "meta": meta}, path)
