"""Strict JSON out of the project's results: NaN and inf become `null`, numpy scalars and
arrays become plain numbers and lists, so any JSON parser reads what the project writes."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path, PurePath
from typing import Any

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """`obj` with every non-finite float as None and numpy types as Python ones; mappings,
    lists, tuples and arrays are converted item by item; paths and unknown objects become
    their `str` (a summary may carry a path or an enum-like value)."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Mapping):
        return {_key(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [to_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, PurePath):
        return str(obj)
    return str(obj)


def _key(k: Any) -> str | int | float | bool | None:
    """A JSON object key: numpy scalars as Python ones (json.dumps refuses numpy keys)."""
    if isinstance(k, np.generic):
        return k.item()
    return k if isinstance(k, str | int | float | bool) or k is None else str(k)


def dumps(obj: Any, indent: int | None = 1) -> str:
    """Strict JSON text of `obj` (see `to_jsonable`); never a bare NaN or Infinity."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False)


def write_json(path: str | Path, obj: Any, indent: int | None = 1) -> Path:
    """Write `obj` as strict JSON (one trailing newline) to `path`; returns the path."""
    path = Path(path)
    path.write_text(dumps(obj, indent) + "\n")
    return path
