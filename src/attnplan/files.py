"""Reading user files with one clear error per failure (the shared first step of io and maps)."""

from __future__ import annotations

import os
from pathlib import Path

from .errors import InputError


def read_bytes(path: str | os.PathLike[str], what: str = "file") -> bytes:
    """The file's bytes, or an :class:`InputError` naming the path and what went wrong."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a {what}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
