"""geoloc: geolocalization of astronaut photos and UAV frames against georeferenced imagery.

The public API (:mod:`geoloc.api`): :func:`align`, :func:`localize_photo` (with a photo's :class:`PhotoMetadata`),
:func:`localize_frame`. They are imported on first use, so ``import geoloc`` stays light.
"""

__version__ = "0.1.0"

_API = ("align", "localize_photo", "localize_frame", "PhotoMetadata")
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        from geoloc import api

        return getattr(api, name)
    raise AttributeError(f"module 'geoloc' has no attribute {name!r}")
