"""The JSON form of run configs: plain values, patrol maps and dataclass fields.

Shared by :mod:`etnapatrol.runs.budgets` and :mod:`etnapatrol.runs.config`, so that a config written to
``config.json`` reads back equal, and hashes the same, on any machine.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np


__all__ = [
    "field_types",
    "is_patrol_map",
    "is_tuple_type",
    "jsonable",
    "map_from_json",
    "MAP_TAG",
]


MAP_TAG = "__patrol_map__"


def is_patrol_map(obj: Any) -> bool:
    return all(hasattr(obj, a) for a in ("grid", "interest", "takeoff")) and not isinstance(obj, (str, os.PathLike))


def _map_to_json(patrol_map: Any) -> dict[str, Any]:
    """An in-memory map (``PatrolMap.from_arrays``) as plain JSON data, to store and hash it."""
    data = {
        "name": str(getattr(patrol_map, "name", "custom")),
        "grid": np.asarray(patrol_map.grid, dtype=np.int64).tolist(),
        "interest": np.asarray(patrol_map.interest, dtype=np.float64).tolist(),
        "takeoff": [int(x) for x in patrol_map.takeoff] if patrol_map.takeoff is not None else None,
    }
    transit = getattr(patrol_map, "transit", None)
    if transit is not None and np.asarray(transit).any():
        data["transit"] = np.asarray(transit, dtype=np.int64).tolist()
    if getattr(patrol_map, "cell_size_m", None) is not None:
        data["cell_size_m"] = float(patrol_map.cell_size_m)
    return {MAP_TAG: data}


def map_from_json(data: Mapping[str, Any]) -> Any:
    from etnapatrol.problem.maps import PatrolMap

    d = data[MAP_TAG]
    takeoff = tuple(d["takeoff"]) if d.get("takeoff") is not None else None
    extra: dict[str, Any] = {}
    if "transit" in d:
        extra["transit"] = np.asarray(d["transit"], dtype=bool)
    if "cell_size_m" in d:
        extra["cell_size_m"] = float(d["cell_size_m"])
    return PatrolMap.from_arrays(
        np.asarray(d["grid"], dtype=bool),
        interest=np.asarray(d["interest"], dtype=np.float64),
        name=d["name"],
        takeoff=takeoff,
        **extra,
    )


def jsonable(value: Any, where: str) -> Any:
    """``value`` as canonical JSON data (tuples -> lists, numpy scalars -> python)."""
    if is_patrol_map(value):
        return _map_to_json(value)
    if isinstance(value, (str, bool)) or value is None:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            raise ValueError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, (list, tuple)):
        return [jsonable(v, where) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(
        f"{where} = {value!r} cannot be stored in a run config (JSON); "
        "use numbers, strings, lists or a PatrolMap"
    )


def field_types(cls: type) -> dict[str, Any]:
    import typing

    try:
        return typing.get_type_hints(cls)
    except Exception:  # unresolved forward references: fall back to the raw annotations
        return {f.name: f.type for f in dataclasses.fields(cls)}


def is_tuple_type(tp: Any) -> bool:
    import typing

    if tp is tuple:
        return True
    origin = typing.get_origin(tp)
    if origin is tuple:
        return True
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(is_tuple_type(a) for a in typing.get_args(tp))
    return isinstance(tp, str) and tp.replace(" ", "").startswith(("tuple", "Tuple"))
