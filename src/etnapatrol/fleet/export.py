"""One mission per drone (issue 20): a fleet's patrol as files a rescue team can fly.

:func:`fleet_paths` flies a fleet policy (a classical strategy by name, or a shared network) from
the take-off cell and its nearest cells, or from given start cells, and returns one
:class:`etnapatrol.field.export.PatrolPath` a drone. :func:`write_fleet` writes them:

- ``plan``: one QGroundControl ``.plan`` a drone (``<stem>-drone1.plan``, ...), each written by
  :func:`etnapatrol.field.export.write_plan` (home at that drone's start cell);
- ``wpl``: one MAVLink ``QGC WPL 110`` file a drone, likewise;
- ``geojson``: one RFC 7946 FeatureCollection with one LineString a drone (properties: drone,
  colour, policy, moves, start);
- ``png``: every drone's path over the map's interest picture, each in its own colour.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..field.export import DEFAULT_ALTITUDE_M, PatrolPath, _geojson, _output, _write_text, write_plan, write_wpl
from ..problem.maps import load_map
from .env import FleetEnv
from .evaluation import SharedPolicy
from .strategies import make_fleet_strategy

__all__ = ["FLEET_FORMATS", "fleet_paths", "write_fleet", "DRONE_COLOURS"]

#: One colour a drone (matplotlib's tab10), in the PNG and the GeoJSON properties.
DRONE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                 "#bcbd22", "#17becf")
#: Suffix of each format's file(s).
FLEET_FORMATS = {"plan": ".plan", "wpl": ".waypoints", "geojson": ".geojson", "png": ".png"}


def fleet_paths(policy: Any, patrol_map: Any = "etna", n_drones: int = 2, *, moves: int = 300,
                starts: Sequence[Sequence[int]] | None = None, seed: int = 0, name: str | None = None,
                **env_kwargs: Any) -> list[PatrolPath]:
    """Fly ``policy`` (a strategy name, a fleet policy, or an agent with ``predict``) with
    ``n_drones`` drones for ``moves`` moves; one :class:`PatrolPath` a drone.

    The drones start from the take-off cell and the cells nearest to it, or from ``starts``.
    """
    if isinstance(moves, bool) or not isinstance(moves, (int, np.integer)) or moves < 1:
        raise ValueError(f"--moves {moves!r}: give a whole number of moves >= 1")
    base = load_map(patrol_map)
    if isinstance(policy, str):
        policy = make_fleet_strategy(policy)
    elif hasattr(policy, "predict"):
        policy = SharedPolicy(policy)
    env_kwargs = {k: v for k, v in env_kwargs.items() if k not in ("map", "max_steps", "start", "n_drones")}
    env = FleetEnv(base, n_drones=n_drones, max_steps=int(moves), start="takeoff", starts=starts, **env_kwargs)
    observations, _ = env.reset(seed=seed)
    policy.reset(env)
    cells = [env.dynamics.positions[0].copy()]
    for _ in range(int(moves)):
        actions = policy.act(observations, env)
        observations, *_ = env.step({a: int(actions[k]) for k, a in enumerate(env.possible_agents)})
        cells.append(env.dynamics.positions[0].copy())
    flat = np.stack(cells, axis=1)  # (D, moves + 1)
    label = name or getattr(policy, "name", type(policy).__name__)
    return [PatrolPath(patrol_map=base, cells=np.column_stack(np.divmod(flat[k], base.shape[1])),
                       policy=f"{label}, drone {k + 1} of {n_drones}", seed=int(seed),
                       illegal_moves=int(env.dynamics.drone_illegal_moves[0, k]))
            for k in range(n_drones)]


def drone_files(stem: str | os.PathLike, n_drones: int, suffix: str) -> list[Path]:
    """``<stem>-drone1<suffix>``, ... (the stem's own suffix, if it is ``suffix``, dropped)."""
    stem = Path(stem)
    if stem.suffix == suffix:
        stem = stem.with_suffix("")
    return [stem.parent / f"{stem.name}-drone{k + 1}{suffix}" for k in range(n_drones)]


def write_fleet(paths: list[PatrolPath], file: str | os.PathLike, format: str, *,
                altitude_m: float = DEFAULT_ALTITUDE_M, hold_s: float = 0.0, speed_m_s: float = 15.0,
                end: str = "rtl") -> list[Path]:
    """Write a fleet's paths in ``format`` (a key of :data:`FLEET_FORMATS`); returns the files.
    A mission a drone (``plan``, ``wpl``) ends as the single export's does (``end``: return to
    launch or land), the ``.plan`` at cruise speed ``speed_m_s``."""
    if format not in FLEET_FORMATS:
        raise ValueError(f"unknown export format {format!r}; choose one of {', '.join(FLEET_FORMATS)}")
    suffix = FLEET_FORMATS[format]
    if format in ("plan", "wpl"):
        files = drone_files(file, len(paths), suffix)
        if format == "plan":
            return [write_plan(path, f, altitude_m=altitude_m, hold_s=hold_s, speed_m_s=speed_m_s, end=end)
                    for path, f in zip(paths, files)]
        return [write_wpl(path, f, altitude_m=altitude_m, hold_s=hold_s, end=end) for path, f in zip(paths, files)]
    file = Path(file)
    if format == "geojson":
        return [_write_text(file, json.dumps(fleet_geojson(paths), indent=1) + "\n")]
    return [write_fleet_png(paths, file)]


def fleet_geojson(paths: list[PatrolPath]) -> dict[str, Any]:
    """One FeatureCollection, one LineString a drone (the single export's line, with the drone)."""
    features = []
    for k, path in enumerate(paths):
        line = _geojson(path)["features"][0]
        line["properties"].update(drone=k + 1, colour=DRONE_COLOURS[k % len(DRONE_COLOURS)],
                                  start=list(path.start))
        features.append(line)
    return {"type": "FeatureCollection", "features": features}


def write_fleet_png(paths: list[PatrolPath], file: str | os.PathLike) -> Path:
    """Every drone's path over the map's interest picture, each in its own colour, starts marked."""
    from .. import plotting

    m = paths[0].patrol_map
    policy = paths[0].policy.split(", drone")[0]
    fig = plotting.interest_map(m, title=f"{m.name}: {policy}, {len(paths)} drones\n{paths[0].moves} moves "
                                          f"(seed {paths[0].seed})")
    fig.set_size_inches(6.6, 4.8)
    ax = fig.axes[0]
    for k, path in enumerate(paths):
        colour = DRONE_COLOURS[k % len(DRONE_COLOURS)]
        _steps, cells = path.waypoints()
        xy = cells[:, ::-1].astype(np.float64) + (k - (len(paths) - 1) / 2) * 0.08  # side by side where shared
        ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=1.6, alpha=0.85, label=f"drone {k + 1} from {path.start}")
        ax.plot(*xy[0], marker="o", markersize=8, color=colour, markeredgecolor="white", linestyle="none")
    ax.legend(loc="lower left", fontsize=7)
    file = _output(file)
    plotting.save_figure(fig, file)
    return file
