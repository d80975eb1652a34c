"""Read LEVIR-GM datasets (format: data_specs/levirgm_pair.md) with numpy; torch wrapper for training."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from geoloc.errors import InputError, RasterReadError
from geoloc.run.safepath import resolve_inside


@dataclasses.dataclass(frozen=True)
class LevirPair:
    """``ref``/``sen`` (H, W) or (H, W, 3) uint8; ``warp`` (H, W, 2) float32 normalized (x, y) in S;
    ``matchability`` (H, W) uint8 {0, 1}; ``affine`` (2, 3) float32; ``meta`` the index record."""

    ref: np.ndarray
    sen: np.ndarray
    warp: np.ndarray
    matchability: np.ndarray
    affine: np.ndarray
    meta: dict

    @property
    def id(self) -> str:
        return self.meta["id"]

    def warp_pixels(self) -> np.ndarray:
        """The warp in sensed pixel-centre coordinates: x_px = W/2·(x + 1) − 0.5."""
        h, w = self.sen.shape[:2]
        return np.stack([w / 2 * (self.warp[..., 0] + 1) - 0.5, h / 2 * (self.warp[..., 1] + 1) - 0.5], -1)


class LevirGMDataset:
    """The pairs of one split: ``LevirGMDataset(root, "test")[i] -> LevirPair`` (torch-free)."""

    def __init__(self, root, split: str = "train"):
        self.root = Path(root)
        self.folder = self.root / split
        self.split = split
        index = self.folder / "pairs.jsonl"
        if not index.is_file():
            raise RasterReadError(
                f"no LEVIR-GM split {split!r} here (missing pairs.jsonl)",
                path=self.folder,
                hint="create one with: geoloc levirgm make --out DIR",
            )
        self.records = []
        for n, line in enumerate(index.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                self.records.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise InputError(f"line {n} of pairs.jsonl is not JSON: {exc.msg}", path=index) from exc

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> LevirPair:
        import cv2

        rec = self.records[i]

        def img(name):
            p = resolve_inside(self.folder, name)
            arr = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if arr is None:
                raise RasterReadError("unreadable pair image", path=p)
            return arr if arr.ndim == 2 else cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)

        tp = resolve_inside(self.folder, rec["targets"])
        try:
            with np.load(tp) as d:
                warp, m, a = d["warp"], d["matchability"], d["affine"]
        except (OSError, ValueError, KeyError) as exc:
            raise RasterReadError(f"unreadable targets ({exc})", path=tp) from exc
        return LevirPair(
            img(rec["ref"]), img(rec["sen"]), warp.astype(np.float32), m.astype(np.uint8), a.astype(np.float32), rec
        )

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


def _to_chw(img: np.ndarray):
    import torch

    x = torch.from_numpy(np.ascontiguousarray(img)).float() / 255.0
    return x[None].repeat(3, 1, 1) if x.ndim == 2 else x.permute(2, 0, 1).contiguous()


def torch_dataset(root, split: str = "train"):
    """A ``torch.utils.data.Dataset`` of dicts: ``ref``/``sensed`` (3, H, W) float32 in [0, 1] (gray
    repeated), ``warp`` (H, W, 2), ``matchability`` (H, W) float32, ``affine`` (2, 3), ``index`` (int)."""
    import torch
    from torch.utils.data import Dataset

    base = LevirGMDataset(root, split)

    class _TorchLevirGM(Dataset):
        def __len__(self):
            return len(base)

        def __getitem__(self, i):
            p = base[i]
            return {
                "ref": _to_chw(p.ref),
                "sensed": _to_chw(p.sen),
                "warp": torch.from_numpy(p.warp),
                "matchability": torch.from_numpy(p.matchability.astype(np.float32)),
                "affine": torch.from_numpy(p.affine),
                "index": i,
            }

    ds = _TorchLevirGM()
    ds.records = base.records
    return ds
