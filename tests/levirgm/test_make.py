"""Dataset folders: a shard made with --train-start holds exactly the full run's pairs at those indices."""

import json
from pathlib import Path

import numpy as np
import pytest

from geoloc.errors import InputError
from geoloc.levirgm.appearance import AppearanceConfig
from geoloc.levirgm.augment import AugmentConfig
from geoloc.levirgm.dataset import LevirGMDataset
from geoloc.levirgm.make import SplitPlan, make_dataset
from geoloc.levirgm.sources import AlignedSource
from tests.levirgm.conftest import textured


def test_a_train_shard_reproduces_the_full_run_and_the_index_is_written_as_it_goes(tmp_path):
    a = textured(1000, 1000, seed=11, sigma=2.5)
    b = (255 * (a / 255.0) ** 2.2).astype(np.uint8)
    srcs = [AlignedSource("t_gamma", "t", a, b, np.ones(a.shape, bool), 10.0, (2, 2))]
    kw = dict(sources=srcs, cache_dir=tmp_path / "c", augment=AugmentConfig(p_tilt=0.5), appearance=AppearanceConfig())
    full = make_dataset(tmp_path / "full", SplitPlan(3, 1, 1, seed=4), **kw)
    shard = make_dataset(tmp_path / "shard", SplitPlan(1, 0, 0, seed=4, train_start=2), **kw)
    assert full["splits"]["train"] == 3 and shard["splits"] == {"train": 1, "val": 0, "test": 0}
    f, s = LevirGMDataset(tmp_path / "full", "train"), LevirGMDataset(tmp_path / "shard", "train")
    assert [r["id"] for r in f.records] == ["train_00000", "train_00001", "train_00002"]
    assert s.records[0]["id"] == "train_00002" and s.records[0]["seed"] == f.records[2]["seed"]
    p, q = f[2], s[0]
    assert np.array_equal(p.ref, q.ref) and np.array_equal(p.sen, q.sen) and np.array_equal(p.warp, q.warp)
    assert np.array_equal(p.matchability, q.matchability)
    # every line of an index is a complete record (lines are appended as pairs are written)
    for line in (tmp_path / "full" / "train" / "pairs.jsonl").read_text().splitlines():
        json.loads(line)


def test_blocks_mostly_outside_the_footprint_are_not_drawn_from(tmp_path):
    from geoloc.levirgm.make import split_candidates

    a = textured(1000, 1000, seed=11, sigma=2.5)
    valid = np.ones(a.shape, bool)
    src = AlignedSource("t", "t", a, a, valid, 10.0, (2, 2))
    train_blocks = [b for _, b in split_candidates([src], 5)["train"]]
    assert len(train_blocks) == 2
    empty = train_blocks[0]
    valid[empty.y0 : empty.y1, empty.x0 : empty.x1] = False
    valid[empty.y0 : empty.y0 + 40, empty.x0 : empty.x0 + 40] = True  # a sliver of imagery: 0.6 % of the block
    src = AlignedSource("t", "t", a, a, valid, 10.0, (2, 2))
    make_dataset(tmp_path / "d", SplitPlan(6, 0, 0, seed=5), sources=[src], cache_dir=tmp_path / "c")
    blocks = {r["block"] for r in LevirGMDataset(tmp_path / "d", "train").records}
    assert blocks == {train_blocks[1].index}


def test_a_split_plan_gives_each_split_its_indices_and_refuses_negative_counts():
    plan = SplitPlan(3, 1, 2, seed=7, train_start=10)
    assert [list(plan.indices(s)) for s in ("train", "val", "test")] == [[10, 11, 12], [0], [0, 1]]
    with pytest.raises(InputError, match="≥ 0"):
        SplitPlan(n_val=-1)


def test_a_pair_is_written_atomically_and_reads_back(tmp_path, monkeypatch):
    from geoloc.levirgm.dataset import LevirPair
    from geoloc.levirgm.make import write_pair

    rng = np.random.default_rng(0)
    pair = LevirPair(
        ref=rng.integers(0, 255, (32, 32), dtype=np.uint8),
        sen=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
        warp=rng.uniform(-1, 1, (32, 32, 2)).astype(np.float32),
        matchability=np.ones((32, 32), np.uint8),
        affine=np.eye(2, 3, dtype=np.float32),
        meta={},
    )
    (tmp_path / "p.npz").write_bytes(b"an older, torn file")
    record = write_pair(tmp_path, "p", pair)
    # each file replaced whole through a temporary beside it: no temporary left, no doubled ".npz" suffix
    assert sorted(f.name for f in tmp_path.iterdir()) == ["p.npz", "p_ref.png", "p_sen.png"]
    with np.load(tmp_path / record["targets"]) as d:
        assert np.array_equal(d["warp"], pair.warp) and np.array_equal(d["affine"], pair.affine)

    # a writer killed halfway leaves the previous targets whole
    def torn(path, **arrays):
        Path(path).write_bytes(b"half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", torn)
    before = (tmp_path / "p.npz").read_bytes()
    with pytest.raises(OSError):
        write_pair(tmp_path, "p", pair)
    assert (tmp_path / "p.npz").read_bytes() == before
    assert sorted(f.name for f in tmp_path.iterdir()) == ["p.npz", "p_ref.png", "p_sen.png"]
