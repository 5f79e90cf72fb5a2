"""Patrol maps: the flyable grid and the absolute interest R_abs0 of an area (SPEC §1).

A map is a folder holding

- ``grid.csv``: the flyable mask, H rows x W columns of 0/1 (1 = part of the area of interest);
- ``interest.csv`` (optional): the absolute interest R_abs0 of each cell, numbers in 0..255, 0 on
  every cell outside the area. Without it the map is homogeneous: 255 on every flyable cell;
- ``metadata.json``: name, cell size in metres, geographic anchor, take-off cell, provenance and,
  for maps made from an image, the exact parameters of the gridmap pipeline
  (:mod:`etnapatrol.problem.gridmap`, thesis 4.1.1) that reproduce the CSVs from the source image.

The maps shipped with the project live in the repository's ``maps/`` folder (``etna``, ``alps``);
the environment variable ``ETNAPATROL_MAPS`` points :func:`load_map` at another folder of maps.

Example::

    >>> m = load_map("etna")
    >>> m.shape, m.n_flyable
    ((16, 15), 174)
    >>> r_abs0 = m.relevance("homogeneous")   # 255 on every flyable cell

Transit cells (beyond the thesis, SPEC §1) are flyable cells that carry no interest
(R_abs0 = 0) and count in no metric. The Alps map joins its disconnected area to the rest with
low-interest "connector" cells (thesis 5.5 workaround); ``load_map("alps", connectors="transit")``
turns those connectors into transit cells instead.

Reachability (SPEC §1: a move goes to one of the 8 neighbouring cells). A map whose flyable cells
form several 8-connected areas cannot be patrolled as one: from the take-off cell the drone never
reaches the other areas. Every map is checked when it is made or read, and its ``components``
option says what happens to the cells outside the *main area* (the area of the take-off cell when
one is given, else the largest area, ties to the first in row-major order):

- ``"exclude"`` (default): they stay on the map but become transit cells (R_abs0 = 0, in no
  metric, never a random start), and a :class:`MapWarning` says so: kappa's denominator, the
  random starts and the baselines' routes are the reachable area only;
- ``"largest"``: they are removed from the area (the grid is 0 there);
- ``"error"``: the map is refused with a :class:`MapError`.

Join the areas instead with connector cells (the Alps map, thesis 5.5). A map folder records its
choice as ``"components"`` in metadata.json (``etnapatrol gridmap --components``); ``load_map(...,
components=...)`` overrides it. A main area of one cell (no legal move) is always refused.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

__all__ = [
    "MapError",
    "MapWarning",
    "COMPONENT_CHOICES",
    "flyable_components",
    "PatrolMap",
    "load_map",
    "list_maps",
    "maps_dir",
    "read_csv_matrix",
    "write_csv_matrix",
    "default_takeoff",
    "map_frame",
    "FRAMES",
    "cell_centres_lonlat",
    "lonlat_to_cell",
    "MAX_INTEREST",
]

#: Largest absolute interest of a cell (R_abs0 is an 8-bit level in the thesis, 4.2.1).
MAX_INTEREST = 255.0

#: Environment variable that overrides the folder of named maps.
MAPS_ENV_VAR = "ETNAPATROL_MAPS"

GRID_FILE = "grid.csv"
INTEREST_FILE = "interest.csv"
METADATA_FILE = "metadata.json"

Relevance = Literal["interest", "homogeneous"]
Connectors = Literal["interest", "transit"]
Components = Literal["exclude", "largest", "error"]

#: What a map does with flyable cells it cannot reach from its main area (module docstring).
COMPONENT_CHOICES = ("exclude", "largest", "error")


class MapError(ValueError):
    """A map, a map file or a gridmap parameter is unusable; the message names the input and the fix."""


class MapWarning(UserWarning):
    """A usable map with a part the drone cannot reach (see the module docstring, "Reachability")."""


# --------------------------------------------------------------------------------------------
# CSV files
# --------------------------------------------------------------------------------------------


def read_csv_matrix(path: str | os.PathLike, *, what: str = "matrix") -> np.ndarray:
    """Read a rectangular comma-separated matrix of numbers (no header) as float64.

    Raises :class:`MapError` naming the file, the line and the column for a missing or empty
    file, a ragged row, or a value that is not a finite number.
    """
    path = Path(path)
    if not path.is_file():
        raise MapError(f"{what} file {path} is missing; write it (comma-separated rows, no header) "
                       f"or make the map folder with `etnapatrol gridmap`")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"cannot read {what} file {path}: {exc}; it must be a UTF-8 text CSV") from exc
    rows: list[list[float]] = []
    n_cols = None
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        cells = [c.strip() for c in line.split(",")]
        if n_cols is None:
            n_cols = len(cells)
        elif len(cells) != n_cols:
            raise MapError(
                f"{what} file {path} is ragged: line {line_no} has {len(cells)} values, the first row "
                f"has {n_cols}; every row must have the same number of comma-separated values")
        row = []
        for col_no, cell in enumerate(cells, start=1):
            try:
                value = float(cell)
            except ValueError:
                raise MapError(
                    f"{what} file {path}: line {line_no}, column {col_no} holds {cell!r}, which is not "
                    f"a number; the file must hold numbers only (no header row)") from None
            if not math.isfinite(value):
                raise MapError(f"{what} file {path}: line {line_no}, column {col_no} holds {cell!r}; "
                               f"use finite numbers")
            row.append(value)
        rows.append(row)
    if not rows:
        raise MapError(f"{what} file {path} is empty; it must hold one comma-separated row per grid row")
    return np.asarray(rows, dtype=np.float64)


def write_csv_matrix(path: str | os.PathLike, matrix: np.ndarray) -> None:
    """Write an integer matrix as comma-separated rows (no header, ``\\n`` line ends)."""
    matrix = np.asarray(matrix)
    lines = [",".join(str(int(v)) for v in row) for row in matrix]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# --------------------------------------------------------------------------------------------
# The map
# --------------------------------------------------------------------------------------------


def default_takeoff(grid: np.ndarray) -> tuple[int, int]:
    """The default take-off cell: the flyable cell nearest the centroid of the flyable cells.

    Distance is Euclidean in cell units; ties go to the smaller row, then the smaller column.
    """
    grid = np.asarray(grid, dtype=bool)
    rows, cols = np.nonzero(grid)
    if rows.size == 0:
        raise MapError("the grid has no flyable cell, so it has no take-off cell")
    d2 = (rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2
    best = int(np.argmin(d2))  # np.nonzero is row-major, argmin takes the first minimum
    return int(rows[best]), int(cols[best])


def flyable_components(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 8-connected areas of the flyable cells, the env's moves (SPEC §1).

    Returns ``labels`` int (H, W): 0 outside the area, 1..K for the K areas numbered in row-major
    order of their first cell, and ``sizes`` int (K,): the cells of area k at ``sizes[k - 1]``.
    """
    from scipy import ndimage

    labels, n = ndimage.label(np.asarray(grid, dtype=bool), structure=np.ones((3, 3), dtype=int))
    sizes = np.bincount(labels.reshape(-1), minlength=n + 1)[1:]
    return labels, sizes


def _main_area(grid: np.ndarray, takeoff, components: str, *, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(main, sizes): the bool mask of the main area (module docstring) and all the area sizes.

    Raises :class:`MapError` for ``components="error"`` on a split map and for a main area of one
    cell (no legal move from it).
    """
    if components not in COMPONENT_CHOICES:
        raise MapError(f"{where}: unknown components option {components!r}; use one of "
                       f"{', '.join(COMPONENT_CHOICES)}")
    labels, sizes = flyable_components(grid)
    if takeoff is not None:
        label = int(labels[tuple(takeoff)])
    else:
        label = int(np.argmax(sizes)) + 1  # argmax takes the first of equal sizes
    main = labels == label
    split = len(sizes) > 1
    if split and components == "error":
        raise MapError(f"{where}: the flyable cells form {len(sizes)} areas that 8-neighbour moves do not join "
                       f"(sizes {_sizes_text(sizes)}); join them with flyable or connector cells, or choose "
                       f"components 'exclude' or 'largest' (`etnapatrol gridmap --components`)")
    if split and components == "largest" and takeoff is not None and sizes[label - 1] < sizes.max():
        raise MapError(f"{where}: the take-off cell {tuple(takeoff)} lies in an area of {sizes[label - 1]} cells, "
                       f"not in the largest ({sizes.max()} cells); move the take-off cell or choose "
                       f"components 'exclude'")
    if sizes[label - 1] < 2:
        cell = tuple(int(v) for v in np.argwhere(main)[0])
        raise MapError(f"{where}: no legal move: the area of cell {cell} is that one cell (no flyable neighbour"
                       + (f"; the map has {len(sizes)} areas, sizes {_sizes_text(sizes)}" if split else "")
                       + "); mark more cells flyable, or use a smaller cell size (`gridmap --cell-size`)")
    return main, sizes


def _sizes_text(sizes: np.ndarray, limit: int = 6) -> str:
    ordered = sorted((int(v) for v in sizes), reverse=True)
    text = ", ".join(str(v) for v in ordered[:limit])
    return text + (f", ... ({len(ordered)} areas)" if len(ordered) > limit else "")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PatrolMap:
    """A patrol area discretised in square cells (thesis 4.1, SPEC §1).

    Build one with :func:`load_map`, :meth:`from_folder` or :meth:`from_arrays`; the arrays are
    read-only. Rows grow southwards, columns eastwards.
    """

    name: str
    """Short name of the map (the folder name for shipped maps)."""
    grid: np.ndarray
    """bool (H, W): True where the cell is flyable (part of the area of interest)."""
    interest: np.ndarray
    """float64 (H, W): absolute interest R_abs0 in 0..255; 0 outside the area and on transit cells."""
    transit: np.ndarray
    """bool (H, W): flyable cells with R_abs0 = 0 that count in no metric (SPEC §1, beyond the thesis)."""
    cell_size_m: float = 500.0
    """Side of a cell in metres (thesis 4.1.1: about 500 m for Etna)."""
    takeoff: tuple[int, int] | None = None
    """(row, col) of the take-off cell, a flyable cell; None: :func:`default_takeoff`."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """The map's metadata.json contents (anchor, provenance, pipeline parameters, ...)."""
    folder: Path | None = None
    """The map folder it was read from, or None for a map made from arrays."""
    components: Components = "exclude"
    """What to do with flyable cells outside the main area: ``"exclude"`` (make them transit),
    ``"largest"`` (drop them) or ``"error"`` (refuse the map); see the module docstring."""
    unreachable: np.ndarray = field(init=False, repr=False)
    """bool (H, W): flyable cells (as given) that the main area does not reach under 8-neighbour
    moves; transit cells with ``components="exclude"``, outside the grid with ``"largest"``."""
    area_sizes: tuple[int, ...] = field(init=False, repr=False)
    """Cells in each 8-connected area of the flyable cells as given, largest first."""

    def __post_init__(self) -> None:
        grid = np.asarray(self.grid)
        if grid.ndim != 2 or grid.size == 0:
            raise MapError(f"map {self.name!r}: the grid must be a non-empty 2-D array, got shape {grid.shape}")
        grid = grid.astype(bool)
        transit = np.asarray(self.transit, dtype=bool)
        interest = np.asarray(self.interest, dtype=np.float64)
        for label, a in (("interest", interest), ("transit", transit)):
            if a.shape != grid.shape:
                raise MapError(f"map {self.name!r}: {label} has shape {a.shape}, the grid {grid.shape}; "
                               f"give arrays of the same shape")
        if not grid.any():
            raise MapError(f"map {self.name!r} has no flyable cell; mark at least one cell 1 in the grid")
        _check_interest(interest, grid, where=f"map {self.name!r}")
        if (transit & ~grid).any():
            r, c = np.argwhere(transit & ~grid)[0]
            raise MapError(f"map {self.name!r}: transit cell ({r}, {c}) is not flyable; "
                           f"transit cells must be part of the grid")
        if (interest[transit] != 0).any():
            raise MapError(f"map {self.name!r}: transit cells must have interest 0 (R_abs0 = 0)")
        if not (isinstance(self.cell_size_m, (int, float, np.number)) and not isinstance(self.cell_size_m, bool)
                and math.isfinite(self.cell_size_m) and self.cell_size_m > 0):
            raise MapError(f"map {self.name!r}: cell_size_m must be a positive number of metres, "
                           f"got {self.cell_size_m!r}")
        takeoff = None if self.takeoff is None else _check_takeoff(self.takeoff, grid, where=f"map {self.name!r}")
        main, sizes = _main_area(grid, takeoff, self.components, where=f"map {self.name!r}")
        unreachable = grid & ~main
        if unreachable.any():
            lost = unreachable & ~transit
            if self.components == "largest":
                grid = main
                transit = transit & main
                interest = np.where(main, interest, 0.0)
            else:  # "exclude": reachable from nowhere the drone starts, so in no metric
                transit = transit | unreachable
                interest = np.where(unreachable, 0.0, interest)
            if lost.any():
                what = "removed from the area" if self.components == "largest" else \
                    "kept as transit cells: in no metric, never a start"
                others = "' or '".join(c for c in COMPONENT_CHOICES if c != self.components)
                main_kind = "the take-off cell's" if self.takeoff is not None else "the largest"
                warnings.warn(
                    f"map {self.name!r}: the flyable cells form {len(sizes)} areas that 8-neighbour moves do not "
                    f"join (sizes {_sizes_text(sizes)}); the {int(lost.sum())} cells outside {main_kind} area "
                    f"({int(main.sum())} cells) are {what} (components={self.components!r}); join the areas "
                    f"with connector cells, or choose components '{others}' (`gridmap --components`)",
                    MapWarning, stacklevel=4)
        if takeoff is None:
            takeoff = default_takeoff(main)
        object.__setattr__(self, "unreachable", _readonly(unreachable))
        object.__setattr__(self, "area_sizes", tuple(sorted((int(v) for v in sizes), reverse=True)))
        object.__setattr__(self, "grid", _readonly(grid))
        object.__setattr__(self, "interest", _readonly(interest))
        object.__setattr__(self, "transit", _readonly(transit))
        object.__setattr__(self, "takeoff", takeoff)
        object.__setattr__(self, "cell_size_m", float(self.cell_size_m))
        if self.folder is not None:
            object.__setattr__(self, "folder", Path(self.folder))

    def __reduce__(self):
        # Rebuild through __init__ so that a copy or an unpickled map is validated and read-only too.
        return (type(self), (self.name, self.grid, self.interest, self.transit, self.cell_size_m,
                             self.takeoff, self.metadata, self.folder, self.components))

    # ---- views -------------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (rows, columns) of the grid."""
        return self.grid.shape  # type: ignore[return-value]

    @property
    def n_flyable(self) -> int:
        """Number of flyable cells, transit cells included."""
        return int(self.grid.sum())

    @property
    def metric_mask(self) -> np.ndarray:
        """bool (H, W): the cells that count in the metrics (flyable and not transit)."""
        return self.grid & ~self.transit

    @property
    def connector_cells(self) -> list[tuple[int, int]]:
        """Cells the gridmap pipeline classed as connectors (thesis 5.5 workaround), from metadata."""
        return [tuple(map(int, rc)) for rc in self.metadata.get("connector_cells", [])]

    def relevance(self, kind: Relevance = "interest") -> np.ndarray:
        """The absolute interest R_abs0 the environment uses, a fresh float64 (H, W) array.

        ``"interest"``: the map's non-homogeneous R_abs0 (thesis 5.2, 5.5).
        ``"homogeneous"``: 255 on every flyable non-transit cell, 0 elsewhere (thesis 5.1).
        """
        if kind == "interest":
            return np.array(self.interest, dtype=np.float64)
        if kind == "homogeneous":
            return np.where(self.metric_mask, MAX_INTEREST, 0.0)
        raise MapError(f"unknown relevance {kind!r}; use 'interest' or 'homogeneous'")

    def cell_center_latlon(self, row: int, col: int) -> tuple[float, float]:
        """(lat, lon) in degrees (WGS 84) of a cell centre: :func:`cell_centres_lonlat`."""
        lon, lat = cell_centres_lonlat(self, [row], [col])
        return float(lat[0]), float(lon[0])

    def __repr__(self) -> str:
        return (f"PatrolMap(name={self.name!r}, shape={self.shape}, n_flyable={self.n_flyable}, "
                f"transit={int(self.transit.sum())}, cell_size_m={self.cell_size_m}, "
                f"takeoff={self.takeoff})")

    # ---- constructors ------------------------------------------------------------------------

    @classmethod
    def from_arrays(cls, grid, interest=None, *, name: str = "custom",
                    takeoff: tuple[int, int] | None = None, transit=None,
                    cell_size_m: float = 500.0, metadata: dict | None = None,
                    components: Components = "exclude") -> "PatrolMap":
        """A map from arrays.

        ``grid``: (H, W) of 0/1 or bool, 1 = flyable. ``interest``: R_abs0 in 0..255, 0 outside the
        area; None gives the homogeneous 255 on every flyable cell. ``transit``: bool mask of
        flyable cells that count in no metric; their interest is set to 0. ``takeoff``: (row, col)
        of a flyable cell; None gives :func:`default_takeoff` of the main area. ``components``:
        what to do with cells the main area does not reach (module docstring, "Reachability").
        """
        grid = np.asarray(grid)
        if grid.ndim != 2 or grid.size == 0:
            raise MapError(f"map {name!r}: the grid must be a non-empty 2-D array, got shape {grid.shape}")
        if grid.dtype != bool:
            if not np.isin(grid, (0, 1)).all():
                raise MapError(f"map {name!r}: the grid must hold 0 (outside) and 1 (flyable) only")
            grid = grid.astype(bool)
        if interest is None:
            interest = np.where(grid, MAX_INTEREST, 0.0)
        interest = np.array(interest, dtype=np.float64)
        if transit is None:
            transit = np.zeros(grid.shape, dtype=bool)
        transit = np.asarray(transit, dtype=bool)
        if interest.shape == grid.shape and transit.shape == grid.shape:
            interest[transit] = 0.0
        return cls(name=name, grid=grid, interest=interest, transit=transit,
                   cell_size_m=cell_size_m, takeoff=takeoff, metadata=dict(metadata or {}),
                   components=components)

    @classmethod
    def from_folder(cls, path: str | os.PathLike, *, connectors: Connectors = "interest",
                    components: Components | None = None) -> "PatrolMap":
        """Read a map folder (``grid.csv``, ``metadata.json``, optional ``interest.csv``).

        ``connectors``: ``"interest"`` keeps the pipeline's connector cells as low-interest
        flyable cells (thesis 5.5 workaround); ``"transit"`` makes them transit cells.
        ``components``: cells the main area does not reach (module docstring); None takes the
        folder's ``"components"`` metadata, else ``"exclude"``.
        """
        folder = Path(path)
        if not folder.is_dir():
            raise MapError(f"no map folder at {folder}; give a map name ({', '.join(list_maps()) or 'none found'}) "
                           f"or a folder holding grid.csv and metadata.json")
        meta_path = folder / METADATA_FILE
        if not meta_path.is_file():
            raise MapError(f"map folder {folder} has no {METADATA_FILE}; write one with at least "
                           f'{{"cell_size_m": 500}} or make the folder with `etnapatrol gridmap`')
        try:
            metadata = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise MapError(f"cannot read {meta_path}: {exc}; it must be a JSON object") from exc
        if not isinstance(metadata, dict):
            raise MapError(f"{meta_path} must hold a JSON object, not {type(metadata).__name__}")
        grid_path = folder / GRID_FILE
        grid = read_csv_matrix(grid_path, what="grid")
        if not np.isin(grid, (0, 1)).all():
            r, c = np.argwhere(~np.isin(grid, (0, 1)))[0]
            raise MapError(f"grid file {grid_path}: line {r + 1}, column {c + 1} holds {grid[r, c]:g}; "
                           f"the grid holds 0 (outside) and 1 (flyable) only")
        grid = grid.astype(bool)
        if not grid.any():
            raise MapError(f"grid file {grid_path} has no flyable cell (no 1); mark the area of interest with 1")
        interest_path = folder / INTEREST_FILE
        if interest_path.exists():
            interest = read_csv_matrix(interest_path, what="interest")
            if interest.shape != grid.shape:
                raise MapError(f"interest file {interest_path} is {interest.shape[0]} x {interest.shape[1]}, "
                               f"the grid {grid_path} is {grid.shape[0]} x {grid.shape[1]}; they must match")
            _check_interest(interest, grid, where=f"interest file {interest_path}")
        else:
            interest = np.where(grid, MAX_INTEREST, 0.0)
        name = str(metadata.get("name") or folder.name)
        cell_size = metadata.get("cell_size_m", None)
        if not isinstance(cell_size, (int, float)) or isinstance(cell_size, bool) or not cell_size > 0:
            raise MapError(f"{meta_path}: 'cell_size_m' must be a positive number of metres, got {cell_size!r}")
        transit = np.zeros(grid.shape, dtype=bool)
        connector_cells = metadata.get("connector_cells", [])
        if connectors == "transit":
            for rc in connector_cells:
                transit[int(rc[0]), int(rc[1])] = True
            interest = np.where(transit, 0.0, interest)
        elif connectors != "interest":
            raise MapError(f"unknown connectors option {connectors!r}; use 'interest' (thesis 5.5: "
                           f"low-interest cells) or 'transit' (flyable cells that count in no metric)")
        takeoff = metadata.get("takeoff")
        if takeoff is not None:
            takeoff = _check_takeoff(takeoff, grid, where=f"{meta_path} 'takeoff'")
        if components is None:
            components = metadata.get("components", "exclude")
            if components not in COMPONENT_CHOICES:
                raise MapError(f"{meta_path}: 'components' is {components!r}; use one of "
                               f"{', '.join(COMPONENT_CHOICES)}")
        return cls(name=name, grid=grid, interest=interest, transit=transit,
                   cell_size_m=float(cell_size), takeoff=takeoff, metadata=metadata, folder=folder,
                   components=components)

    def save(self, folder: str | os.PathLike) -> Path:
        """Write this map as a folder (grid.csv, interest.csv, metadata.json); returns the folder.

        Interest is written rounded to integers; transit cells are written as connector cells,
        except the unreachable ones (``components="exclude"``), which read back as unreachable again.
        """
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_csv_matrix(folder / GRID_FILE, self.grid.astype(int))
        write_csv_matrix(folder / INTEREST_FILE, np.rint(self.interest).astype(int))
        meta = dict(self.metadata)
        meta.update(name=self.name, cell_size_m=self.cell_size_m, shape=list(self.shape),
                    takeoff=list(self.takeoff), components=self.components)
        if (self.transit & ~self.unreachable).any():
            meta["connector_cells"] = [[int(r), int(c)] for r, c in np.argwhere(self.transit & ~self.unreachable)]
        (folder / METADATA_FILE).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
        return folder


def _check_interest(interest: np.ndarray, grid: np.ndarray, *, where: str) -> None:
    if not np.isfinite(interest).all():
        raise MapError(f"{where}: interest must be finite numbers in 0..255")
    bad = (interest < 0) | (interest > MAX_INTEREST)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MapError(f"{where}: interest {interest[r, c]:g} at line {r + 1}, column {c + 1} (cell ({r}, {c})) "
                       f"is outside 0..255; rescale the interest to 0..255")
    outside = (interest != 0) & ~grid
    if outside.any():
        r, c = np.argwhere(outside)[0]
        raise MapError(f"{where}: interest {interest[r, c]:g} at line {r + 1}, column {c + 1} (cell ({r}, {c})) "
                       f"lies outside the area (the grid is 0 there); interest must be 0 outside the area")


def _check_takeoff(takeoff, grid: np.ndarray, *, where: str) -> tuple[int, int]:
    try:
        row, col = (int(v) for v in takeoff)
        if (row, col) != tuple(takeoff):
            raise ValueError
    except (TypeError, ValueError):
        raise MapError(f"{where}: the take-off cell must be two integers (row, col), got {takeoff!r}") from None
    h, w = grid.shape
    if not (0 <= row < h and 0 <= col < w):
        raise MapError(f"{where}: take-off cell ({row}, {col}) is off the grid of {h} rows x {w} columns; "
                       f"rows are 0..{h - 1}, columns 0..{w - 1}")
    if not grid[row, col]:
        near = _nearest_flyable(grid, row, col)
        raise MapError(f"{where}: take-off cell ({row}, {col}) is not on the area (not flyable); "
                       f"the nearest flyable cell is {near}")
    return row, col


def _nearest_flyable(grid: np.ndarray, row: float, col: float) -> tuple[int, int]:
    rows, cols = np.nonzero(grid)
    best = int(np.argmin((rows - row) ** 2 + (cols - col) ** 2))
    return int(rows[best]), int(cols[best])


# --------------------------------------------------------------------------------------------
# Geography
# --------------------------------------------------------------------------------------------


#: How a map's grid lies on the Earth (``metadata["anchor"]["frame"]``), see :func:`map_frame`.
FRAMES = ("local", "utm")


def map_frame(patrol_map: PatrolMap):
    """The map's grid on the Earth: (transformer, crs, east0, north0).

    The anchor (``metadata["anchor"]``: WGS 84 ``lat``, ``lon`` of the NW corner of cell (0, 0))
    and its ``frame`` say where the grid lies. Cell (r, c) spans easting east0 + c x cell_size ..
    east0 + (c + 1) x cell_size and northing north0 - (r + 1) x cell_size .. north0 - r x cell_size
    in the frame's projected metres:

    - ``"local"`` (default, what the gridmap pipeline's metadata describes: "north-up, metres on a
      local plane at the anchor"): a transverse Mercator projection centred on the anchor (scale 1
      there), so the grid is true-north-up and its metres are ground metres near the map;
    - ``"utm"``: the UTM zone pyproj's database gives for the anchor (a grid drawn on a UTM map
      sheet); its north is grid north, which turns from true north away from the zone's meridian
      (0.56 degrees at the Alps map's 9.77 E, about 60 m over its 7.8 km).

    ``transformer`` maps (easting, northing) to (lon, lat), and back with ``direction="INVERSE"``.
    """
    anchor = patrol_map.metadata.get("anchor")
    if not anchor or "lat" not in anchor or "lon" not in anchor:
        raise MapError(f"map {patrol_map.name!r} has no geographic anchor in its metadata; make the map with "
                       f"`etnapatrol gridmap ... --anchor LAT,LON` (the NW corner of the map frame) or add "
                       f'"anchor": {{"lat": ..., "lon": ...}} to its metadata.json')
    lat0, lon0 = float(anchor["lat"]), float(anchor["lon"])
    frame = anchor.get("frame", "local")
    if frame not in FRAMES:
        raise MapError(f"map {patrol_map.name!r}: anchor frame {frame!r} is unknown; use one of {', '.join(FRAMES)} "
                       f"(`gridmap --frame`)")
    if not (-80.0 <= lat0 <= 84.0 and -180.0 <= lon0 <= 180.0):
        raise MapError(f"map {patrol_map.name!r}: anchor ({lat0}, {lon0}) is not a latitude in -80..84 and a "
                       f"longitude in -180..180; check --anchor LAT,LON")
    from pyproj import CRS, Transformer

    if frame == "local":
        crs = CRS.from_proj4(f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k_0=1 +x_0=0 +y_0=0 "
                             f"+datum=WGS84 +units=m +no_defs")
    else:
        from pyproj.aoi import AreaOfInterest
        from pyproj.database import query_utm_crs_info

        zones = query_utm_crs_info(datum_name="WGS 84",
                                   area_of_interest=AreaOfInterest(lon0, lat0, lon0, lat0))
        crs = CRS.from_epsg(int(zones[0].code))
    transformer = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    east0, north0 = transformer.transform(lon0, lat0, direction="INVERSE")
    return transformer, crs, float(east0), float(north0)


def cell_centres_lonlat(patrol_map: PatrolMap, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) arrays in degrees (WGS 84) of the centres of cells (rows[i], cols[i]) (see
    :func:`map_frame`); raises :class:`MapError` naming ``gridmap --anchor`` for a map without an
    anchor."""
    transformer, _crs, east0, north0 = map_frame(patrol_map)
    rows = np.asarray(rows, dtype=np.float64)
    cols = np.asarray(cols, dtype=np.float64)
    size = patrol_map.cell_size_m
    lon, lat = transformer.transform(east0 + (cols + 0.5) * size, north0 - (rows + 0.5) * size)
    return np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)


def lonlat_to_cell(patrol_map: PatrolMap, lon, lat) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`cell_centres_lonlat`: fractional (row, col) of points, where a cell
    centre is at whole numbers."""
    transformer, _crs, east0, north0 = map_frame(patrol_map)
    east, north = transformer.transform(np.asarray(lon, np.float64), np.asarray(lat, np.float64),
                                        direction="INVERSE")
    size = patrol_map.cell_size_m
    return (north0 - np.asarray(north)) / size - 0.5, (np.asarray(east) - east0) / size - 0.5


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """(metres per degree of latitude, metres per degree of longitude) at a latitude (WGS84 series)."""
    phi = math.radians(lat_deg)
    m_lat = 111132.92 - 559.82 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    m_lon = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi)
    return m_lat, m_lon


def metres_to_latlon(lat0: float, lon0: float, east_m: float, south_m: float) -> tuple[float, float]:
    """(lat, lon) of a point east_m east and south_m south of (lat0, lon0), local equirectangular."""
    m_lat, m_lon = metres_per_degree(lat0)
    return lat0 - south_m / m_lat, lon0 + east_m / m_lon


def latlon_to_metres(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """(east_m, south_m) of (lat, lon) from the anchor (lat0, lon0), local equirectangular."""
    m_lat, m_lon = metres_per_degree(lat0)
    return (lon - lon0) * m_lon, (lat0 - lat) * m_lat


# --------------------------------------------------------------------------------------------
# Named maps
# --------------------------------------------------------------------------------------------


def maps_dir() -> Path:
    """The folder of named maps: ``$ETNAPATROL_MAPS`` if set, else the repository's ``maps/``.

    (For an installed, non-editable package without the repository, ``etnapatrol/data/maps`` is
    used when it exists.)
    """
    env = os.environ.get(MAPS_ENV_VAR)
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]  # src/etnapatrol
    repo_maps = package.parents[1] / "maps"
    packaged = package / "data" / "maps"
    if not repo_maps.is_dir() and packaged.is_dir():
        return packaged
    return repo_maps


def list_maps() -> list[str]:
    """Names of the maps in :func:`maps_dir` (sub-folders holding a grid.csv), sorted."""
    root = maps_dir()
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / GRID_FILE).is_file())


def load_map(spec: "str | os.PathLike | PatrolMap", *, connectors: Connectors = "interest",
             components: Components | None = None) -> PatrolMap:
    """A :class:`PatrolMap` from a map name under :func:`maps_dir`, a map folder, or a PatrolMap.

    ``connectors="transit"`` turns the map's connector cells (thesis 5.5 workaround, listed in its
    metadata) into transit cells: flyable, R_abs0 = 0, counted in no metric. ``components``: what
    to do with cells the main area does not reach (module docstring, "Reachability"); None takes
    the folder's metadata, else ``"exclude"``.
    A PatrolMap is returned as it is (``connectors`` and ``components`` must then be left at
    their defaults).
    """
    if isinstance(spec, PatrolMap):
        if connectors != "interest" or components is not None:
            raise MapError("connectors= and components= apply when reading a map folder; build the PatrolMap "
                           "with transit= and components= instead")
        return spec
    if not isinstance(spec, (str, os.PathLike)):
        raise MapError(f"a map is a name, a folder path or a PatrolMap, not {type(spec).__name__}")
    text = os.fspath(spec)
    path = Path(text)
    looks_like_path = isinstance(spec, os.PathLike) or os.sep in text or "/" in text or text.startswith(".")
    if path.is_dir() and (looks_like_path or not (maps_dir() / text).is_dir()):
        return PatrolMap.from_folder(path, connectors=connectors, components=components)
    if looks_like_path:
        raise MapError(f"no map folder at {text}; give an existing folder holding grid.csv and "
                       f"metadata.json, or a map name ({', '.join(list_maps()) or 'none found'})")
    folder = maps_dir() / text
    if not (folder / GRID_FILE).is_file():
        known = list_maps()
        raise MapError(f"unknown map {text!r}; known maps: {', '.join(known) if known else 'none'} "
                       f"(in {maps_dir()}); or give the path of a map folder")
    return PatrolMap.from_folder(folder, connectors=connectors, components=components)
