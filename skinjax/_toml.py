"""TOML reading for every input file (robot descriptions, tasks, sweep specs): Python 3.11's
``tomllib`` or, on 3.10, the ``tomli`` backport; a file that cannot be read or parsed raises
``InputError`` naming the field."""
from __future__ import annotations

import pathlib
import sys

from skinjax.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    try:
        import tomli as tomllib
    except ImportError:
        tomllib = None

TOMLDecodeError = tomllib.TOMLDecodeError if tomllib is not None else ValueError


def loads(text: str, field: str, what: str = "it") -> dict:
    """Parse TOML text; a syntax error raises ``InputError(field, ...)``."""
    if tomllib is None:
        raise InputError(field, "reading TOML needs Python 3.11 or the tomli package")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(field, f"{what} is not TOML: {e}") from None


def load_path(path: str | pathlib.Path, field: str) -> dict:
    """Read and parse a TOML file; an unreadable file raises ``InputError(field, ...)``."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(field, f"cannot read {str(path)!r}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(field, f"{str(path)!r} is not a text file (not UTF-8), so not TOML") from None
    return loads(text, field, repr(str(path)))
