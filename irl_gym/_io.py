"""Small file helpers: JSON written atomically (temporary name in the same folder, then rename)."""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any


def write_json_atomic(path: str | os.PathLike, data: Any, *, indent: int = 2, default=None) -> pathlib.Path:
    """Write ``data`` as JSON to ``path`` (parents created); a reader never sees a half-written file."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent, default=default))
    os.replace(tmp, path)
    return path
