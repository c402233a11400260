"""Atomic writes: a file is written under a temporary name in its own folder, then renamed into place.

A reader (or a run that resumes after a crash) never sees a half-written file: it sees the old file or
the new one. Every file irl-gym writes (reward files, policies, agent descriptions, reports, candidate
caches, results) goes through :func:`atomic_write` or one of its forms below.
"""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from contextlib import contextmanager
from typing import Any, BinaryIO, Iterator
import numpy as np


@contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """Open a temporary file next to ``path`` for writing (binary); on success it replaces ``path``.

    Parents are created. On an exception the temporary file is removed and ``path`` is left as it was.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
        >>> with atomic_write(p) as f:
        ...     _ = f.write(b"hello")
        >>> p.read_text()
        'hello'
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _file_mode())  # mkstemp makes the file private (0600); give it the mode open() would
        with os.fdopen(fd, "wb") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _umask() -> int:
    mask = os.umask(0)  # the only portable way to read it; done once, at import
    os.umask(mask)
    return mask


_UMASK = _umask()


def _file_mode() -> int:
    """The mode a new file gets from ``open()`` under the process's umask (``0o666 & ~umask``)."""
    return 0o666 & ~_UMASK


def write_text_atomic(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path) as f:
        f.write(text.encode("utf-8"))
    return pathlib.Path(path)


def write_json_atomic(path: str | os.PathLike, data: Any, *, indent: int = 2, default=None) -> pathlib.Path:
    """Write ``data`` as JSON to ``path`` atomically (parents created)."""
    return write_text_atomic(path, json.dumps(data, indent=indent, default=default))


def save_npz_atomic(path: str | os.PathLike, arrays: dict[str, Any]) -> pathlib.Path:
    """``np.savez`` of ``arrays`` to ``path`` atomically (the name is kept as given: no ``.npz`` is appended)."""

    with atomic_write(path) as f:
        np.savez(f, **arrays)
    return pathlib.Path(path)
