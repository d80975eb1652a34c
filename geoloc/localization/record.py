"""What every item record shares (an astronaut query, a UAV frame, a ``geoloc align`` result), and the one path
from a localized item to its record fields: uncertainty → export → centre and its error (:func:`placed_fields`).

Common fields (data_specs/record-common.schema.json): ``status``, a :class:`Status` (the one vocabulary of every
record, astronaut candidates' too), ``reason_code`` from :data:`REASON_CODES` (None when localized) and ``reason`` in
words; ``centre`` and ``truth`` as [lon, lat] (WGS84); distances in metres (``centre_error_m``, ``uncertainty_m``).
:data:`SCHEMA_VERSION` is written to run.json and summary.json, so a reader (and ``--resume``) can tell the records
of another version.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Mapping

import numpy as np

from geoloc.georef.footprint import distance_km
from geoloc.georef.transform import Georeference
from geoloc.georef.uncertainty import uncertainty_fields

#: Version of the record fields: 1 spelled them ``center``, ``center_error_km``, ``no-gps``…; 2 gave astronaut
#: candidates statuses of their own (``accepted``, ``below_threshold``, ``rejected``).
SCHEMA_VERSION = 3


class Status(enum.StrEnum):
    """The status of every record (an item, an astronaut candidate): placed and accepted; placed but below the
    acceptance thresholds; tried, not placed; not tried (the input says it cannot be, e.g. no GPS, or the photo's
    answer was found); an input that cannot be read, or a crash."""

    LOCALIZED = "localized"
    WEAK = "weak"
    NOT_LOCALIZED = "not_localized"
    SKIPPED = "skipped"
    ERROR = "error"


#: An item's reason code → the status it goes with (an astronaut candidate's:
#: :data:`geoloc.astronaut.verify.CANDIDATE_REASON_CODES`).
REASON_CODES = {
    "below_threshold": Status.WEAK,
    "no_candidate_accepted": Status.NOT_LOCALIZED,
    "no_homography": Status.NOT_LOCALIZED,
    "no_gps": Status.SKIPPED,
    "outside_tiles": Status.SKIPPED,
    "corrupt_frame": Status.ERROR,
    "bad_input": Status.ERROR,
    "aligner_error": Status.ERROR,
    "task_failed": Status.ERROR,
}


def status_fields(
    status: Status, reason_code: str | None = None, reason: str = "", codes: Mapping[str, Status] = REASON_CODES
) -> dict:
    """The status fields of a record: ``status``, ``reason_code`` (None exactly when ``localized``; one of
    ``codes``, the record kind's reason code → its status: an item's by default), ``reason``."""
    if (
        status not in tuple(Status)
        or (status == Status.LOCALIZED) != (reason_code is None)
        or (reason_code is not None and codes.get(reason_code) != status)
    ):
        raise ValueError(f"status {status!r} with reason code {reason_code!r} is not in the record vocabulary")
    return {"status": Status(status), "reason_code": reason_code, "reason": reason}


def distance_m(a, b) -> float | None:
    """Geodesic distance in metres between two (lon, lat), None when either is missing."""
    if a is None or b is None:
        return None
    return float(distance_km(a[0], a[1], b[0], b[1])) * 1000.0


@dataclasses.dataclass(frozen=True)
class PlacedFit:
    """The fit a localized item's record fields are built from: ``H`` (3, 3) maps photo pixels (a ``photo_size``
    = (width, height) photo) → reference pixels, ``inliers_query`` / ``inliers_ref`` (N, 2) are its inlier
    correspondences in those frames and ``georef`` the reference's."""

    H: np.ndarray
    inliers_query: np.ndarray
    inliers_ref: np.ndarray
    photo_size: tuple[int, int]
    georef: Georeference


def placed_fields(
    fit: PlacedFit,
    *,
    centre,
    truth=None,
    exporter=None,
    key: str | None = None,
    photo=None,
    photo_path=None,
    tags: dict | None = None,
) -> dict:
    """The record fields of a localized item: ``centre`` and ``centre_error_m`` (against ``truth``, when known),
    the 95 % uncertainty of ``fit`` (:func:`~geoloc.georef.uncertainty.uncertainty_fields`) and, with
    ``exporter`` (:class:`~geoloc.export.item.Exporter`), the ``export`` of its GIS files under ``key``.

    ``photo``: the pixels ``fit.H`` was fitted on, or their file (default ``photo_path``).
    """
    T, crs = fit.georef.transform, fit.georef.crs
    fields = {"centre": [float(centre[0]), float(centre[1])], "centre_error_m": distance_m(centre, truth)}
    fields.update(uncertainty_fields(fit.H, fit.inliers_query, fit.inliers_ref, fit.photo_size, T, crs))
    if exporter is not None:
        fields["export"] = exporter.export(
            key,
            photo if photo is not None else photo_path,
            fit.H,
            T,
            crs,
            fit.inliers_query,
            fit.inliers_ref,
            photo_path=photo_path,
            tags=tags,
        )
    return fields
