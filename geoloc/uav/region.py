"""A UAV region: its frames (image, GPS, attitude, annotated centre) and its satellite tiles.

Layouts read (detected per folder):
- UAVLoc-M3 (``drone/``, ``satellite/``, ``<Region>.xlsx``, ``pxGT_dem.xlsx``...): :mod:`geoloc.uav.release`;
  without the xlsx files the same layout works from each frame's EXIF GPS;
- UAV-VisLoc (a root ``satellite_coordinates_range.csv`` and one folder per flight): :mod:`geoloc.uav.visloc`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from geoloc.errors import GeolocError, InputError, UnknownNameError
from geoloc.uav import release, visloc
from geoloc.uav.frames import Region


def _is_release_region(folder: Path) -> bool:
    return (folder / "drone").is_dir() and (folder / "satellite").is_dir()


def find_regions(root: str | Path) -> dict[str, tuple[Path, str]]:
    """Region name → (folder, layout) under ``root`` (``root`` itself when it is one region)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("data folder not found", path=root, hint="give the folder that holds the region folders")
    if _is_release_region(root):
        return {root.name: (root, "uavloc-m3")}
    if visloc.coordinates_csv(root) is not None:
        return {name: (folder, "visloc") for name, folder in visloc.find_flights(root).items()}
    return {p.name: (p, "uavloc-m3") for p in sorted(root.iterdir()) if p.is_dir() and _is_release_region(p)}


def resolve_region_names(root: str | Path, names: list[str] | None) -> list[str]:
    """Requested names (case-insensitive) → the names found under ``root``; all of them when ``names`` is empty."""
    found = find_regions(root)
    if not found:
        raise InputError(
            "no UAV region found",
            path=root,
            hint="a region folder holds drone/ and satellite/ (UAVLoc-M3 layout), or give a "
            "UAV-VisLoc root with satellite_coordinates_range.csv",
        )
    if not names:
        return list(found)
    lower = {k.lower(): k for k in found}
    out = []
    for n in names:
        if n.lower() not in lower:
            raise UnknownNameError(f"unknown region {n!r}", path=root, hint=f"regions found: {', '.join(found)}")
        out.append(lower[n.lower()])
    return out


def load_region(root: str | Path, name: str, tile_table: str | Path | None = None) -> Region:
    """Read one region found under ``root``; ``tile_table`` is an extra user table (overrides the shipped one)."""
    (name,) = resolve_region_names(root, [name])
    folder, layout = find_regions(root)[name]
    if layout == "visloc":
        return visloc.read_flight(Path(root), name, folder)
    return release.read_region(folder, tile_table=tile_table)


@dataclasses.dataclass(frozen=True)
class Regions:
    """The regions of one run, read: ``root`` (the dataset folder), ``tile_table``, what could not be read."""

    root: Path
    regions: tuple[Region, ...]
    warnings: tuple[str, ...]
    tile_table: Path | None = None

    @property
    def frames(self) -> int:
        return sum(len(r.frames) for r in self.regions)


def open_regions(
    data_root: str | Path, names: list[str] | None = None, tile_table: str | Path | None = None
) -> Regions:
    """Read the named regions under ``data_root`` (all without names); an unreadable region becomes a warning."""
    loaded, warnings = [], []
    for n in resolve_region_names(data_root, names):
        try:
            loaded.append(load_region(data_root, n, tile_table=tile_table))
        except (GeolocError, OSError) as exc:  # one unreadable region must not stop the others
            warnings.append(f"{n}: region skipped: {exc}")
    warnings += [f"{r.name}: {w}" for r in loaded for w in r.warnings]
    return Regions(Path(data_root), tuple(loaded), tuple(warnings), Path(tile_table) if tile_table else None)
