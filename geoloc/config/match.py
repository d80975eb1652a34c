"""``[match]`` of every protocol (:class:`MatchSettings`), and the vocabularies of its values: the rotation search
(``rotation_search``, searched by :mod:`geoloc.localization.rotation`) and the photometric normalizations
(``photometric``, applied by :mod:`geoloc.imaging.photometric`)."""

from __future__ import annotations

import dataclasses
import math

from geoloc.config.frozen import FrozenConfig, setting
from geoloc.errors import ConfigError

#: The named rotation searches (a list of degrees is the other spelling).
ROTATION_MODES = ("none", "hint", "quarter", "auto")
#: Rotation searches of earlier versions → the mode that replaced them.
RENAMED_ROTATION_MODES = {"all": "quarter"}
#: The photometric normalizations, applied to both images of a pair.
PHOTOMETRIC_MODES = ("none", "clahe", "standardize", "gradient")


def parse_rotation_search(spec: str) -> str | tuple[float, ...]:
    """A ``rotation_search`` value → one of :data:`ROTATION_MODES`, or the turns (degrees, multiples of 90) of a
    list; :class:`ConfigError` naming the modes otherwise."""
    s = str(spec).strip().lower()
    if s in ROTATION_MODES:
        return s
    if s in RENAMED_ROTATION_MODES:
        raise ConfigError(
            f"rotation_search {spec!r} is now {RENAMED_ROTATION_MODES[s]!r}",
            hint=f"rotation_search: {', '.join(ROTATION_MODES)} or degrees like \"0,180\"",
        )
    turns = []
    for part in (p for p in s.replace(" ", "").split(",") if p):
        try:
            deg = float(part)
        except ValueError:
            raise ConfigError(
                f"rotation_search must be {', '.join(ROTATION_MODES)} or degrees like \"0,180\", not {spec!r}"
            ) from None
        if not math.isfinite(deg) or deg % 90:
            raise ConfigError(
                f"rotation_search {spec!r}: {part} is not a multiple of 90°",
                hint="give quarter turns such as \"0,180\", or the mode quarter or auto",
            )
        turns.append(deg % 360.0)
    if not turns:
        raise ConfigError(
            f"rotation_search must be {', '.join(ROTATION_MODES)} or degrees like \"0,180\", not {spec!r}"
        )
    return tuple(dict.fromkeys(turns))


@dataclasses.dataclass(frozen=True)
class MatchSettings(FrozenConfig):
    """``[match]`` of every protocol, and ``geoloc align``'s options: how a query is matched and verified against
    a reference. Pixels are reference pixels (the astronaut coregistration: pixels of an ``image_size`` crop)."""

    method: str = "magsac"  # robust estimator: magsac | ransac | lmeds
    threshold: float = setting(3.0, gt=0)  # inlier threshold, pixels
    min_inliers: int = setting(10, ge=1)  # fewer: no usable homography (a fit among random matches)
    max_area_ratio: float = setting(9.0, gt=0)  # projected query area ≤ this × reference area
    rotation_search: str = "hint"  # none | hint | quarter | auto | degrees "0,180" (geoloc.localization.rotation)
    rotation_step_deg: float = setting(0.0, ge=0)  # "auto": search step (0: the aligner's declared step)
    coarse_size: int = setting(256, ge=0)  # several angles: searched at this side, the best one at full size (0: off)
    max_iters: int = setting(10000, ge=1)  # robust estimator iterations
    confidence: float = setting(0.999, gt=0, lt=1)  # … and confidence
    guided_radius: float = setting(24.0, gt=0)  # after ``a>b``: b matches within this radius of a's placement
    # after ``a+b``: b, when it searches its pose itself (loretta), first runs at the pose of a's placement
    # (geoloc.localization.localize: align and uav)
    placement_pose: bool = True
    photometric: str = "none"  # none | clahe | standardize | gradient, on both images

    def __post_init__(self):
        parse_rotation_search(self.rotation_search)
        if self.method not in ("magsac", "ransac", "lmeds"):
            raise ConfigError(f"method must be magsac, ransac or lmeds, not {self.method!r}")
        if self.photometric not in PHOTOMETRIC_MODES:
            raise ConfigError(f"photometric must be one of {', '.join(PHOTOMETRIC_MODES)}, not {self.photometric!r}")
        if self.min_inliers < 1 or self.threshold <= 0 or self.coarse_size < 0 or self.rotation_step_deg < 0:
            raise ConfigError("need min_inliers ≥ 1, threshold > 0, coarse_size ≥ 0, rotation_step_deg ≥ 0")
