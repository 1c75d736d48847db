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


def write_json(path: str | Path, doc: object) -> Path:
    """Pretty JSON; NaN and infinity are refused (JSON has neither)."""
    return write_text(path, json.dumps(doc, indent=2, default=_default, allow_nan=False) + "\n")
