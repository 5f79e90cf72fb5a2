"""Patrol export: the path of a policy on a map, written as files a rescue team can fly or read.

The thesis stops at the simulator; a patrol that cannot leave it cannot be flown. This module
runs any policy (a baseline by name, a trained agent) for N moves from a start cell and writes
the cells it flies over as

- GeoJSON (RFC 7946: WGS 84, positions ``[lon, lat]``): a LineString of the path and one Point
  per step with its step index, cell and the cell's interest R_abs0;
- a QGroundControl ``.plan`` (mission version 2), a mission a ground station flies: a take-off
  (MAV_CMD_NAV_TAKEOFF, 22) over the start cell, one waypoint (MAV_CMD_NAV_WAYPOINT, 16) per
  cell change, then a return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH, 20) or a landing where the
  patrol ends (MAV_CMD_NAV_LAND, 21); frame 3 (MAV_FRAME_GLOBAL_RELATIVE_ALT) at the chosen
  altitude and hold time, ``plannedHomePosition`` at the start cell, and an inclusion geofence:
  the convex hull of the corners of every cell the drone can reach (:func:`fence_polygon`);
- a MAVLink ``QGC WPL 110`` waypoint file with the same items (item 0 the home position;
  latitude in param 5, longitude in param 6);
- a PNG of the path over the map, coloured by step with numbered steps.

Cell centres come from the map's anchor through pyproj (:func:`etnapatrol.problem.maps.map_frame`).
A mission item is a change of cell: a move that leaves the drone in place (an illegal move,
counted in :attr:`PatrolPath.illegal_moves`) adds no waypoint.

Example::

    >>> from etnapatrol.classical import make_baseline
    >>> path = patrol_path(make_baseline("tour"), "etna", moves=300)
    >>> write_plan(path, "etna-tour.plan", altitude_m=60)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..problem.maps import MapError, PatrolMap, cell_centres_lonlat, load_map

__all__ = ["PatrolPath", "patrol_path", "fence_polygon", "write_geojson", "write_plan", "write_wpl", "write_png",
           "write_patrol", "FORMATS", "DEFAULT_ALTITUDE_M", "MISSION_ENDS"]

#: Default flight altitude above the take-off point, metres (frame 3 is relative to home).
DEFAULT_ALTITUDE_M = 50.0

#: How a mission ends (``--end``): return to launch, or land where the patrol ends.
MISSION_ENDS = ("rtl", "land")

# MAVLink numbers (common.xml): MAV_CMD_NAV_WAYPOINT, _RETURN_TO_LAUNCH, _LAND, _TAKEOFF;
# MAV_FRAME_GLOBAL, MAV_FRAME_MISSION (no position), MAV_FRAME_GLOBAL_RELATIVE_ALT.
_NAV_WAYPOINT = 16
_NAV_RETURN_TO_LAUNCH = 20
_NAV_LAND = 21
_NAV_TAKEOFF = 22
_FRAME_GLOBAL = 0
_FRAME_MISSION = 2
_FRAME_GLOBAL_RELATIVE_ALT = 3


@dataclass(frozen=True, eq=False)
class PatrolPath:
    """The cells a policy flew over: ``cells[0]`` the start, ``cells[t]`` the cell after move t."""

    patrol_map: PatrolMap
    """The map flown over (its anchor places the cells on the Earth)."""
    cells: np.ndarray
    """int (moves + 1, 2): (row, col) of the start, then of the drone after each move."""
    policy: str
    """Name of the policy that flew it (a baseline's name, or ``run <hash> (<which> weights)``)."""
    seed: int
    """Seed of the episode (``env.reset(seed=...)``): the baselines' random choices follow it."""
    illegal_moves: int
    """Moves that would have left the area and left the drone in place instead."""
    masked_moves: int | None = None
    """Moves where a Q-policy's own first choice would have left the area and the mask flew its
    best legal move instead; None for a policy that chooses among legal moves by itself (a
    baseline) or a path flown without the mask."""

    @property
    def moves(self) -> int:
        return len(self.cells) - 1

    @property
    def start(self) -> tuple[int, int]:
        return int(self.cells[0, 0]), int(self.cells[0, 1])

    @property
    def length_m(self) -> float:
        """The flown distance in metres: each move between cell centres (diagonals sqrt(2) cells)."""
        steps = np.diff(self.cells.astype(float), axis=0)
        return float(np.hypot(steps[:, 0], steps[:, 1]).sum() * self.patrol_map.cell_size_m)

    def waypoints(self) -> tuple[np.ndarray, np.ndarray]:
        """(steps, cells) of the mission: the start, then each step that changes the cell."""
        changed = np.ones(len(self.cells), dtype=bool)
        changed[1:] = (self.cells[1:] != self.cells[:-1]).any(axis=1)
        steps = np.flatnonzero(changed)
        return steps, self.cells[steps]

    def lonlat(self, cells: np.ndarray | None = None) -> np.ndarray:
        """float (N, 2) ``[lon, lat]`` of the centres of ``cells`` (default: every step's cell)."""
        cells = self.cells if cells is None else np.asarray(cells)
        lon, lat = cell_centres_lonlat(self.patrol_map, cells[:, 0], cells[:, 1])
        return np.column_stack([lon, lat])


def patrol_path(policy: Any, patrol_map: "str | os.PathLike | PatrolMap" = "etna", *, moves: int = 300,
                start: tuple[int, int] | None = None, seed: int = 0, masked: bool = True,
                name: str | None = None, **env_kwargs: Any) -> PatrolPath:
    """Fly ``policy`` for ``moves`` moves from ``start`` (default: the map's take-off cell).

    ``policy`` follows the PatrolPolicy interface (``reset(env)``, ``act(obs, env, action_mask)``):
    a baseline from :func:`etnapatrol.classical.make_baseline` or a trained ``DQNAgent``.
    ``masked``: the policy chooses among legal moves (a mission never aims outside the area).
    ``env_kwargs`` go to :class:`etnapatrol.problem.env.PatrolEnv` (``obs``, ``relevance``, dynamics
    parameters: a trained agent needs its run's, see ``Run.env_kwargs``).
    """
    from ..problem.env import PatrolEnv

    if isinstance(moves, bool) or not isinstance(moves, (int, np.integer)) or moves < 1:
        raise ValueError(f"moves must be a whole number >= 1, got {moves!r}")
    base = load_map(patrol_map)
    start_cell = base.takeoff if start is None else _check_start(base, start)
    # The env starts at the take-off cell: a copy of the map whose take-off is the start cell.
    flown = base if start_cell == base.takeoff else PatrolMap(
        name=base.name, grid=base.grid, interest=base.interest, transit=base.transit,
        cell_size_m=base.cell_size_m, takeoff=start_cell, metadata=base.metadata, folder=base.folder,
        components=base.components)
    env_kwargs = {k: v for k, v in env_kwargs.items() if k not in ("map", "max_steps", "start")}
    env_kwargs.setdefault("obs", "position")
    env = PatrolEnv(map=flown, max_steps=int(moves), start="takeoff", **env_kwargs)
    try:
        obs, _info = env.reset(seed=seed)
        policy.reset(env)
        width = base.shape[1]
        positions = [int(env.dynamics.positions[0])]
        # a Q-policy (trained agent) also says which move it wanted: was the mask needed?
        counts_masked = masked and callable(getattr(policy, "q_values", None))
        masked_moves = 0
        first_action = int(getattr(env.action_space, "start", 0))
        for _ in range(int(moves)):
            mask = env.action_masks() if masked else None
            if counts_masked:
                wanted = int(np.asarray(policy.predict(obs, True)[0]))
                masked_moves += int(not mask[wanted - first_action])
            obs, _reward, terminated, truncated, info = env.step(policy.act(obs, env, action_mask=mask))
            positions.append(int(env.dynamics.positions[0]))
            if terminated:
                break
        illegal = int(info.get("illegal_moves", 0))
    finally:
        env.close()
    cells = np.column_stack(np.divmod(np.asarray(positions, dtype=np.int64), width))
    return PatrolPath(patrol_map=base, cells=cells, policy=name or getattr(policy, "name", type(policy).__name__),
                      seed=int(seed), illegal_moves=illegal, masked_moves=masked_moves if counts_masked else None)


def _check_start(patrol_map: PatrolMap, start) -> tuple[int, int]:
    try:
        row, col = (int(v) for v in start)
    except (TypeError, ValueError):
        raise MapError(f"the start cell must be ROW,COL (two integers), got {start!r}") from None
    h, w = patrol_map.shape
    if not (0 <= row < h and 0 <= col < w) or not patrol_map.grid[row, col]:
        raise MapError(f"start cell ({row}, {col}) is not a flyable cell of map {patrol_map.name!r} "
                       f"({h} rows x {w} columns); see `etnapatrol maps show {patrol_map.name}`")
    if patrol_map.unreachable[row, col]:
        raise MapError(f"start cell ({row}, {col}) lies outside the reachable area of map {patrol_map.name!r} "
                       f"(areas {', '.join(map(str, patrol_map.area_sizes))}); start in the take-off cell's area")
    return row, col


# --------------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------------


def _geojson(path: PatrolPath) -> dict[str, Any]:
    coords = path.lonlat()
    interest = path.patrol_map.interest
    line = {"type": "Feature",
            "geometry": {"type": "LineString", "coordinates": coords.tolist()},
            "properties": {"map": path.patrol_map.name, "policy": path.policy, "seed": path.seed,
                           "moves": path.moves, "illegal_moves": path.illegal_moves,
                           "cell_size_m": path.patrol_map.cell_size_m}}
    points = [{"type": "Feature",
               "geometry": {"type": "Point", "coordinates": coords[step].tolist()},
               "properties": {"step": int(step), "row": int(r), "col": int(c),
                              "interest": float(interest[r, c])}}
              for step, (r, c) in enumerate(path.cells)]
    return {"type": "FeatureCollection", "features": [line, *points]}


def write_geojson(path: PatrolPath, file: str | os.PathLike) -> Path:
    """RFC 7946 GeoJSON: a LineString of the path, then one Point per step (step, row, col, interest)."""
    return _write_text(file, json.dumps(_geojson(path), indent=1) + "\n")


def fence_polygon(patrol_map: PatrolMap) -> np.ndarray:
    """float (K, 2) ``[lat, lon]`` of an inclusion geofence: the convex hull of the corners of the
    cells the drone can reach (the take-off cell's area), counter-clockwise on the map as seen
    from above, first vertex not repeated."""
    import cv2

    rows, cols = np.nonzero(patrol_map.grid & ~patrol_map.unreachable)
    corners = np.concatenate([np.column_stack([cols + dc, rows + dr]) for dr in (-0.5, 0.5) for dc in (-0.5, 0.5)])
    hull = cv2.convexHull(corners.astype(np.float32), clockwise=True)[:, 0, :].astype(np.float64)
    lon, lat = cell_centres_lonlat(patrol_map, hull[:, 1], hull[:, 0])
    return np.column_stack([lat, lon])


def _mission_items(path: PatrolPath, altitude_m: float, hold_s: float, end: str) -> list[tuple]:
    """(command, frame, params 1..7) of every mission item: take-off over the start cell, one
    waypoint per cell change, then return to launch or land where the patrol ends."""
    if end not in MISSION_ENDS:
        raise ValueError(f"--end {end!r}: choose {' or '.join(MISSION_ENDS)} (return to launch, or land "
                         f"where the patrol ends)")
    _steps, cells = path.waypoints()
    coords = path.lonlat(cells)
    (home_lon, home_lat), (last_lon, last_lat) = coords[0], coords[-1]
    nan = float("nan")   # a yaw of NaN: unchanged
    items = [(_NAV_TAKEOFF, _FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, nan, home_lat, home_lon, altitude_m))]
    items += [(_NAV_WAYPOINT, _FRAME_GLOBAL_RELATIVE_ALT, (hold_s, 0.0, 0.0, nan, lat, lon, altitude_m))
              for lon, lat in coords]
    if end == "rtl":
        items.append((_NAV_RETURN_TO_LAUNCH, _FRAME_MISSION, (0.0,) * 7))
    else:
        items.append((_NAV_LAND, _FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, nan, last_lat, last_lon, 0.0)))
    return [(command, frame, tuple(float(v) for v in params)) for command, frame, params in items]


def _plan(path: PatrolPath, altitude_m: float, hold_s: float, speed_m_s: float = 15.0,
          end: str = "rtl") -> dict[str, Any]:
    home_lon, home_lat = path.lonlat(path.cells[:1])[0]
    items = []
    for i, (command, frame, params) in enumerate(_mission_items(path, altitude_m, hold_s, end)):
        item = {"autoContinue": True, "command": command, "doJumpId": i + 1, "frame": frame,
                # QGroundControl writes NaN params as JSON null
                "params": [None if np.isnan(v) else v for v in params], "type": "SimpleItem"}
        if frame == _FRAME_GLOBAL_RELATIVE_ALT:
            item.update(AMSLAltAboveTerrain=None, Altitude=params[6], AltitudeMode=1)
        items.append(item)
    fence = [[float(lat), float(lon)] for lat, lon in fence_polygon(path.patrol_map)]
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": speed_m_s,
                        "hoverSpeed": 5, "plannedHomePosition": [float(home_lat), float(home_lon), 0],
                        "items": items},
            "geoFence": {"circles": [], "polygons": [{"inclusion": True, "polygon": fence, "version": 1}],
                         "version": 2},
            "rallyPoints": {"points": [], "version": 2}}


def write_plan(path: PatrolPath, file: str | os.PathLike, *, altitude_m: float = DEFAULT_ALTITUDE_M,
               hold_s: float = 0.0, speed_m_s: float = 15.0, end: str = "rtl") -> Path:
    """A QGroundControl mission (``.plan``, mission version 2): take-off, the path's waypoints,
    then return to launch (``end="rtl"``) or land where the patrol ends (``end="land"``), inside
    an inclusion geofence around the reachable cells.

    Firmware PX4 (12) and a multirotor (2); the take-off and every waypoint at ``altitude_m``
    above home (frame 3), waypoints with ``hold_s`` seconds of hold; home is the start cell at
    altitude 0 (relative). The yaw param is written as JSON null, as QGroundControl writes NaN.
    """
    _check_flight(altitude_m, hold_s)
    if not (np.isfinite(speed_m_s) and speed_m_s > 0):
        raise ValueError(f"--speed {speed_m_s!r}: give a cruise speed in metres per second > 0")
    plan = _plan(path, float(altitude_m), float(hold_s), float(speed_m_s), end)
    return _write_text(file, json.dumps(plan, indent=4) + "\n")


def write_wpl(path: PatrolPath, file: str | os.PathLike, *, altitude_m: float = DEFAULT_ALTITUDE_M,
              hold_s: float = 0.0, end: str = "rtl") -> Path:
    """A MAVLink ``QGC WPL 110`` file: item 0 home (the start cell, frame 0, current), then the
    .plan's items: take-off, one waypoint per cell change, return to launch or land.

    Columns (tab-separated): INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE.
    """
    _check_flight(altitude_m, hold_s)
    home_lon, home_lat = path.lonlat(path.cells[:1])[0]
    rows = [(0, 1, _FRAME_GLOBAL, _NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, home_lat, home_lon, 0.0, 1)]
    rows += [(i, 0, frame, command, *(0.0 if np.isnan(v) else v for v in params), 1)
             for i, (command, frame, params) in enumerate(_mission_items(path, float(altitude_m), float(hold_s), end),
                                                          start=1)]
    lines = ["QGC WPL 110"] + ["\t".join(_wpl_field(v) for v in row) for row in rows]
    return _write_text(file, "\n".join(lines) + "\n")


def _wpl_field(value: Any) -> str:
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{float(value):.8f}"


def write_png(path: PatrolPath, file: str | os.PathLike, *, label_every: int | None = None) -> Path:
    """The path over the map's interest picture: segments coloured by step (a colour bar of the
    step), the start and end marked, and step numbers at every ``label_every``-th waypoint
    (default: about 25 labels)."""
    from matplotlib.collections import LineCollection

    from .. import plotting

    m = path.patrol_map
    fig = plotting.interest_map(m, title=f"{m.name}: {path.policy}\n{path.moves} moves from {path.start} "
                                          f"(seed {path.seed})")
    fig.set_size_inches(6.6, 4.8)  # room for the second colour bar, so the title is not clipped
    ax = fig.axes[0]
    steps, cells = path.waypoints()
    xy = cells[:, ::-1].astype(np.float64)       # (col, row) = (x, y) on the picture
    if len(xy) > 1:
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        lines = LineCollection(segments, cmap="viridis", linewidths=2.0, alpha=0.9)
        lines.set_array(steps[1:].astype(np.float64))
        ax.add_collection(lines)
        fig.colorbar(lines, ax=ax, shrink=0.85, label="step")
    every = label_every or max(1, int(np.ceil(len(steps) / 25)))
    for k in range(0, len(steps), every):
        ax.annotate(str(int(steps[k])), xy[k], xytext=(3, 3), textcoords="offset points", fontsize=6,
                    color="black", bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7})
    ax.plot(*xy[0], marker="o", markersize=9, color="#2171b5", markeredgecolor="white", linestyle="none",
            label=f"start {path.start}")
    ax.plot(*xy[-1], marker="s", markersize=8, color="black", markeredgecolor="white", linestyle="none",
            label=f"end, step {path.moves}")
    ax.legend(loc="lower left", fontsize=7)
    file = _output(file)
    plotting.save_figure(fig, file)
    return file


def _check_flight(altitude_m: float, hold_s: float) -> None:
    if not (np.isfinite(altitude_m) and altitude_m > 0):
        raise ValueError(f"--altitude {altitude_m!r}: give a positive height in metres above the take-off point")
    if not (np.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"--hold {hold_s!r}: give a hold time in seconds >= 0")


def _output(file: str | os.PathLike) -> Path:
    file = Path(file)
    if file.is_dir():
        raise MapError(f"-o {file} is a folder; give a file name, e.g. {file / 'patrol'}")
    if not file.parent.is_dir():
        file.parent.mkdir(parents=True, exist_ok=True)
    return file


def _write_text(file: str | os.PathLike, text: str) -> Path:
    file = _output(file)
    file.write_text(text, encoding="utf-8")
    return file


#: Writer by format name (``etnapatrol export --format``) and the file suffix it expects.
FORMATS: dict[str, tuple[Callable[..., Path], str]] = {
    "geojson": (write_geojson, ".geojson"),
    "plan": (write_plan, ".plan"),
    "wpl": (write_wpl, ".waypoints"),
    "png": (write_png, ".png"),
}


def write_patrol(path: PatrolPath, file: str | os.PathLike, format: str, *,
                 altitude_m: float = DEFAULT_ALTITUDE_M, hold_s: float = 0.0, speed_m_s: float = 15.0,
                 end: str = "rtl") -> Path:
    """Write ``path`` in ``format`` (a key of :data:`FORMATS`); returns the file. ``speed_m_s`` is
    the .plan's cruise speed; ``end`` how a .plan or WPL mission ends (:data:`MISSION_ENDS`)."""
    if format not in FORMATS:
        raise ValueError(f"unknown export format {format!r}; choose one of {', '.join(FORMATS)}")
    writer, _suffix = FORMATS[format]
    if format == "plan":
        return writer(path, file, altitude_m=altitude_m, hold_s=hold_s, speed_m_s=speed_m_s, end=end)
    if format == "wpl":
        return writer(path, file, altitude_m=altitude_m, hold_s=hold_s, end=end)
    return writer(path, file)
