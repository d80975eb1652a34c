"""Write a LEVIR-GM dataset folder (format: data_specs/levirgm_pair.md).

Pseudo-matchability is computed once per source over the whole scene and cached
(``cache_dir``, default ``$GEOLOC_CACHE`` or ``~/.cache/geoloc/levirgm``), keyed by the source's
content hash and the matchability configuration.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from geoloc.errors import InputError
from geoloc.levirgm.appearance import AppearanceConfig
from geoloc.levirgm.augment import AugmentConfig, generate_pair, radiometric_change
from geoloc.levirgm.dataset import LevirPair
from geoloc.levirgm.matchability import MatchabilityConfig, PseudoMatchability, pseudo_matchability
from geoloc.levirgm.sources import SPLITS, AlignedSource, assign_splits, default_sources
from geoloc.run.atomicio import atomic_path, atomic_write_text, atomic_writer

FORMAT_VERSION = 1
MIN_BLOCK_VALID = 0.5  # a source's region block is drawn from only when this share of it is valid imagery


@dataclass(frozen=True)
class SplitPlan:
    """Which pairs a dataset holds: ``n_train``/``n_val``/``n_test`` per split, drawn with ``seed`` (also the seed
    of the region blocks' split assignment); the train split holds pairs ``train_start`` …
    ``train_start + n_train − 1`` (shards of one dataset made in parallel: same seed, disjoint ranges)."""

    n_train: int = 1000
    n_val: int = 100
    n_test: int = 100
    seed: int = 0
    train_start: int = 0

    def __post_init__(self):
        if min(self.n_train, self.n_val, self.n_test, self.train_start) < 0:
            raise InputError(f"pair counts and the train start must be ≥ 0, got {self}")

    def indices(self, split: str) -> range:
        """The pair indices of ``split``."""
        n = {"train": self.n_train, "val": self.n_val, "test": self.n_test}[split]
        first = self.train_start if split == "train" else 0
        return range(first, first + n)


def default_cache_dir() -> Path:
    env = os.environ.get("GEOLOC_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "geoloc"
    return base / "levirgm"


def source_matchability(
    source: AlignedSource, cfg: MatchabilityConfig = MatchabilityConfig(), cache_dir: Path | None = None
) -> PseudoMatchability:
    """M_init of a source (cached). Same-image sources are compared with a fixed radiometric variant
    of themselves, so flat and saturated areas still come out unverified."""
    key = hashlib.sha1(f"{source.fingerprint()}:{json.dumps(cfg.to_dict(), sort_keys=True)}".encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"minit_{source.name}_{key}.npz" if cache_dir is not None else None
    if path is not None and path.is_file():
        try:
            with np.load(path) as d:
                return PseudoMatchability.from_npz_dict(d)
        except (OSError, ValueError, KeyError):
            pass  # a torn cache file: recompute
    ref, sen = source.gray("ref"), source.gray("sen")
    if source.radiometric:
        sen, _ = radiometric_change(sen, np.random.default_rng(0))
    pm = pseudo_matchability(ref, sen, cfg)
    if path is not None:
        with atomic_path(path, ".npz") as tmp:
            np.savez_compressed(tmp, **pm.to_npz_dict())
    return pm


def split_candidates(sources: Sequence[AlignedSource], seed: int) -> dict[str, list[tuple[int, object]]]:
    """split → [(source index, Block)], blocks dealt per scene by :func:`assign_splits`."""
    scene_blocks: dict[str, int] = {}
    for s in sources:
        top = max(b.index for b in s.region_blocks()) + 1
        scene_blocks[s.scene] = max(scene_blocks.get(s.scene, 0), top)
    assignment = {scene: assign_splits(scene, n, seed) for scene, n in scene_blocks.items()}
    out: dict[str, list] = {k: [] for k in SPLITS}
    for i, s in enumerate(sources):
        for b in s.region_blocks():
            out[assignment[s.scene][b.index]].append((i, b))
    return out


def write_pair(folder: Path, pair_id: str, pair: LevirPair) -> dict:
    """Write ``<id>_ref.png``, ``<id>_sen.png``, ``<id>.npz``; return the index record."""
    import cv2

    def png(name, img):
        arr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        with atomic_path(folder / name, ".png") as tmp:
            if not cv2.imwrite(str(tmp), arr, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise OSError(f"cannot write {folder / name}")

    png(f"{pair_id}_ref.png", pair.ref)
    png(f"{pair_id}_sen.png", pair.sen)
    # Uncompressed: deflate saves only ~20 % on float warps and costs ~0.5 s per pair.
    with atomic_path(folder / f"{pair_id}.npz", ".npz") as tmp:
        np.savez(tmp, warp=pair.warp, matchability=pair.matchability, affine=pair.affine)
    return {
        "id": pair_id,
        "ref": f"{pair_id}_ref.png",
        "sen": f"{pair_id}_sen.png",
        "targets": f"{pair_id}.npz",
        "ref_channels": 1 if pair.ref.ndim == 2 else 3,
        "sen_channels": 1 if pair.sen.ndim == 2 else 3,
        **pair.meta,
    }


def make_dataset(
    out,
    plan: SplitPlan = SplitPlan(),
    sources: Sequence[AlignedSource] | None = None,
    augment: AugmentConfig = AugmentConfig(),
    appearance: AppearanceConfig | None = None,
    matchability: MatchabilityConfig = MatchabilityConfig(),
    cache_dir: Path | None = None,
    progress: Callable[..., None] | None = None,
    on_source: Callable[[str], None] | None = None,
) -> dict:
    """Generate the splits into ``out``/{train,val,test}; returns a summary dict (also ``out``/dataset.json).

    ``plan``: the pairs of each split. ``appearance``: the photo appearance gap on every sensed image (None:
    none). Pair ``i`` of split ``k`` draws from ``np.random.default_rng([plan.seed, k, i])``: the same seed
    gives the same dataset whatever the other split sizes.
    """
    out = Path(out)
    sources = list(default_sources() if sources is None else sources)
    if not sources:
        raise InputError("no aligned sources to build pairs from")
    cache_dir = default_cache_dir() if cache_dir is None else Path(cache_dir)
    t0, c0 = time.perf_counter(), time.process_time()
    pms = []
    for s in sources:
        if on_source:
            on_source(s.name)
        pms.append(source_matchability(s, matchability, cache_dir))
    t_pm, c_pm = time.perf_counter() - t0, time.process_time() - c0
    # A source without one verified cell cannot give a pair with M̄ = 1 anywhere.
    skipped = {s.name: "no verified pseudo-matchability cell" for s, pm in zip(sources, pms) if not pm.verified.any()}
    seed = plan.seed
    cands = split_candidates(sources, seed)
    summary = {
        "format_version": FORMAT_VERSION,
        "seed": seed,
        "splits": {},
        "failed": {},
        "sources": {
            s.name: {
                "scene": s.scene,
                "gsd_m": s.gsd_m,
                "shape": list(s.shape),
                "verified_ratio": pm.verified_ratio,
                "blocks": {str(b.index): sp for sp, lst in cands.items() for i, b in lst if sources[i] is s},
            }
            for s, pm in zip(sources, pms)
        },
        "skipped_sources": skipped,
        "augment": augment.to_dict(),
        "appearance": None if appearance is None else appearance.to_dict(),
        "matchability": matchability.to_dict(),
    }
    t1, c1 = time.perf_counter(), time.process_time()
    # Small splits first, and every index line appended as its pair is written: a long run stopped early leaves
    # complete val/test splits and a usable prefix of train.
    for split in sorted(SPLITS, key=lambda sp: sp == "train"):
        k = SPLITS.index(split)
        indices = plan.indices(split)
        folder = out / split
        folder.mkdir(parents=True, exist_ok=True)
        by_source: dict[int, list] = {}
        for i, b in cands[split]:
            # a block mostly outside a source's footprint would cost hundreds of rejected draws per pair
            if sources[i].name not in skipped and sources[i].valid[b.y0 : b.y1, b.x0 : b.x1].mean() >= MIN_BLOCK_VALID:
                by_source.setdefault(i, []).append(b)
        if indices and not by_source:
            raise InputError(
                f"no region block of any source is assigned to split {split!r}", hint="use more or larger sources"
            )
        keys = sorted(by_source)
        written, failed = 0, 0
        with atomic_writer(folder / "pairs.jsonl") as index:  # the split's index appears whole, or not at all
            for i in indices:
                rng = np.random.default_rng([seed, k, i])
                pair = None
                for _ in range(5):
                    si = keys[int(rng.integers(len(keys)))]
                    blocks = by_source[si]
                    block = blocks[int(rng.integers(len(blocks)))]
                    pair = generate_pair(sources[si], pms[si], block, rng, augment, appearance)
                    if pair is not None:
                        break
                if pair is None:
                    failed += 1
                else:
                    pair.meta.update(split=split, seed=[seed, k, i])
                    index.write((json.dumps(write_pair(folder, f"{split}_{i:05d}", pair)) + "\n").encode())
                    written += 1
                if progress:
                    progress(1, split)
        summary["splits"][split] = written
        summary["failed"][split] = failed
    summary["seconds"] = {"matchability": t_pm, "pairs": time.perf_counter() - t1}
    summary["cpu_seconds"] = {"matchability": c_pm, "pairs": time.process_time() - c1}
    atomic_write_text(out / "dataset.json", json.dumps(summary, indent=2))
    return summary
