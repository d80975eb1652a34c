"""One error root for the library.

Every class also subclasses the builtin a caller would naturally catch (``ValueError``,
``OSError``...), so ``except ValueError`` keeps working for code that does not know geoloc.
Each error carries an optional ``path`` (the file it concerns) and ``hint`` (what to do next);
the CLI prints them as one line.
"""

from __future__ import annotations

import os


class GeolocError(Exception):
    """Root of all geoloc errors."""

    def __init__(self, message: str, *, path: str | os.PathLike | None = None, hint: str | None = None):
        self.message = message
        self.path = os.fspath(path) if path is not None else None
        self.hint = hint
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = f"{self.path}: " if self.path else ""
        return f"{where}{self.message}"


class InputError(GeolocError, ValueError):
    """Input data that is present but unusable (bad values, malformed names, wrong shapes)."""


class RasterReadError(GeolocError, OSError):
    """A file that cannot be read as an image or raster (missing, empty, truncated, corrupt)."""


class GeoreferenceError(GeolocError, ValueError):
    """A raster lacks the georeferencing an operation needs, or it is inconsistent."""


class DegenerateGeometryError(GeolocError, ValueError):
    """A homography or footprint that is geometrically meaningless (singular, non-convex, exploding)."""


class ConfigError(GeolocError, TypeError):
    """Unknown or ill-typed configuration keys, unknown presets."""


class AlignerUnavailableError(GeolocError, RuntimeError):
    """An aligner that cannot run here (missing weights, missing optional dependency)."""


class UnknownNameError(GeolocError, KeyError):
    """A name (aligner, protocol, region) that is not registered."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return self.one_line()


class FolderInUseError(GeolocError, BlockingIOError):
    """An output folder that another run is writing (its lock file is held)."""


class PathEscapeError(GeolocError, PermissionError):
    """A path in a manifest that points outside its dataset folder."""


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) during a run: raised where the process is, so every ``finally`` runs (the logs are
    flushed, the outputs written from what finished, the folder's lock released)."""

    def __init__(self, signum: int):
        import signal

        self.signum = signum
        super().__init__(signal.Signals(signum).name)


class ExportFailedError(GeolocError, OSError):
    """Exports that could not be written (a full disk): their items are not finished, ``--resume`` redoes them."""
