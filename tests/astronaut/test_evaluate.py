import pytest
from shapely.geometry import box

from geoloc.astronaut.dataset import footprint_contains
from geoloc.astronaut.evaluate import SUBSETS, SubsetCounts, format_cell, subset_tags


def _rec(success, localizable, focal, tilt, cloud):
    return {"success": success, "localizable": localizable, "tags": subset_tags(focal, tilt, cloud)}


def test_subset_tags_follow_the_paper_bins():
    assert subset_tags(200, 39.9, 39) == ["all", "focal<=200", "tilt<40", "cloud<40"]
    assert subset_tags(200.1, 40, 40) == ["all", "focal200-400", "tilt>=40", "cloud>=40"]
    assert subset_tags(400, 0, 100)[1] == "focal200-400"
    assert subset_tags(800, 0, 0)[1] == "focal400-800"
    assert subset_tags(800.5, 0, 0)[1] == "focal>800"
    assert subset_tags(None, None, 10) == ["all", "cloud<40"]


def test_subset_table_on_hand_built_results():
    records = [
        _rec(True, True, 150, 10, 10),
        _rec(False, True, 150, 50, 75),
        _rec(True, True, 300, 20, 25),
        _rec(True, False, 1000, 45, 50),  # success although not localizable (3× criterion)
        _rec(False, False, 600, 5, 10),
        _rec(None, None, 150, 10, 10),  # no ground truth: not evaluated
    ]
    counts = SubsetCounts()
    for r in records:
        counts.add(r)
    rows = {r.tag: r for r in counts.rows()}
    assert [r.tag for r in counts.rows()] == [t for _, t in SUBSETS]
    a = rows["all"]
    assert (a.success_localizable, a.n_localizable, a.success_all, a.n_all) == (2, 3, 3, 5)
    assert a.pct_localizable == pytest.approx(200 / 3) and a.pct_all == pytest.approx(60.0)
    f = rows["focal<=200"]
    assert (f.success_localizable, f.n_localizable, f.success_all, f.n_all) == (1, 2, 1, 2)
    assert (rows["focal>800"].n_localizable, rows["focal>800"].success_all) == (0, 1)
    assert rows["focal>800"].pct_localizable is None
    t = rows["tilt>=40"]
    assert (t.success_all, t.n_all) == (1, 2)
    c = rows["cloud>=40"]
    assert (c.success_localizable, c.n_localizable, c.success_all, c.n_all) == (0, 1, 1, 2)
    assert format_cell(2, 3) == "66.7 % (2/3)" and format_cell(0, 0) == "– (0/0)"


def test_success_criterion_scales_the_footprint_three_times():
    fp = box(10.0, 20.0, 10.2, 20.2)  # centroid (10.1, 20.1), half-width 0.1
    assert footprint_contains(fp, (10.15, 20.15))
    assert not footprint_contains(fp, (10.35, 20.1))  # outside the footprint …
    assert footprint_contains(fp, (10.35, 20.1), scale=3.0)  # … but inside 3× (half-width 0.3)
    assert not footprint_contains(fp, (10.45, 20.1), scale=3.0)
    assert not footprint_contains(None, (10.1, 20.1)) and not footprint_contains(fp, None)
