"""EarthMatch's success criterion and the AIMS subset table.

- success: the accepted footprint, scaled 3× linearly about its centroid, contains the ground-truth
  centre point;
- localizable: some candidate's retrieved footprint (unscaled) contains the centre point;
- subsets (as the EarthMatch and LoRetta papers): focal ≤200, 200–400, 400–800, >800 mm;
  tilt <40, ≥40°; cloud <40, ≥40 %.
"""

from __future__ import annotations

import dataclasses

#: (row label, tag) in table order; a query's tags come from :func:`subset_tags`.
SUBSETS: tuple[tuple[str, str], ...] = (
    ("All", "all"),
    ("focal ≤200 mm", "focal<=200"),
    ("focal 200–400 mm", "focal200-400"),
    ("focal 400–800 mm", "focal400-800"),
    ("focal >800 mm", "focal>800"),
    ("tilt <40°", "tilt<40"),
    ("tilt ≥40°", "tilt>=40"),
    ("cloud <40 %", "cloud<40"),
    ("cloud ≥40 %", "cloud>=40"),
)


def subset_tags(focal_mm: float | None, tilt_deg: float | None, cloud_pct: float | None) -> list[str]:
    """The AIMS subsets a query belongs to (missing metadata: no tag for that axis)."""
    tags = ["all"]
    if focal_mm is not None:
        tags.append(
            "focal<=200"
            if focal_mm <= 200
            else "focal200-400"
            if focal_mm <= 400
            else "focal400-800"
            if focal_mm <= 800
            else "focal>800"
        )
    if tilt_deg is not None:
        tags.append("tilt<40" if tilt_deg < 40 else "tilt>=40")
    if cloud_pct is not None:
        tags.append("cloud<40" if cloud_pct < 40 else "cloud>=40")
    return tags


@dataclasses.dataclass(frozen=True)
class SubsetRow:
    label: str
    tag: str
    success_localizable: int
    n_localizable: int
    success_all: int
    n_all: int

    @staticmethod
    def _pct(k: int, n: int) -> float | None:
        return 100.0 * k / n if n else None

    @property
    def pct_localizable(self) -> float | None:
        return self._pct(self.success_localizable, self.n_localizable)

    @property
    def pct_all(self) -> float | None:
        return self._pct(self.success_all, self.n_all)

    def to_dict(self) -> dict:
        return {
            "subset": self.label,
            "tag": self.tag,
            "localizable": {"success": self.success_localizable, "n": self.n_localizable, "pct": self.pct_localizable},
            "all": {"success": self.success_all, "n": self.n_all, "pct": self.pct_all},
        }


class SubsetCounts:
    """The subset table's counts, one query record at a time (``tags``, ``success``, ``localizable``).

    Queries without a ground-truth centre (``success`` is None) are left out; a query that failed
    (error, nothing accepted) counts as not successful.
    """

    def __init__(self):
        # per tag: [success among localizable, localizable, success, all]
        self._counts = {tag: [0, 0, 0, 0] for _, tag in SUBSETS}

    def add(self, record: dict) -> None:
        if record.get("success") is None:
            return
        success, localizable, tags = bool(record["success"]), bool(record.get("localizable")), record.get("tags", [])
        for tag, c in self._counts.items():
            if tag in tags:
                c[0] += success and localizable
                c[1] += localizable
                c[2] += success
                c[3] += 1

    def rows(self) -> list[SubsetRow]:
        return [SubsetRow(label, tag, *self._counts[tag]) for label, tag in SUBSETS]


def format_cell(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f} % ({k}/{n})" if n else "– (0/0)"
