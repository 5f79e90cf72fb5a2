"""Maps made from other maps and from chance, for an agent that flies any area (issue 21, item 6).

- :func:`symmetries`: the 8 symmetries of a map (4 rotations, each also mirrored), the same area
  seen turned and flipped, with its interest and take-off cell carried along.
- :func:`random_map`: a map from a seed: a blob-shaped area (smoothed noise under a radial falloff,
  its largest 8-connected part kept, so that every flyable cell is reachable) with a relevance field
  of smoothed noise quantised to Etna's four levels (64, 128, 191, 255).
- :func:`map_pool`: the training pool of the ``general`` preset: the shipped maps with their
  symmetries, and random maps, all fitting one observation window.

Each returns :class:`~etnapatrol.problem.maps.PatrolMap` objects, the maps the env takes;
``PatrolMap.save(folder)`` (``etnapatrol maps generate``) writes one as a map folder.

    >>> from etnapatrol.problem.mapgen import random_map
    >>> m = random_map(seed=3, shape=(14, 12))
    >>> m.shape
    (14, 12)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .maps import MAX_INTEREST, MapError, PatrolMap, flyable_components, load_map

__all__ = ["INTEREST_LEVELS", "SYMMETRIES", "map_pool", "pool_maps", "random_map", "symmetries", "symmetry"]

#: The quantised interest levels of the shipped Etna map (its metadata's interest formula).
INTEREST_LEVELS = (64.0, 128.0, 191.0, 255.0)

#: The 8 symmetries of the square, by name: (quarter turns anticlockwise, then a left-right mirror).
SYMMETRIES = {
    "identity": (0, False), "rot90": (1, False), "rot180": (2, False), "rot270": (3, False),
    "mirror": (0, True), "rot90-mirror": (1, True), "rot180-mirror": (2, True), "rot270-mirror": (3, True),
}


def _transform(a: np.ndarray, turns: int, mirror: bool) -> np.ndarray:
    a = np.rot90(a, turns)
    return np.ascontiguousarray(a[:, ::-1] if mirror else a)


def symmetry(patrol_map: PatrolMap, name: str) -> PatrolMap:
    """``patrol_map`` turned and/or mirrored (one of :data:`SYMMETRIES`), named ``<map>-<name>``.

    The grid, interest, transit cells and take-off cell move together. The geographic anchor is
    dropped (a turned area lies nowhere on the Earth), so such a map trains but exports no mission.
    """
    if name not in SYMMETRIES:
        raise MapError(f"unknown symmetry {name!r}; use one of {', '.join(SYMMETRIES)}")
    if name == "identity":
        return patrol_map
    turns, mirror = SYMMETRIES[name]
    height, width = patrol_map.shape
    cells = _transform(np.arange(height * width).reshape(height, width), turns, mirror)
    takeoff = patrol_map.takeoff[0] * width + patrol_map.takeoff[1]
    row, col = (int(v) for v in np.argwhere(cells == takeoff)[0])
    metadata = {"provenance": f"the map {patrol_map.name!r} under the symmetry {name!r} "
                              f"(etnapatrol.problem.mapgen.symmetry); no geographic anchor",
                "source_map": patrol_map.name, "symmetry": name}
    return PatrolMap(name=f"{patrol_map.name}-{name}", grid=_transform(patrol_map.grid, turns, mirror),
                     interest=_transform(patrol_map.interest, turns, mirror),
                     transit=_transform(patrol_map.transit, turns, mirror), cell_size_m=patrol_map.cell_size_m,
                     takeoff=(row, col), metadata=metadata, components=patrol_map.components)


def symmetries(patrol_map: PatrolMap) -> list[PatrolMap]:
    """The 8 symmetries of ``patrol_map``, the map itself first (the order of :data:`SYMMETRIES`)."""
    return [symmetry(patrol_map, name) for name in SYMMETRIES]


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], smoothness: float) -> np.ndarray:
    from scipy import ndimage

    field = ndimage.gaussian_filter(rng.standard_normal(shape), sigma=smoothness, mode="reflect")
    return (field - field.mean()) / (field.std() + 1e-12)


def random_map(seed: int, shape: tuple[int, int] = (16, 16), *, fill: float = 0.6, smoothness: float = 1.5,
               name: str | None = None, cell_size_m: float = 500.0,
               anchor: tuple[float, float] | None = None) -> PatrolMap:
    """A map drawn from ``seed`` (the same seed gives the same map).

    Args:
        seed: the random seed.
        shape: (rows, columns) of the grid.
        fill: about this share of the grid's cells is drawn flyable, before the largest
            8-connected part of them is kept (the rest would be unreachable).
        smoothness: the noise's Gaussian width in cells: larger gives rounder areas and broader
            relevance patches.
        name: the map's name (default ``random-<seed>``).
        cell_size_m: side of a cell in metres.
        anchor: WGS 84 (latitude, longitude) of the grid's north-west corner, for a map that
            exports missions (default: none).

    The take-off cell is the flyable cell nearest the area's centroid (``default_takeoff``).
    """
    rows, cols = (int(v) for v in shape)
    if rows < 2 or cols < 2:
        raise MapError(f"random_map: shape {shape!r} is too small; use at least 2 x 2 cells")
    if not 0.0 < fill <= 1.0:
        raise MapError(f"random_map: fill={fill!r} is a share of the cells; use a value in (0, 1]")
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:rows, 0:cols]
    radius = np.hypot((r - (rows - 1) / 2) / (rows / 2), (c - (cols - 1) / 2) / (cols / 2))
    score = _smooth_noise(rng, (rows, cols), smoothness) - 2.0 * radius ** 2
    flyable = score >= np.quantile(score, 1.0 - fill)
    labels, sizes = flyable_components(flyable)
    grid = labels == 1 + int(np.argmax(sizes))
    if grid.sum() < 2:
        raise MapError(f"random_map(seed={seed}): the drawn area has one cell; use a larger fill or shape")
    relevance = _smooth_noise(rng, (rows, cols), smoothness)
    ranks = np.searchsorted(np.quantile(relevance[grid], [0.25, 0.5, 0.75]), relevance)
    interest = np.where(grid, np.asarray(INTEREST_LEVELS)[ranks], 0.0)
    metadata: dict[str, Any] = {
        "provenance": f"drawn by etnapatrol.problem.mapgen.random_map(seed={seed}, shape=({rows}, {cols}), "
                      f"fill={fill}, smoothness={smoothness}): not a real area",
        "generator": {"seed": int(seed), "shape": [rows, cols], "fill": fill, "smoothness": smoothness}}
    if anchor is not None:
        metadata["anchor"] = {"corner": "NW", "lat": float(anchor[0]), "lon": float(anchor[1])}
    return PatrolMap(name=name or f"random-{seed}", grid=grid, interest=interest,
                     transit=np.zeros_like(grid), cell_size_m=cell_size_m, metadata=metadata)


def map_pool(shipped: Sequence[str] = ("etna", "alps"), *, symmetric: bool = True, generated: int = 8,
             seed: int = 0, sides: tuple[int, int] = (10, 20), window: Sequence[int] | None = None) -> list[PatrolMap]:
    """The maps an agent trains on to fly any area: each shipped map (with its 8 symmetries when
    ``symmetric``), then ``generated`` random maps (seeds ``seed``, ``seed + 1``, ...; each side
    drawn in ``sides``, inclusive, from ``seed``).

    ``window`` (rows, columns): refuse, with the map's name, a map that does not fit it.
    """
    if generated < 0:
        raise MapError(f"map_pool: generated={generated!r}; use a number of maps >= 0")
    low, high = (int(v) for v in sides)
    if not 2 <= low <= high:
        raise MapError(f"map_pool: sides={sides!r}; use (low, high) with 2 <= low <= high")
    maps: list[PatrolMap] = []
    for name in shipped:
        base = load_map(name)
        maps.extend(symmetries(base) if symmetric else [base])
    rng = np.random.default_rng(seed)
    for k in range(int(generated)):
        shape = (int(rng.integers(low, high + 1)), int(rng.integers(low, high + 1)))
        maps.append(random_map(seed + k, shape))
    if not maps:
        raise MapError("map_pool: the pool is empty; name a shipped map or ask for generated maps")
    if window is not None:
        rows, cols = (int(v) for v in window)
        for m in maps:
            if m.shape[0] > rows or m.shape[1] > cols:
                raise MapError(f"map_pool: map {m.name!r} has {m.shape[0]} x {m.shape[1]} cells, more than the "
                               f"window of {rows} x {cols}; use a larger window or smaller sides")
    return maps


def pool_maps(pool: Any) -> list[PatrolMap]:
    """The maps of a pool given as the env takes it: a dict of :func:`map_pool`'s keyword
    arguments (JSON data, as a run config holds it), or a list of maps (names, folders or
    ``PatrolMap``)."""
    if isinstance(pool, dict):
        return map_pool(**pool)
    if isinstance(pool, (str, PatrolMap)) or not isinstance(pool, Sequence) or not pool:
        raise ValueError(f"pool={pool!r}: give a non-empty list of maps (names, folders or PatrolMaps) "
                         f"or a dict of etnapatrol.problem.mapgen.map_pool's arguments")
    return [load_map(m) for m in pool]
