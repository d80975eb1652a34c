"""The error hierarchy: one root, the natural builtin of each class, one-line messages."""

from __future__ import annotations

import pytest

from geoloc import errors as E

BUILTINS = [
    (E.InputError, ValueError),
    (E.RasterReadError, OSError),
    (E.GeoreferenceError, ValueError),
    (E.DegenerateGeometryError, ValueError),
    (E.ConfigError, TypeError),
    (E.AlignerUnavailableError, RuntimeError),
    (E.UnknownNameError, KeyError),
    (E.PathEscapeError, PermissionError),
    (E.FolderInUseError, BlockingIOError),
    (E.ExportFailedError, OSError),
]


@pytest.mark.parametrize("cls,builtin", BUILTINS)
def test_each_error_is_its_builtin_and_a_geoloc_error(cls, builtin):
    exc = cls("went wrong", path="data/x.tif", hint="do this")
    assert isinstance(exc, builtin) and isinstance(exc, E.GeolocError)
    assert str(exc) == exc.one_line() == "data/x.tif: went wrong"
    assert (exc.message, exc.path, exc.hint) == ("went wrong", "data/x.tif", "do this")


def test_every_error_class_is_covered():
    subclasses = {c for c in vars(E).values() if isinstance(c, type) and issubclass(c, E.GeolocError)}
    assert subclasses - {E.GeolocError} == {c for c, _ in BUILTINS}


def test_message_without_path_and_pathlike(tmp_path):
    assert str(E.InputError("bad")) == "bad"
    assert E.RasterReadError("x", path=tmp_path / "a.tif").path == str(tmp_path / "a.tif")


def test_key_error_message_is_not_quoted():
    assert str(E.UnknownNameError("unknown aligner 'foo'")) == "unknown aligner 'foo'"
