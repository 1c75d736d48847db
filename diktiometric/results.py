"""Results folders: every file is written atomically (see ``sensors.atomic``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sensors.atomic import atomic_path, write_bytes, write_text

__all__ = ["atomic_path", "write_bytes", "write_json", "write_text"]


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: str | Path, doc: object, pretty: bool = True) -> Path:
    """JSON, pretty unless ``pretty`` is False (one line: json's C encoder, ~5x faster on a
    large document, e.g. a map of thousands of places); NaN and infinity are refused (JSON
    has neither)."""
    text = json.dumps(doc, indent=2 if pretty else None, default=_default, allow_nan=False)
    return write_text(path, text + "\n")
