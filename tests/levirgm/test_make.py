"""Dataset folders: a shard made with --train-start holds exactly the full run's pairs at those indices."""

import json

import numpy as np

from geoloc.levirgm.appearance import AppearanceConfig
from geoloc.levirgm.augment import AugmentConfig
from geoloc.levirgm.dataset import LevirGMDataset
from geoloc.levirgm.make import make_dataset
from geoloc.levirgm.sources import AlignedSource
from tests.levirgm.conftest import textured


def test_a_train_shard_reproduces_the_full_run_and_the_index_is_written_as_it_goes(tmp_path):
    a = textured(1000, 1000, seed=11, sigma=2.5)
    b = (255 * (a / 255.0) ** 2.2).astype(np.uint8)
    srcs = [AlignedSource("t_gamma", "t", a, b, np.ones(a.shape, bool), 10.0, (2, 2))]
    kw = dict(seed=4, sources=srcs, cache_dir=tmp_path / "c", augment=AugmentConfig(p_tilt=0.5),
              appearance=AppearanceConfig())
    full = make_dataset(tmp_path / "full", 3, 1, 1, **kw)
    shard = make_dataset(tmp_path / "shard", 1, 0, 0, train_start=2, **kw)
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
