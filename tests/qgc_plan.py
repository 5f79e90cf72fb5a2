"""QGroundControl's rules for reading a ``.plan`` file, written out for the tests.

QGroundControl (mavlink/qgroundcontrol, src/MissionManager) refuses a plan that breaks these:
``PlanMasterController::loadFromFile`` (fileType "Plan", version 1, the keys mission, geoFence,
rallyPoints), ``MissionController::_loadJsonMissionFileV2`` (mission version 2, items an array,
plannedHomePosition a [lat, lon, alt] coordinate), ``MissionItem::load`` (a SimpleItem has type,
frame, command, autoContinue and 7 params; params 1-4 numbers or null), ``GeoFenceController::load``
(version 2, circles and polygons arrays), ``QGCFencePolygon::loadFromJson`` (version 1, inclusion a
bool, a polygon of [lat, lon] vertices, at least 3 for QGCMapPolygon) and
``RallyPointController::load`` (version 2, points an array). :func:`read_plan` applies them and
returns what QGroundControl would show: the items, the home and the fences.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


class PlanRejected(AssertionError):
    """QGroundControl would not open the file."""


def _require(obj: dict, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in obj:
        raise PlanRejected(f"{where}: key {key!r} missing")
    value = obj[key]
    # JSON numbers: a bool is not a number for QJsonValue::Double
    if kind in ((int, float), float) and isinstance(value, bool):
        raise PlanRejected(f"{where}: {key!r} must be a number")
    if not isinstance(value, kind):
        raise PlanRejected(f"{where}: {key!r} must be {kind}, got {type(value).__name__}")
    return value


def _coordinate(value: Any, where: str, altitude: bool) -> tuple[float, ...]:
    n = 3 if altitude else 2
    if not isinstance(value, list) or len(value) != n or not all(isinstance(v, (int, float)) for v in value):
        raise PlanRejected(f"{where}: a coordinate is [lat, lon{', alt' if altitude else ''}], got {value!r}")
    lat, lon = value[:2]
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise PlanRejected(f"{where}: {value!r} is not a latitude and longitude")
    return tuple(float(v) for v in value)


def read_plan(file: str | Path) -> dict[str, Any]:
    """``{"items": [{command, frame, params (NaN for null), autoContinue, doJumpId}], "home":
    (lat, lon, alt), "cruise_speed", "polygons": [{"inclusion", "polygon": [(lat, lon)]}],
    "circles", "rally_points"}``; raises :class:`PlanRejected` where QGroundControl would."""
    plan = json.loads(Path(file).read_text(encoding="utf-8"))
    if _require(plan, "fileType", str, "plan") != "Plan":
        raise PlanRejected("plan: fileType must be 'Plan'")
    if _require(plan, "version", (int, float), "plan") != 1:
        raise PlanRejected("plan: only version 1 is read")
    for key in ("groundStation",):
        _require(plan, key, str, "plan")
    mission = _require(plan, "mission", dict, "plan")
    fence = _require(plan, "geoFence", dict, "plan")
    rally = _require(plan, "rallyPoints", dict, "plan")

    if _require(mission, "version", (int, float), "mission") != 2:
        raise PlanRejected("mission: version must be 2")
    for key in ("firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed"):
        _require(mission, key, (int, float), "mission")
    home = _coordinate(_require(mission, "plannedHomePosition", list, "mission"), "plannedHomePosition", True)
    items = []
    for n, item in enumerate(_require(mission, "items", list, "mission")):
        where = f"mission item {n}"
        if not isinstance(item, dict) or _require(item, "type", str, where) != "SimpleItem":
            raise PlanRejected(f"{where}: type must be 'SimpleItem'")
        params = _require(item, "params", list, where)
        if len(params) != 7:
            raise PlanRejected(f"{where}: params must contain 7 values")
        if not all(p is None or (isinstance(p, (int, float)) and not isinstance(p, bool)) for p in params):
            raise PlanRejected(f"{where}: params must be numbers or null")
        do_jump = item.get("doJumpId", -1)
        if not isinstance(do_jump, (int, float)) or isinstance(do_jump, bool):
            raise PlanRejected(f"{where}: doJumpId must be a number")
        items.append({"command": int(_require(item, "command", (int, float), where)),
                      "frame": int(_require(item, "frame", (int, float), where)),
                      "autoContinue": _require(item, "autoContinue", bool, where),
                      "doJumpId": int(do_jump),
                      "params": [math.nan if p is None else float(p) for p in params]})

    polygons, circles = [], []
    if fence.get("version", 1) != 1:   # version 1 (or none) is ignored by QGroundControl
        if _require(fence, "version", (int, float), "geoFence") != 2:
            raise PlanRejected("geoFence: version must be 2")
        for n, polygon in enumerate(_require(fence, "polygons", list, "geoFence")):
            where = f"geoFence polygon {n}"
            if not isinstance(polygon, dict):
                raise PlanRejected(f"{where}: not stored as an object")
            if _require(polygon, "version", (int, float), where) != 1:
                raise PlanRejected(f"{where}: only version 1 is read")
            inclusion = _require(polygon, "inclusion", bool, where)
            vertices = [_coordinate(v, where, False) for v in _require(polygon, "polygon", list, where)]
            if len(vertices) < 3:
                raise PlanRejected(f"{where}: a polygon needs at least 3 vertices")
            polygons.append({"inclusion": inclusion, "polygon": vertices})
        circles = _require(fence, "circles", list, "geoFence")
    if _require(rally, "version", (int, float), "rallyPoints") != 2:
        raise PlanRejected("rallyPoints: version must be 2")
    points = [_coordinate(p, "rally point", True) for p in _require(rally, "points", list, "rallyPoints")]
    return {"items": items, "home": home, "cruise_speed": float(mission["cruiseSpeed"]),
            "polygons": polygons, "circles": circles, "rally_points": points}
