"""The rotation search: which in-plane turns of the query are matched, one vocabulary for every protocol and
command (``rotation_search`` in a preset's ``[match]``, ``--rotation-search`` on the command line).

The search starts from a hint (the astronaut photo's rotation metadata, a UAV frame's yaw with the yaw prior,
0° otherwise) and the angles are turns of the query, counter-clockwise:

- ``none``: the query as it is (0°), whatever the hint;
- ``hint``: the hint only;
- ``quarter``: the four quarter turns, the hint first, then +90°, +180°, +270° from it;
- ``auto``: the turns the aligner does not handle itself: its ``rotation_period_deg`` covered at its
  ``rotation_step_deg`` (or the match section's ``rotation_step_deg``), nearest the hint first; the hint only
  for a rotation-invariant aligner;
- degrees, comma-separated (``"0,180"``): these quarter turns from the hint, in that order.

The hint orders the search, it is not taken as the truth: the best-matching angle wins. A value is read by
:func:`geoloc.config.match.parse_rotation_search`.
"""

from __future__ import annotations

import math

from geoloc.config.match import parse_rotation_search


def search_angles(aligner, search: str = "auto", hint_deg: float = 0.0, step_deg: float = 0.0) -> list[float]:
    """In-plane angles (degrees, in [0, 360)) that ``search`` (a ``rotation_search`` value, see the module
    docstring) tries for ``aligner`` around ``hint_deg``, in the order they are tried; ``step_deg`` > 0
    replaces the aligner's step for ``auto``."""
    mode = parse_rotation_search(search)
    hint = float(hint_deg) % 360.0
    if mode == "none":
        return [0.0]
    if mode == "hint":
        return [hint]
    if mode == "quarter":
        return [(hint + 90.0 * k) % 360.0 for k in range(4)]
    if isinstance(mode, tuple):
        return list(dict.fromkeys((hint + a) % 360.0 for a in mode))
    period = float(aligner.rotation_period_deg)
    if period <= 0:
        return [hint]
    step = float(step_deg or aligner.rotation_step_deg)
    n = max(1, int(math.ceil(period / step - 1e-9)))
    offsets = sorted(((i * step + period / 2) % period - period / 2 for i in range(n)), key=lambda a: (abs(a), -a))
    return [(hint + a) % 360.0 for a in offsets]
