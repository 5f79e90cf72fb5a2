"""The gridmap pipeline: from a map image to a patrol grid (thesis 4.1.1, eq. 4.1; SPEC §1).

Steps, in OpenCV:

1. read the image (BGR) and crop it to the map frame ``roi`` (default: the whole image);
2. convert BGR -> HSV (OpenCV scales: H in 0..179, S and V in 0..255);
3. ``cv2.inRange`` with one or several HSV ranges (their union is the area of interest);
4. ``cv2.medianBlur`` with an odd kernel to fill the gaps that noise, labels and thin lines leave;
5. cells (eq. 4.1): grid width = ceil(map width in m / cell size in m), grid height likewise.
   Cell (r, c) covers metres [c*cell, (c+1)*cell) x [r*cell, (r+1)*cell) from the NW corner;
   in pixels its edges are those metres divided by the pixel size, rounded half up. A cell is
   flyable when the share of area pixels in it reaches ``fill_threshold`` (default 0.5). The
   share is taken over the cell's whole nominal area, so the part of a last, partial row or
   column that lies beyond the image counts as outside the area.

Interest (R_abs0, 0..255, 0 outside the area) comes from one of

- colour classes (the Alps' avalanche-danger colours): a list of :class:`InterestClass`, each an
  HSV range and a level. Each class mask is median-filtered like the area mask; a flyable cell
  takes the level of the class with the most pixels in it (``interest_aggregation="majority"``,
  ties to the higher level) or of the highest-level class with any pixel in it (``"max"``). A
  flyable cell with no class pixel takes ``unclassified_level`` (default: the lowest class level).
  Cells whose class is a ``connector`` class are listed in the metadata as connector cells
  (thesis 5.5 workaround; ``load_map(..., connectors="transit")`` makes them transit cells);
- point and line features (the Etna craters and infrastructure): a list of
  :class:`InterestFeature`, each an HSV range, a weight w_k and a decay length L_k. With
  d_k(cell) the distance in metres from the cell centre to the nearest pixel of feature k::

      score(cell) = max_k  w_k * exp(-d_k(cell) / L_k)          (in 0..1)
      R_abs0(cell) = levels[min(floor(score * n_levels), n_levels - 1)]

  with ``interest_levels`` = (64, 128, 191, 255) by default, on flyable cells only;
- neither: the homogeneous map, 255 on every flyable cell.

:func:`make_map` writes a map folder (``grid.csv``, ``interest.csv``, ``metadata.json`` with every
parameter, a copy of the source image and ``preview.png``); :func:`remake_map` runs the pipeline
again from a folder's own metadata, which is how the tests prove that the committed CSVs are
exactly what the pipeline makes from the committed images.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import cv2
import numpy as np

from .maps import (
    FRAMES, GRID_FILE, INTEREST_FILE, METADATA_FILE, MapError, MapWarning, PatrolMap, _check_takeoff,
    _nearest_flyable, default_takeoff, flyable_components, latlon_to_metres, write_csv_matrix,
)

__all__ = [
    "main_colours",
    "HSVRange",
    "InterestClass",
    "InterestFeature",
    "GridmapResult",
    "DEFAULT_INTEREST_LEVELS",
    "read_image",
    "hsv_mask",
    "grid_shape",
    "cell_edges",
    "cell_fractions",
    "compute_gridmap",
    "make_map",
    "remake_map",
    "draw_preview",
    "draw_map",
]

HSVTriple = tuple[int, int, int]
HSVRange = tuple[HSVTriple, HSVTriple]
"""An inclusive (lower, upper) pair of OpenCV HSV triples: H in 0..179, S and V in 0..255."""

#: Quantised interest levels of the feature formula (four levels of an 8-bit interest).
DEFAULT_INTEREST_LEVELS: tuple[int, ...] = (64, 128, 191, 255)

_HSV_MAX = (179, 255, 255)


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


def parse_hsv_ranges(ranges: Any, *, what: str = "hsv_ranges") -> tuple[HSVRange, ...]:
    """Normalise one (lower, upper) pair or a list of pairs of HSV triples, with checks."""
    def is_triple(x: Any) -> bool:
        return isinstance(x, (tuple, list, np.ndarray)) and len(x) == 3 and all(
            isinstance(v, (int, np.integer)) for v in x)

    if isinstance(ranges, (tuple, list)) and len(ranges) == 2 and all(is_triple(x) for x in ranges):
        ranges = [ranges]  # a single (lower, upper) pair
    out = []
    try:
        for lower, upper in ranges:
            lo = tuple(int(v) for v in lower)
            hi = tuple(int(v) for v in upper)
            if len(lo) != 3 or len(hi) != 3:
                raise ValueError
            out.append((lo, hi))
    except (TypeError, ValueError):
        raise MapError(f"{what} must be (lower, upper) pairs of H,S,V triples, e.g. "
                       f"((0, 120, 120), (15, 255, 255)); got {ranges!r}") from None
    if not out:
        raise MapError(f"{what} is empty; give at least one (lower, upper) HSV range")
    for lo, hi in out:
        for channel, a, b, top in zip("HSV", lo, hi, _HSV_MAX):
            if not (0 <= a <= top and 0 <= b <= top):
                raise MapError(f"{what}: {channel} bounds {a}..{b} are outside 0..{top} (OpenCV HSV: "
                               f"H 0..179, S and V 0..255)")
            if a > b:
                raise MapError(f"{what}: lower {channel} {a} is above upper {channel} {b}; for a red hue "
                               f"that wraps around 0/179 give two ranges, e.g. H 170..179 and 0..10")
    return tuple(out)


@dataclass(frozen=True)
class InterestClass:
    """A colour class of the map image and the interest level of its cells (Alps, thesis 5.5)."""

    label: str
    """Name of the class, e.g. "danger 3 (considerable)"."""
    level: int
    """Interest R_abs0 in 0..255 of the cells of this class."""
    hsv_ranges: tuple[HSVRange, ...]
    """HSV ranges that select the class' pixels."""
    connector: bool = False
    """True for the cells that join a disconnected area to the rest (thesis 5.5 workaround)."""

    def __post_init__(self) -> None:
        ranges = parse_hsv_ranges(self.hsv_ranges, what=f"interest class {self.label!r}")
        object.__setattr__(self, "hsv_ranges", ranges)
        if not (isinstance(self.level, (int, np.integer)) and 0 <= int(self.level) <= 255):
            raise MapError(f"interest class {self.label!r}: level must be an integer in 0..255, got {self.level!r}")
        object.__setattr__(self, "level", int(self.level))


@dataclass(frozen=True)
class InterestFeature:
    """A point or line feature drawn on the image whose nearness raises the interest (Etna).

    Contributes ``weight * exp(-d / length_m)`` to a cell's score, d = distance in metres from the
    cell centre to the nearest pixel of the feature.
    """

    label: str
    """Name of the feature kind, e.g. "summit craters"."""
    hsv_ranges: tuple[HSVRange, ...]
    """HSV ranges that select the feature's marker pixels."""
    weight: float = 1.0
    """w_k in 0..1: the score right at the feature."""
    length_m: float = 1000.0
    """L_k: decay length in metres (the score falls by 1/e every L_k)."""

    def __post_init__(self) -> None:
        ranges = parse_hsv_ranges(self.hsv_ranges, what=f"interest feature {self.label!r}")
        object.__setattr__(self, "hsv_ranges", ranges)
        if not (0 < float(self.weight) <= 1):
            raise MapError(f"interest feature {self.label!r}: weight must be in (0, 1], got {self.weight!r}")
        if not (float(self.length_m) > 0):
            raise MapError(f"interest feature {self.label!r}: length_m must be positive, got {self.length_m!r}")


def _as_class(c: Any) -> InterestClass:
    if isinstance(c, InterestClass):
        return c
    if isinstance(c, dict):
        return InterestClass(**c)
    try:
        ranges, level = c
    except (TypeError, ValueError):
        raise MapError(f"an interest class is an InterestClass, a dict or a (hsv_ranges, level) pair; "
                       f"got {c!r}") from None
    return InterestClass(label=f"level {level}", level=level, hsv_ranges=ranges)


def _as_feature(f: Any) -> InterestFeature:
    if isinstance(f, InterestFeature):
        return f
    if isinstance(f, dict):
        return InterestFeature(**f)
    raise MapError(f"an interest feature is an InterestFeature or a dict of its fields; got {f!r}")


def _jsonable(obj: Any) -> Any:
    """Tuples to lists, recursively, so that metadata round-trips through JSON."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def dump_json(obj: Any) -> str:
    """JSON with an indent of 2, but lists of numbers kept on one line (readable metadata)."""
    text = json.dumps(_jsonable(obj), indent=2, ensure_ascii=False)
    number_list = re.compile(r"\[\s*((?:-?[\d.eE+-]+|null)(?:,\s*(?:-?[\d.eE+-]+|null))*)\s*\]")
    return number_list.sub(lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text) + "\n"


# --------------------------------------------------------------------------------------------
# Pipeline steps
# --------------------------------------------------------------------------------------------


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a BGR uint8 array (H, W, 3); :class:`MapError` if it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise MapError(f"map image {path} does not exist; give the path of a PNG or JPEG file")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise MapError(f"cannot read map image {path}: OpenCV does not recognise it as an image; "
                       f"give a PNG, JPEG, BMP or TIFF file")
    return image


def main_colours(image_bgr: np.ndarray, k: int = 6, max_pixels: int = 40_000) -> list[dict[str, Any]]:
    """The ``k`` main colours of an image, to choose ``--hsv-lower``/``--hsv-upper`` from:
    k-means (OpenCV, k-means++ seeding, a fixed seed) over at most ``max_pixels`` pixels taken
    at an even stride. Returns, largest share first, dicts with ``bgr`` and ``hsv`` (OpenCV
    HSV: H 0..179, S and V 0..255) of the cluster's centre and ``share``, its share of the pixels.
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= 32:
        raise MapError(f"--pick {k!r}: give a number of colours from 1 to 32")
    pixels = np.asarray(image_bgr, dtype=np.uint8).reshape(-1, 3)
    pixels = pixels[:: max(1, len(pixels) // max_pixels)].astype(np.float32)
    k = int(min(k, len(np.unique(pixels, axis=0))))
    cv2.setRNGSeed(0)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.5)
    _compactness, labels, centres = cv2.kmeans(pixels, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    counts = np.bincount(labels.ravel(), minlength=k)
    bgr = np.clip(np.rint(centres), 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(bgr[None], cv2.COLOR_BGR2HSV)[0]
    order = np.argsort(-counts, kind="stable")
    return [{"bgr": tuple(int(v) for v in bgr[i]), "hsv": tuple(int(v) for v in hsv[i]),
             "share": float(counts[i] / counts.sum())} for i in order if counts[i]]


def hsv_mask(image_bgr: np.ndarray, hsv_ranges: Any, median_ksize: int = 5) -> np.ndarray:
    """uint8 mask (0 or 255) of the pixels inside any of the HSV ranges, median-filtered."""
    ranges = parse_hsv_ranges(hsv_ranges)
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    mask = np.zeros(hsv.shape[:2], dtype=np.uint8)
    for lo, hi in ranges:
        mask |= cv2.inRange(hsv, np.array(lo, dtype=np.uint8), np.array(hi, dtype=np.uint8))
    if median_ksize > 1:
        mask = cv2.medianBlur(mask, median_ksize)
    return mask


def grid_shape(map_width_m: float, map_height_m: float, cell_size_m: float) -> tuple[int, int]:
    """(rows, columns) of the grid, thesis eq. 4.1: ceil(extent in m / cell size in m).

    The ratio is rounded to 9 decimals first, so that 1.1 km / 100 m gives 11 and not 12.
    """
    for label, v in (("map width", map_width_m), ("map height", map_height_m), ("cell size", cell_size_m)):
        if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v > 0):
            raise MapError(f"{label} must be a positive number of metres, got {v!r}")
    cols = math.ceil(round(map_width_m / cell_size_m, 9))
    rows = math.ceil(round(map_height_m / cell_size_m, 9))
    return rows, cols


def cell_edges(n_cells: int, cell_px: float) -> np.ndarray:
    """Pixel edges of n cells of cell_px pixels each: round-half-up of k * cell_px, k = 0..n."""
    return np.floor(np.arange(n_cells + 1) * cell_px + 0.5).astype(np.int64)


def cell_fractions(mask: np.ndarray, row_edges: np.ndarray, col_edges: np.ndarray) -> np.ndarray:
    """Share of non-zero mask pixels in each cell, over the cell's nominal pixel area.

    Edges beyond the image are clipped for counting but not for the area, so pixels of a partial
    cell that lie beyond the image count as zero.
    """
    h, w = mask.shape
    integral = cv2.integral((mask > 0).astype(np.uint8))  # (h+1, w+1), int32 sums
    y = np.clip(row_edges, 0, h)
    x = np.clip(col_edges, 0, w)
    counts = (integral[y[1:, None], x[None, 1:]] - integral[y[:-1, None], x[None, 1:]]
              - integral[y[1:, None], x[None, :-1]] + integral[y[:-1, None], x[None, :-1]])
    area = np.diff(row_edges)[:, None] * np.diff(col_edges)[None, :]
    return counts / np.maximum(area, 1)


@dataclass
class GridmapResult:
    """Everything the pipeline computed, for tests and previews (no I/O)."""

    grid: np.ndarray
    """bool (H, W) flyable cells."""
    interest: np.ndarray
    """int (H, W) R_abs0 in 0..255, 0 outside the area."""
    connectors: np.ndarray
    """bool (H, W) flyable cells of a connector class."""
    fill: np.ndarray
    """float (H, W) share of area pixels in each cell."""
    mask: np.ndarray
    """uint8 (h, w) area mask of the cropped image after the median filter."""
    image: np.ndarray
    """BGR (h, w, 3) the cropped image."""
    row_edges: np.ndarray
    col_edges: np.ndarray
    metres_per_pixel: tuple[float, float]
    """(x, y) metres per pixel."""
    extent_m: tuple[float, float]
    """(width, height) of the map frame in metres."""
    score: np.ndarray | None = None
    """float (H, W) feature score in 0..1 when the interest comes from features."""
    feature_distance_m: dict[str, np.ndarray] = field(default_factory=dict)
    """feature label -> (H, W) distance in metres from each cell centre to the feature."""


def _crop(image: np.ndarray, roi: Sequence[int] | None) -> np.ndarray:
    if roi is None:
        return image
    try:
        x0, y0, x1, y1 = (int(v) for v in roi)
    except (TypeError, ValueError):
        raise MapError(f"roi must be four pixel coordinates x0, y0, x1, y1 of the map frame; got {roi!r}") from None
    h, w = image.shape[:2]
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise MapError(f"roi {x0},{y0},{x1},{y1} is not inside the {w} x {h} pixel image; "
                       f"give 0 <= x0 < x1 <= {w} and 0 <= y0 < y1 <= {h}")
    return image[y0:y1, x0:x1]


def _extent(w_px: int, h_px: int, map_width_m, map_height_m, metres_per_pixel) -> tuple[float, float]:
    if metres_per_pixel is not None:
        if map_width_m is not None or map_height_m is not None:
            raise MapError("give either metres_per_pixel or map_width_m and map_height_m, not both")
        if not (isinstance(metres_per_pixel, (int, float)) and metres_per_pixel > 0):
            raise MapError(f"metres_per_pixel must be a positive number, got {metres_per_pixel!r}")
        return w_px * float(metres_per_pixel), h_px * float(metres_per_pixel)
    if map_width_m is None or map_height_m is None:
        raise MapError("give the map's size in metres: map_width_m and map_height_m (CLI: --width-m and "
                       "--height-m), or metres_per_pixel (--metres-per-pixel)")
    return float(map_width_m), float(map_height_m)


def _dominant_colours(image_bgr: np.ndarray, k: int = 4) -> str:
    """A short text of the image's most frequent HSV colours, to help fix thresholds."""
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.int64)
    q = hsv // np.array([10, 32, 32])
    keys, counts = np.unique(q[:, 0] * 10000 + q[:, 1] * 100 + q[:, 2], return_counts=True)
    parts = []
    for key in keys[np.argsort(-counts)][:k]:
        sel = (q[:, 0] * 10000 + q[:, 1] * 100 + q[:, 2]) == key
        h, s, v = np.median(hsv[sel], axis=0).astype(int)
        parts.append(f"({h},{s},{v}) {sel.mean():.0%}")
    return ", ".join(parts)


def compute_gridmap(image_bgr: np.ndarray, *, cell_size_m: float, hsv_ranges: Any,
                    map_width_m: float | None = None, map_height_m: float | None = None,
                    metres_per_pixel: float | None = None,
                    interest_classes: Iterable[Any] | None = None,
                    interest_features: Iterable[Any] | None = None,
                    interest_levels: Sequence[int] = DEFAULT_INTEREST_LEVELS,
                    interest_aggregation: str = "majority",
                    unclassified_level: int | None = None,
                    fill_threshold: float = 0.5, median_ksize: int = 5,
                    roi: Sequence[int] | None = None, source: str = "the image") -> GridmapResult:
    """Run the pipeline on a BGR image in memory (thesis 4.1.1, eq. 4.1); see the module docstring."""
    if not (isinstance(fill_threshold, (int, float)) and 0 < fill_threshold <= 1):
        raise MapError(f"fill_threshold must be in (0, 1] (share of a cell's pixels), got {fill_threshold!r}")
    if not (isinstance(median_ksize, (int, np.integer)) and median_ksize >= 1 and median_ksize % 2 == 1):
        raise MapError(f"median_ksize must be an odd integer >= 1 (1 = no median filter), got {median_ksize!r}")
    if interest_aggregation not in ("majority", "max"):
        raise MapError(f"interest_aggregation must be 'majority' or 'max', got {interest_aggregation!r}")
    ranges = parse_hsv_ranges(hsv_ranges)
    image = _crop(np.ascontiguousarray(image_bgr), roi)
    h_px, w_px = image.shape[:2]
    width_m, height_m = _extent(w_px, h_px, map_width_m, map_height_m, metres_per_pixel)
    rows, cols = grid_shape(width_m, height_m, cell_size_m)
    mpp_x, mpp_y = width_m / w_px, height_m / h_px
    row_edges = cell_edges(rows, cell_size_m / mpp_y)
    col_edges = cell_edges(cols, cell_size_m / mpp_x)

    mask = hsv_mask(image, ranges, median_ksize)
    if not mask.any():
        raise MapError(f"the HSV thresholds {_jsonable(ranges)} select no pixel of {source} (after the "
                       f"{median_ksize}x{median_ksize} median filter); its most frequent colours (H,S,V) are "
                       f"{_dominant_colours(image)}: widen the HSV range (CLI: --hsv-lower/--hsv-upper)")
    fill = cell_fractions(mask, row_edges, col_edges)
    grid = fill >= fill_threshold
    if not grid.any():
        raise MapError(f"no cell of {source} is flyable: the largest share of area pixels in a cell is "
                       f"{fill.max():.2f}, below fill_threshold {fill_threshold}; lower the fill threshold "
                       f"(--fill-threshold), use larger cells or widen the HSV thresholds")

    classes = [_as_class(c) for c in interest_classes] if interest_classes else []
    features = [_as_feature(f) for f in interest_features] if interest_features else []
    if classes and features:
        raise MapError("give interest_classes or interest_features, not both")
    connectors = np.zeros_like(grid)
    score = None
    distances: dict[str, np.ndarray] = {}
    if classes:
        # Higher levels first, so that argmax breaks ties toward the higher level.
        order = sorted(range(len(classes)), key=lambda i: -classes[i].level)
        classes = [classes[i] for i in order]
        shares = np.stack([cell_fractions(hsv_mask(image, c.hsv_ranges, median_ksize), row_edges, col_edges)
                           for c in classes])  # (K, H, W) share of each class' pixels in each cell
        present = shares > 0
        if interest_aggregation == "majority":
            chosen = np.argmax(shares, axis=0)
        else:
            chosen = np.argmax(present, axis=0)  # the first (highest-level) class present
        levels = np.array([c.level for c in classes])
        fallback = min(levels) if unclassified_level is None else int(unclassified_level)
        if not 0 <= fallback <= 255:
            raise MapError(f"unclassified_level must be in 0..255, got {unclassified_level!r}")
        interest = np.where(present.any(axis=0), levels[chosen], fallback)
        is_connector = np.array([c.connector for c in classes])
        connectors = grid & present.any(axis=0) & is_connector[chosen]
    elif features:
        levels = [int(v) for v in interest_levels]
        if not levels or any(not 0 <= v <= 255 for v in levels) or levels != sorted(levels):
            raise MapError(f"interest_levels must be increasing integers in 0..255, got {interest_levels!r}")
        # Cell centres and pixel centres in metres from the NW corner.
        cy = (np.arange(rows) + 0.5) * cell_size_m
        cx = (np.arange(cols) + 0.5) * cell_size_m
        centres = np.stack(np.meshgrid(cy, cx, indexing="ij"), axis=-1).reshape(-1, 2)
        score = np.zeros((rows, cols))
        for f in features:
            ys, xs = np.nonzero(hsv_mask(image, f.hsv_ranges, median_ksize))
            if ys.size == 0:
                raise MapError(f"interest feature {f.label!r} selects no pixel of {source}; its most frequent "
                               f"colours (H,S,V) are {_dominant_colours(image)}: fix the feature's HSV range")
            pts = np.stack([(ys + 0.5) * mpp_y, (xs + 0.5) * mpp_x], axis=1)
            d2 = np.full(centres.shape[0], np.inf)
            for start in range(0, pts.shape[0], 4096):
                block = pts[start:start + 4096]
                diff = centres[:, None, :] - block[None, :, :]
                d2 = np.minimum(d2, np.einsum("ijk,ijk->ij", diff, diff).min(axis=1))
            d = np.sqrt(d2).reshape(rows, cols)
            distances[f.label] = d
            score = np.maximum(score, float(f.weight) * np.exp(-d / float(f.length_m)))
        n = len(levels)
        index = np.minimum(np.floor(score * n).astype(int), n - 1)
        interest = np.asarray(levels)[index]
    else:
        interest = np.full(grid.shape, 255)
    interest = np.where(grid, interest, 0).astype(np.int64)
    return GridmapResult(grid=grid, interest=interest, connectors=connectors, fill=fill, mask=mask,
                         image=image, row_edges=row_edges, col_edges=col_edges,
                         metres_per_pixel=(mpp_x, mpp_y), extent_m=(width_m, height_m),
                         score=score, feature_distance_m=distances)


# --------------------------------------------------------------------------------------------
# Map folders
# --------------------------------------------------------------------------------------------

#: Metadata keys that make_map computes (everything else is passed through by remake_map).
_COMPUTED_KEYS = ("name", "cell_size_m", "shape", "n_flyable", "extent_m", "anchor", "takeoff",
                  "takeoff_rule", "components", "places", "connector_cells", "files", "pipeline")


def _place_cell(place: dict, anchor: dict | None, cell_size_m: float, shape) -> tuple[int, int] | None:
    if anchor is None:
        raise MapError(f"place {place.get('name')!r} needs the map's geographic anchor (anchor=(lat, lon) of "
                       f"the NW corner)")
    east, south = latlon_to_metres(anchor["lat"], anchor["lon"], place["lat"], place["lon"])
    r, c = math.floor(south / cell_size_m), math.floor(east / cell_size_m)
    if 0 <= r < shape[0] and 0 <= c < shape[1]:
        return r, c
    return None


def _resolve_takeoff(takeoff, grid, places, anchor, cell_size_m) -> tuple[tuple[int, int], str]:
    if takeoff is None:
        labels, sizes = flyable_components(grid)
        if len(sizes) > 1:  # the default take-off lies in the largest area (maps.py, "Reachability")
            return (default_takeoff(labels == int(np.argmax(sizes)) + 1),
                    "default: the cell nearest the centroid of the largest 8-connected area")
        return default_takeoff(grid), "default: the flyable cell nearest the centroid of the flyable cells"
    if isinstance(takeoff, str):
        by_name = {p["name"]: p for p in places}
        if takeoff not in by_name:
            raise MapError(f"take-off place {takeoff!r} is not among the map's places "
                           f"({', '.join(by_name) or 'none'}); give a place name or a (row, col) cell")
        place = by_name[takeoff]
        east, south = latlon_to_metres(anchor["lat"], anchor["lon"], place["lat"], place["lon"])
        cell = _nearest_flyable(grid, south / cell_size_m - 0.5, east / cell_size_m - 0.5)
        return cell, f"the flyable cell whose centre is nearest to {takeoff!r}"
    return _check_takeoff(takeoff, grid, where="takeoff"), "given"


def make_map(image_path: str | os.PathLike, out_dir: str | os.PathLike, *, cell_size_m: float,
             hsv_ranges: Any, map_width_m: float | None = None, map_height_m: float | None = None,
             metres_per_pixel: float | None = None,
             interest_classes: Iterable[Any] | None = None,
             interest_features: Iterable[Any] | None = None,
             interest_levels: Sequence[int] = DEFAULT_INTEREST_LEVELS,
             interest_aggregation: str = "majority", unclassified_level: int | None = None,
             fill_threshold: float = 0.5, median_ksize: int = 5,
             roi: Sequence[int] | None = None,
             takeoff: tuple[int, int] | str | None = None, name: str | None = None,
             anchor: tuple[float, float] | dict | None = None,
             places: Sequence[dict] | None = None, components: str = "exclude", frame: str | None = None,
             extra_metadata: dict | None = None, preview: bool = True) -> PatrolMap:
    """Make a map folder from an image (thesis 4.1.1) and return the map read back from it.

    ``out_dir`` receives ``grid.csv`` (0/1), ``interest.csv`` (0..255), ``metadata.json`` (every
    parameter below, under ``"pipeline"``, so that :func:`remake_map` reproduces the CSVs), a copy
    of the image as ``source.<ext>`` and, with ``preview=True``, ``preview.png``.

    Parameters: ``cell_size_m`` the cell side; the map frame's size as ``map_width_m`` and
    ``map_height_m`` or as ``metres_per_pixel``; ``hsv_ranges`` one or several (lower, upper)
    OpenCV HSV ranges of the area; ``interest_classes`` or ``interest_features`` (module
    docstring); ``fill_threshold`` the share of area pixels that makes a cell flyable;
    ``median_ksize`` the odd median kernel (1 = none); ``roi`` the (x0, y0, x1, y1) pixel box of
    the map frame in the image (default: the whole image); ``takeoff`` a (row, col), the name of a
    place in ``places`` (the flyable cell nearest it) or None (the flyable cell nearest the
    centroid); ``anchor`` the (lat, lon) of the frame's NW corner (WGS84) and ``frame`` how the grid
    lies on the Earth (``"local"``, the default, or ``"utm"``: :func:`etnapatrol.problem.maps.map_frame`),
    recorded in the anchor; ``places`` dicts with
    ``name``, ``lat``, ``lon`` (and any other keys, e.g. ``kind``); ``components`` what the map
    does with flyable cells its main area cannot reach (:mod:`etnapatrol.problem.maps`, "Reachability"),
    recorded in metadata.json; ``extra_metadata`` more top-level metadata (title, provenance, ...).
    The map is checked before anything is written: a map refused on load leaves no folder.
    """
    image_path = Path(image_path)
    out_dir = Path(out_dir)
    image = read_image(image_path)
    if isinstance(anchor, dict):
        anchor_d = dict(anchor)
    elif anchor is not None:
        lat, lon = anchor
        anchor_d = {"corner": "NW", "lat": float(lat), "lon": float(lon)}
    else:
        anchor_d = None
    if frame is not None:
        if anchor_d is None:
            raise MapError(f"frame={frame!r} places the grid on the Earth from its anchor; give the anchor too "
                           f"(`gridmap --anchor LAT,LON`)")
        if frame not in FRAMES:
            raise MapError(f"unknown frame {frame!r}; use one of {', '.join(FRAMES)}")
        anchor_d["frame"] = frame
    if anchor_d is not None:
        anchor_d.setdefault("corner", "NW")
        if anchor_d.get("frame", "local") == "utm":
            anchor_d.setdefault("crs", "WGS84 (EPSG:4326) latitude/longitude of the grid's NW corner; the grid is "
                                       "laid north-up on the UTM zone of that corner (grid north), rows grow "
                                       "southwards")
        anchor_d.setdefault("crs", "WGS84 (EPSG:4326) latitude/longitude of the grid's NW corner; the grid is "
                                   "north-up, rows grow southwards, and metres are measured on a local "
                                   "equirectangular plane at the anchor")
    classes = [_as_class(c) for c in interest_classes] if interest_classes else None
    features = [_as_feature(f) for f in interest_features] if interest_features else None
    result = compute_gridmap(
        image, cell_size_m=cell_size_m, hsv_ranges=hsv_ranges, map_width_m=map_width_m,
        map_height_m=map_height_m, metres_per_pixel=metres_per_pixel, interest_classes=classes,
        interest_features=features, interest_levels=interest_levels,
        interest_aggregation=interest_aggregation, unclassified_level=unclassified_level,
        fill_threshold=fill_threshold, median_ksize=median_ksize, roi=roi, source=str(image_path))
    places = [dict(p) for p in (places or [])]
    for p in places:
        if not {"name", "lat", "lon"} <= p.keys():
            raise MapError(f"a place needs 'name', 'lat' and 'lon'; got {p!r}")
        cell = _place_cell(p, anchor_d, cell_size_m, result.grid.shape)
        p["cell"] = list(cell) if cell is not None else None
    takeoff_cell, takeoff_rule = _resolve_takeoff(takeoff, result.grid, places, anchor_d, cell_size_m)
    # Refuse an unusable map (no legal move, components="error") before writing anything; the
    # warning about unreachable cells is given once, when the folder is read back below.
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapWarning)
        PatrolMap.from_arrays(result.grid, interest=result.interest, takeoff=takeoff_cell,
                              name=name or out_dir.resolve().name, cell_size_m=cell_size_m,
                              components=components)

    out_dir.mkdir(parents=True, exist_ok=True)
    source_name = "source" + image_path.suffix.lower()
    target = out_dir / source_name
    if not target.exists() or not target.samefile(image_path):
        shutil.copyfile(image_path, target)
    write_csv_matrix(out_dir / GRID_FILE, result.grid.astype(int))
    write_csv_matrix(out_dir / INTEREST_FILE, result.interest)

    pipeline = {
        "source_image": source_name,
        "cell_size_m": cell_size_m,
        "map_width_m": map_width_m, "map_height_m": map_height_m, "metres_per_pixel": metres_per_pixel,
        "roi": list(roi) if roi is not None else None,
        "hsv_ranges": parse_hsv_ranges(hsv_ranges),
        "median_ksize": median_ksize,
        "fill_threshold": fill_threshold,
        "interest_classes": [asdict(c) for c in classes] if classes else None,
        "interest_features": [asdict(f) for f in features] if features else None,
        "interest_levels": list(interest_levels),
        "interest_aggregation": interest_aggregation,
        "unclassified_level": unclassified_level,
        "takeoff": takeoff,
        "anchor": anchor_d,
        "places": [{k: v for k, v in p.items() if k != "cell"} for p in places],
    }
    meta: dict[str, Any] = dict(extra_metadata or {})
    meta.update({
        "name": name or out_dir.resolve().name,
        "cell_size_m": cell_size_m,
        "shape": list(result.grid.shape),
        "n_flyable": int(result.grid.sum()),
        "extent_m": {"width": result.extent_m[0], "height": result.extent_m[1]},
        "anchor": anchor_d,
        "takeoff": list(takeoff_cell),
        "takeoff_rule": takeoff_rule,
        "components": components,
        "places": places,
        "connector_cells": [[int(r), int(c)] for r, c in np.argwhere(result.connectors)],
        "files": {"source_image": source_name, "grid": GRID_FILE, "interest": INTEREST_FILE,
                  "preview": "preview.png" if preview else None},
        "pipeline": pipeline,
    })
    (out_dir / METADATA_FILE).write_text(dump_json(meta), encoding="utf-8")
    patrol_map = PatrolMap.from_folder(out_dir)
    if preview:
        draw_preview(result, patrol_map, out_dir / "preview.png", roi=roi, full_image=image)
    return patrol_map


def remake_map(folder: str | os.PathLike, out_dir: str | os.PathLike, *, preview: bool = False) -> PatrolMap:
    """Run the pipeline again on a map folder's source image with its own metadata's parameters."""
    folder = Path(folder)
    meta_path = folder / METADATA_FILE
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise MapError(f"cannot read {meta_path}: {exc}") from exc
    params = dict(meta.get("pipeline") or {})
    if not params:
        raise MapError(f"{meta_path} has no 'pipeline' parameters; the map was not made by the gridmap pipeline")
    source = folder / params.pop("source_image")
    extra = {k: v for k, v in meta.items() if k not in _COMPUTED_KEYS}
    takeoff = params.pop("takeoff")
    if isinstance(takeoff, list):
        takeoff = tuple(takeoff)
    return make_map(source, out_dir, takeoff=takeoff, name=meta.get("name"), extra_metadata=extra,
                    components=meta.get("components", "exclude"), preview=preview, **params)


# --------------------------------------------------------------------------------------------
# Pictures
# --------------------------------------------------------------------------------------------


def draw_map(patrol_map: PatrolMap, ax, *, title: str | None = None, show_values: bool = False) -> None:
    """Draw a map's grid on a matplotlib axes: interest as colour, outside in grey, connectors
    hatched, transit cells in light blue, the take-off cell as a star."""
    import matplotlib.colors as mcolors
    from matplotlib.patches import Rectangle

    h, w = patrol_map.shape
    interest = np.ma.masked_where(~patrol_map.grid | patrol_map.transit, patrol_map.interest)
    cmap = mcolors.LinearSegmentedColormap.from_list(
        "interest", ["#fff3b0", "#f4a03c", "#d7301f", "#67000d"]).with_extremes(bad="#d9d9d9")
    im = ax.imshow(interest, cmap=cmap, vmin=0, vmax=255, interpolation="nearest",
                   extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    for r, c in np.argwhere(patrol_map.transit):
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor="#9ecae1", edgecolor="none"))
    for r, c in patrol_map.connector_cells:
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, hatch="///", edgecolor="#08519c", lw=0))
    ax.set_xticks(np.arange(-0.5, w, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, h, 1), minor=True)
    ax.grid(which="minor", color="white", linewidth=0.6)
    ax.tick_params(which="minor", length=0)
    ax.set_xticks(range(0, w, 2))
    ax.set_yticks(range(0, h, 2))
    ax.set_xlabel("column (east)")
    ax.set_ylabel("row (south)")
    if show_values:
        for r, c in np.argwhere(patrol_map.grid):
            ax.text(c, r, f"{patrol_map.interest[r, c]:.0f}", ha="center", va="center", fontsize=5)
    tr, tc = patrol_map.takeoff
    ax.plot(tc, tr, marker="*", markersize=13, color="#2171b5", markeredgecolor="white", linestyle="none",
            label=f"take-off {patrol_map.takeoff}")
    handles = [Rectangle((0, 0), 1, 1, facecolor="#d9d9d9", label="outside the area")]
    if patrol_map.connector_cells:
        handles.append(Rectangle((0, 0), 1, 1, fill=False, hatch="///", edgecolor="#08519c",
                                 label="connector (thesis 5.5)"))
    if patrol_map.transit.any():
        handles.append(Rectangle((0, 0), 1, 1, facecolor="#9ecae1", label="transit (no metric)"))
    ax.legend(handles=ax.get_legend_handles_labels()[0] + handles, loc="upper center", fontsize=7,
              bbox_to_anchor=(0.5, -0.1), ncol=len(handles) + 1, frameon=False)
    ax.set_title(title or f"{patrol_map.name}: {h} x {w} cells of {patrol_map.cell_size_m:g} m, "
                          f"{patrol_map.n_flyable} flyable", fontsize=9)
    return im


def draw_preview(result: GridmapResult, patrol_map: PatrolMap, path: str | os.PathLike, *,
                 roi: Sequence[int] | None = None, full_image: np.ndarray | None = None) -> Path:
    """preview.png: the image with the grid and the flyable cells overlaid, and the resulting grid."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Rectangle

    image = result.image
    h_px, w_px = image.shape[:2]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 6.2), gridspec_kw={"width_ratios": [1.05, 1]})
    ax0.imshow(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), interpolation="antialiased")
    xe, ye = result.col_edges, result.row_edges
    for x in xe:
        ax0.axvline(x - 0.5, color="black", lw=0.4, alpha=0.6)
    for y in ye:
        ax0.axhline(y - 0.5, color="black", lw=0.4, alpha=0.6)
    # outline of the flyable cells: the cell sides that face a non-flyable cell or the grid's edge
    padded = np.pad(result.grid, 1)
    segments = []
    for r, c in np.argwhere(result.grid):
        x0, x1, y0, y1 = xe[c] - 0.5, xe[c + 1] - 0.5, ye[r] - 0.5, ye[r + 1] - 0.5
        if not padded[r, c + 1]:
            segments.append([(x0, y0), (x1, y0)])
        if not padded[r + 2, c + 1]:
            segments.append([(x0, y1), (x1, y1)])
        if not padded[r + 1, c]:
            segments.append([(x0, y0), (x0, y1)])
        if not padded[r + 1, c + 2]:
            segments.append([(x1, y0), (x1, y1)])
    ax0.add_collection(LineCollection(segments, colors="#00b4d8", linewidths=2.2))
    for r, c in np.argwhere(result.connectors):
        ax0.add_patch(Rectangle((xe[c] - 0.5, ye[r] - 0.5), xe[c + 1] - xe[c], ye[r + 1] - ye[r],
                                fill=False, hatch="///", edgecolor="#08519c", lw=0.6))
    ax0.set_xlim(-0.5, max(xe[-1], w_px) - 0.5)
    ax0.set_ylim(max(ye[-1], h_px) - 0.5, -0.5)
    ax0.set_xticks([])
    ax0.set_yticks([])
    mpp = result.metres_per_pixel
    ax0.set_title(f"source (map frame {result.extent_m[0]:g} m x {result.extent_m[1]:g} m, "
                  f"{mpp[0]:.3g} m/px), its cells and the flyable outline", fontsize=9)
    im = draw_map(patrol_map, ax1)
    fig.colorbar(im, ax=ax1, fraction=0.046, pad=0.03, label="interest R_abs0")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return path
