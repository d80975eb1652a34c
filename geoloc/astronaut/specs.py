"""The astronaut data types every dataset reader produces: a :class:`Dataset` of :class:`QuerySpec`, each with its
retrieved :class:`CandidateSpec`. A problem with one item is stored on it as ``error``, so a run reports it and
goes on."""

from __future__ import annotations

import dataclasses
import datetime
from pathlib import Path

from shapely.geometry import Polygon

from geoloc.astronaut.layout import CandidateName


@dataclasses.dataclass(frozen=True)
class CandidateSpec:
    """One retrieved candidate. ``footprint`` is its nominal footprint polygon (WGS84) when known up front."""

    rank: int
    path: Path | None
    rotation_deg: int = 0
    name: CandidateName | None = None
    footprint: Polygon | None = None
    error: str | None = None


@dataclasses.dataclass(frozen=True)
class PhotoMetadata:
    """What an astronaut photo's catalogue entry records (None: not recorded): the lens's ``focal_mm``, the view's
    ``tilt_deg`` off nadir (0 is not recorded either, as the catalogue files it), the ``cloud_pct`` cover and
    ``nadir``, the station's sub-satellite point (lon, lat) at exposure."""

    focal_mm: float | None = None
    tilt_deg: float | None = None
    cloud_pct: float | None = None
    nadir: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class QuerySpec:
    """One astronaut photo. ``center`` = ground-truth (lon, lat); ``footprint`` = ground-truth polygon (WGS84);
    ``metadata`` what its catalogue entry records and ``date`` the exposure date, when known (they feed the
    physical priors, :mod:`geoloc.astronaut.camera`)."""

    query_id: str
    image: Path | None
    candidates: tuple[CandidateSpec, ...] = ()
    center: tuple[float, float] | None = None
    footprint: Polygon | None = None
    metadata: PhotoMetadata = PhotoMetadata()
    mrf: str | None = None
    error: str | None = None
    date: datetime.date | None = None
    physical_priors: bool = True  # False: not taken from the station (generated), the priors do not apply


@dataclasses.dataclass(frozen=True)
class Dataset:
    root: Path
    kind: str  # "earthmatch" or "manifest"
    queries: tuple[QuerySpec, ...]

    def ids(self) -> set[str]:
        return {q.query_id for q in self.queries}
