"""Every figure kind of the study (thesis chapters 4 and 5), as functions returning a Figure.

The functions build :class:`matplotlib.figure.Figure` objects directly (no ``pyplot`` state, no
GUI backend), so they work the same under papermill, in tests, in scripts and in JupyterLab,
whatever ``MPLBACKEND`` says; :func:`save_figure` writes one to a PNG.

Figure kinds:

- maps: :func:`grid_map` (Fig. 4.1), :func:`map_image` (4.3, 5.30: the source with the cells),
  :func:`gridmap_pipeline` (4.4, 5.31: image, HSV mask, median-filtered mask, cells),
  :func:`binary_vs_grid` (4.5), :func:`interest_map` (R_abs0 over the map outline: 5.1, 5.13,
  5.32), :func:`relative_interest_map` (R = S * R_abs, interpolated: 4.6);
- training: :func:`learning_curves` (reward with the thesis' filtered reward, factor 0.95, and a
  band over seeds);
- evaluation: :func:`merit_bars` (kappa, T_eff with 95% intervals), :func:`visited_cells`,
  :func:`episode_panels` (the "best found test" panels: RGB state, visited cells in grey, R
  interpolated), :func:`heatmap_panels` (heat maps side by side), :func:`rgb_state` (5.6),
  :func:`preferred_directions` (5.4);
- models and tables: :func:`network_diagram` (5.2, 5.7, 5.25, from
  :func:`etnapatrol.learning.networks.describe_network`), :class:`Table`, :func:`table_figure`,
  :func:`write_table` (CSV, markdown and PNG).
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colors as mcolors
from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch, Rectangle

__all__ = [
    "ACTION_ARROWS",
    "Table",
    "binary_vs_grid",
    "episode_panels",
    "figure_png",
    "fleet_joint_visits",
    "fleet_vs_size",
    "grid_map",
    "gridmap_pipeline",
    "heatmap_panels",
    "interest_map",
    "learning_curves",
    "map_image",
    "merit_bars",
    "network_diagram",
    "new_figure",
    "preferred_directions",
    "relative_interest_map",
    "rgb_state",
    "save_figure",
    "table_figure",
    "visited_cells",
    "write_table",
]

#: (d_row, d_col) of the actions 0..7 = N, NE, E, SE, S, SW, W, NW (rows grow southwards).
ACTION_ARROWS = np.array([(-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)])

#: Interest colours: pale (low) to dark red (255).
INTEREST_CMAP = mcolors.LinearSegmentedColormap.from_list(
    "etnapatrol_interest", ["#fff7bc", "#fec44f", "#ec7014", "#cc4c02", "#662506"])
#: The thesis' R heat map (4.2.1): high interest (cold, not visited for long) in blue,
#: recently visited cells warm.
R_CMAP = "RdYlBu"
OUTSIDE_COLOUR = "#d9d9d9"
#: Colours of the study's labels, in order.
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
           "#7f7f7f", "#bcbd22")


# --------------------------------------------------------------------------------------------
# Figures and files
# --------------------------------------------------------------------------------------------


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] | None = None,
               squeeze: bool = True, **subplot_kw: Any) -> tuple[Figure, Any]:
    """A Figure with a grid of axes, built without pyplot (any backend, no global state)."""
    figsize = figsize or (4.2 * ncols, 3.6 * nrows)
    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=squeeze, **subplot_kw)
    return fig, axes


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG (the folder is created); returns the path. No timestamp is
    embedded, so the same figure gives the same bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    return path


def figure_png(fig: Figure, *, dpi: int = 100) -> bytes:
    """The figure as PNG bytes (for widgets and HTML)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    return buffer.getvalue()


def _colour(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


#: One colour per policy, in every figure and on every map (issue 18): the classical policies and
#: the study's agents by name; any other label gets a colour from its name (stable, not from its
#: place in a legend), so a label never changes colour between figures.
POLICY_COLOURS: dict[str, str] = {
    "random": "#7f7f7f", "greedy": "#bcbd22", "lawnmower": "#8c564b", "tour": "#17becf",
    "planner": "#e377c2", "planner-revisit": "#9467bd", "planner-idleness": "#c51b7d",
    "rollout": "#4d004b", "optimum": "#000000",
    "dqn": "#1f77b4", "ddqn": "#d62728", "tuned ddqn": "#2ca02c", "patrol ddqn": "#ff7f0e",
    # a bar that is a map (Fig. 5.33: one agent on each), in colours no policy takes
    "etna": "#a6611a", "alps": "#5e3c99",
    # the fleet strategies of notebook 07 (its planner with reservations and greedy keep the
    # single drone's colours)
    "cyclic": "#6b8e23", "partition": "#b8860b", "learned fleet": "#d95f02",
}
_HASHED = ("#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd", "#e6550d", "#31a354",
           "#756bb1", "#636363", "#6baed6", "#fd8d3c", "#74c476", "#9e9ac8", "#969696", "#9c9ede")
_MAP_WORDS = ("etna", "alps")


def policy_colour(label: str) -> str:
    """The colour of ``label`` in every figure: :data:`POLICY_COLOURS` for a known policy (the
    map named after a comma is ignored, so a policy keeps its colour between maps), else one
    drawn from the label's own name."""
    import zlib

    key = str(label).strip().lower()
    parts = [p.strip() for p in key.split(",")]
    key = ", ".join(p for p in parts if p not in _MAP_WORDS) or key
    key = key.replace(" (thesis law)", "").replace(" (masked)", "")
    for name, colour in POLICY_COLOURS.items():
        if key == name or key.startswith(name + " ") or key.startswith(name + ","):
            # the longest known name wins ("tuned ddqn" before "ddqn")
            longer = [n for n in POLICY_COLOURS if len(n) > len(name) and (key == n or key.startswith(n + " ")
                                                                         or key.startswith(n + ","))]
            return POLICY_COLOURS[max(longer, key=len)] if longer else colour
    return _HASHED[zlib.crc32(key.encode()) % len(_HASHED)]


def seed_band(values: np.ndarray, confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
              ) -> tuple[np.ndarray, np.ndarray]:
    """The percentile-bootstrap interval of the mean over seeds at each point of a curve
    (``values``: seeds x points), resampling whole seeds: within the values' range, as every
    interval over seeds of the study."""
    values = np.asarray(values, dtype=np.float64)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, values.shape[0], size=(n_resamples, values.shape[0]))
    means = values[picks].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    return np.quantile(means, alpha, axis=0), np.quantile(means, 1.0 - alpha, axis=0)


# --------------------------------------------------------------------------------------------
# Maps
# --------------------------------------------------------------------------------------------


def _cell_axes(ax, shape: tuple[int, int], *, ticks: bool = True) -> None:
    h, w = shape
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    if ticks:
        ax.set_xticks(range(0, w, 2))
        ax.set_yticks(range(0, h, 2))
        ax.tick_params(labelsize=7)
    else:
        ax.set_xticks([])
        ax.set_yticks([])


def _grid_lines(ax, shape: tuple[int, int], colour: str = "white", lw: float = 0.5) -> None:
    h, w = shape
    for x in np.arange(-0.5, w, 1.0):
        ax.axvline(x, color=colour, lw=lw)
    for y in np.arange(-0.5, h, 1.0):
        ax.axhline(y, color=colour, lw=lw)


def draw_outline(ax, grid: np.ndarray, *, colour: str = "black", lw: float = 1.4) -> None:
    """The boundary of the flyable area: every cell edge between a flyable and another cell."""
    grid = np.asarray(grid, dtype=bool)
    padded = np.pad(grid, 1)
    segments = []
    # horizontal edges: between rows r-1 and r
    diff_h = padded[1:, 1:-1] != padded[:-1, 1:-1]
    for r, c in np.argwhere(diff_h):
        segments.append(((c - 0.5, r - 0.5), (c + 0.5, r - 0.5)))
    diff_v = padded[1:-1, 1:] != padded[1:-1, :-1]
    for r, c in np.argwhere(diff_v):
        segments.append(((c - 0.5, r - 0.5), (c - 0.5, r + 0.5)))
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(segments, colors=colour, linewidths=lw))


def _takeoff(ax, patrol_map) -> None:
    r, c = patrol_map.takeoff
    ax.plot(c, r, marker="*", markersize=12, color="#2171b5", markeredgecolor="white", linestyle="none",
            label="take-off")


def grid_map(patrol_map, *, title: str | None = None) -> Figure:
    """Fig. 4.1: the gridmap, flyable cells (the area of interest) and the others, with the take-off cell."""
    fig, ax = new_figure(figsize=(4.6, 4.6))
    h, w = patrol_map.shape
    image = np.where(patrol_map.grid[..., None], np.array([0.55, 0.78, 0.55]), np.array([0.95, 0.95, 0.95]))
    if patrol_map.transit.any():
        image[patrol_map.transit] = (0.62, 0.79, 0.88)
    ax.imshow(image, interpolation="nearest", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    _grid_lines(ax, (h, w), colour="#737373", lw=0.4)
    draw_outline(ax, patrol_map.grid)
    _takeoff(ax, patrol_map)
    _cell_axes(ax, (h, w))
    ax.set_xlabel("column (east)")
    ax.set_ylabel("row (south)")
    ax.legend(loc="lower left", fontsize=7)
    ax.set_title(title or f"{patrol_map.name}: {h} x {w} cells of {patrol_map.cell_size_m:g} m, "
                          f"{patrol_map.n_flyable} flyable", fontsize=9)
    return fig


def _rgb(image_bgr: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(image_bgr)[..., ::-1])


def _overlay_cells(ax, result, *, tint: bool = True) -> None:
    xe, ye = result.col_edges, result.row_edges
    for x in xe:
        ax.axvline(x - 0.5, color="black", lw=0.35, alpha=0.6)
    for y in ye:
        ax.axhline(y - 0.5, color="black", lw=0.35, alpha=0.6)
    if tint:
        for r, c in np.argwhere(result.grid):
            ax.add_patch(Rectangle((xe[c] - 0.5, ye[r] - 0.5), xe[c + 1] - xe[c], ye[r + 1] - ye[r],
                                   facecolor="#00e5ff", alpha=0.2, edgecolor="#006d7a", lw=0.5))
    ax.set_xlim(-0.5, max(xe[-1], result.image.shape[1]) - 0.5)
    ax.set_ylim(max(ye[-1], result.image.shape[0]) - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])


def map_image(result, *, title: str | None = None, cells: bool = True) -> Figure:
    """Figs. 4.3 and 5.30: the map's source image, with the cells of the grid overlaid and the
    flyable ones tinted (``result``: a :class:`etnapatrol.problem.gridmap.GridmapResult`)."""
    h_px, w_px = result.image.shape[:2]
    fig, ax = new_figure(figsize=(6.0, 6.0 * h_px / max(w_px, 1) + 0.4))
    ax.imshow(_rgb(result.image), interpolation="antialiased")
    if cells:
        _overlay_cells(ax, result)
    else:
        ax.set_xticks([])
        ax.set_yticks([])
    w_m, h_m = result.extent_m
    ax.set_title(title or f"map frame {w_m / 1000:.1f} km x {h_m / 1000:.1f} km; "
                          f"{result.grid.shape[0]} x {result.grid.shape[1]} cells, tinted: flyable", fontsize=9)
    return fig


def gridmap_pipeline(result, hsv_ranges: Any, *, median_ksize: int = 5, title: str | None = None) -> Figure:
    """Figs. 4.4 and 5.31, the gridmap program's stages (thesis 4.1.1): the image, the HSV
    ``inRange`` mask, the mask after the median filter, and the discretised grid (eq. 4.1)."""
    from .problem.gridmap import hsv_mask

    raw = hsv_mask(result.image, hsv_ranges, median_ksize=1)
    fig, axes = new_figure(1, 4, figsize=(15.0, 4.3))
    axes[0].imshow(_rgb(result.image), interpolation="antialiased")
    axes[0].set_title("(a) image", fontsize=9)
    axes[1].imshow(raw, cmap="gray", interpolation="nearest")
    axes[1].set_title(f"(b) HSV inRange mask ({(raw > 0).mean():.0%} of pixels)", fontsize=9)
    axes[2].imshow(result.mask, cmap="gray", interpolation="nearest")
    axes[2].set_title(f"(c) median filter {median_ksize}x{median_ksize}", fontsize=9)
    for ax in axes[:3]:
        ax.set_xticks([])
        ax.set_yticks([])
    _overlay_cells(axes[2], result, tint=False)
    h, w = result.grid.shape
    axes[3].imshow(result.fill, cmap="Greys", vmin=0, vmax=1, interpolation="nearest",
                   extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    for r, c in np.argwhere(result.grid):
        axes[3].add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, edgecolor="#d62728", lw=0.8))
    _cell_axes(axes[3], (h, w))
    axes[3].set_title(f"(d) cells: share of mask pixels; red: flyable ({int(result.grid.sum())})", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def binary_vs_grid(result, *, title: str | None = None) -> Figure:
    """Fig. 4.5: the binary mask of the area beside its discretisation in cells."""
    fig, axes = new_figure(1, 2, figsize=(10.0, 4.8))
    axes[0].imshow(result.mask, cmap="gray", interpolation="nearest")
    _overlay_cells(axes[0], result, tint=False)
    axes[0].set_title("binary map (after the median filter) with the cells", fontsize=9)
    h, w = result.grid.shape
    axes[1].imshow(result.grid, cmap="gray", vmin=0, vmax=1, interpolation="nearest",
                   extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    _grid_lines(axes[1], (h, w), colour="#969696", lw=0.4)
    _cell_axes(axes[1], (h, w))
    axes[1].set_title(f"discretisation: {h} rows x {w} columns, {int(result.grid.sum())} flyable", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def interest_map(patrol_map, relevance: str = "interest", *, title: str | None = None,
                 show_values: bool = False) -> Figure:
    """Figs. 5.1, 5.13 and 5.32: the absolute interest R_abs0 over the map's outline
    (``relevance="homogeneous"``: 255 everywhere, thesis 5.1)."""
    values = patrol_map.relevance(relevance)
    fig, ax = new_figure(figsize=(5.4, 4.8))
    h, w = patrol_map.shape
    masked = np.ma.masked_where(~patrol_map.grid, values)
    cmap = INTEREST_CMAP.with_extremes(bad=OUTSIDE_COLOUR)
    im = ax.imshow(masked, cmap=cmap, vmin=0, vmax=255, interpolation="nearest",
                   extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    if patrol_map.transit.any():
        for r, c in np.argwhere(patrol_map.transit):
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, facecolor="#9ecae1", edgecolor="none"))
    for r, c in getattr(patrol_map, "connector_cells", []):
        ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, hatch="///", edgecolor="#08519c", lw=0))
    _grid_lines(ax, (h, w), colour="white", lw=0.4)
    draw_outline(ax, patrol_map.grid)
    if show_values:
        for r, c in np.argwhere(patrol_map.grid):
            ax.text(c, r, f"{values[r, c]:.0f}", ha="center", va="center", fontsize=5)
    _cell_axes(ax, (h, w))
    fig.colorbar(im, ax=ax, shrink=0.85, label="R_abs (0..255)")
    levels = np.unique(values[patrol_map.grid])
    ax.set_title(title or f"{patrol_map.name}: R_abs ({relevance}), levels {', '.join(f'{v:g}' for v in levels[:6])}",
                 fontsize=9)
    return fig


def _interpolated(ax, values: np.ndarray, grid: np.ndarray, *, vmin: float, vmax: float, cmap: Any,
                  interpolate: bool = True):
    """A cell field drawn as the thesis' interpolated heat map: bicubic between cell centres,
    the cells outside the area painted over."""
    h, w = grid.shape
    filled = np.where(grid, values, np.nan)
    if interpolate:
        # Fill outside cells with their flyable neighbours' mean so that the interpolation near
        # the border shows the area's values, not a fall to zero.
        from scipy import ndimage

        known = np.isfinite(filled)
        if known.any() and not known.all():
            _, (ri, ci) = ndimage.distance_transform_edt(~known, return_indices=True)
            filled = filled[ri, ci]
    im = ax.imshow(np.nan_to_num(filled, nan=vmin), cmap=cmap, vmin=vmin, vmax=vmax,
                   interpolation="bicubic" if interpolate else "nearest",
                   extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    outside = np.ma.masked_where(grid, np.ones(grid.shape))
    ax.imshow(outside, cmap=mcolors.ListedColormap([OUTSIDE_COLOUR]), vmin=0, vmax=1, interpolation="nearest",
              extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    draw_outline(ax, grid, lw=1.0)
    _cell_axes(ax, (h, w))
    return im


def relative_interest_map(R: np.ndarray, patrol_map, *, ax=None, interpolate: bool = True,
                          agent_cell: tuple[int, int] | None = None, title: str | None = None,
                          vmax: float = 255.0, colorbar: bool = True) -> Figure:
    """Fig. 4.6 (and panel (c) of 5.5, 5.9, 5.16, 5.34): R = S * R_abs (eq. 4.3) as an
    interpolated heat map; blue: high interest (not visited for long), red: just visited."""
    fig = None
    if ax is None:
        fig, ax = new_figure(figsize=(5.4, 4.8))
    im = _interpolated(ax, np.asarray(R, dtype=float), patrol_map.grid, vmin=0.0, vmax=vmax, cmap=R_CMAP,
                       interpolate=interpolate)
    if agent_cell is not None:
        ax.plot(agent_cell[1], agent_cell[0], marker="o", color="black", markersize=6, linestyle="none")
    if colorbar:
        (fig or ax.figure).colorbar(im, ax=ax, shrink=0.85, label="R = S * R_abs")
    ax.set_title(title or "R, interpolated", fontsize=9)
    return fig if fig is not None else ax.figure


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def _episodes(item: Any) -> Mapping[str, np.ndarray]:
    return item.episodes if hasattr(item, "episodes") else item


def _stack(arrays: Sequence[np.ndarray]) -> np.ndarray:
    n = min(len(a) for a in arrays)
    return np.stack([np.asarray(a[:n], dtype=float) for a in arrays])


METRIC_LABELS = {"reward": "reward per episode", "kappa": "kappa (training episode)",
                 "coverage": "coverage", "t_eff": "T_eff (moves)", "loss": "TD loss", "epsilon": "epsilon",
                 "illegal_moves": "illegal moves"}


_BAND_LABELS = {"ci": "95% bootstrap interval of the mean", "minmax": "min-max", "std": "mean +- std"}


def learning_curves(curves: Mapping[str, Sequence[Any] | Any], metrics: Sequence[str] = ("reward", "kappa"), *,
                    band: str = "ci", filter_factor: float = 0.95, raw: bool | None = None,
                    title: str | None = None, thesis: Mapping[str, float] | None = None) -> Figure:
    """Training curves (Figs. 5.3, 5.8, 5.10, 5.14, 5.15, 5.19 ...): per label, the episode values
    (thin), the thesis' filtered value ``f = 0.95 f + 0.05 x`` (thick, mean over seeds) and a band
    over seeds of the filtered value: ``band="ci"`` the 95% percentile-bootstrap interval of the
    mean over seeds (default, :func:`seed_band`), ``"minmax"`` or ``"std"``; none with one seed.
    The band named in the title is the band drawn.

    ``curves``: label -> a Run, an episodes dict, or a list of them (one per seed).
    ``thesis``: metric -> a value the thesis reports, drawn as a dotted line. ``raw``: draw the
    per-episode values (default: with at most three labels, where they stay readable).
    """
    from .runs.budgets import filter_rewards

    if band not in ("ci", "minmax", "std"):
        raise ValueError(f"band must be 'ci', 'minmax' or 'std', got {band!r}")
    if raw is None:
        raw = len(curves) <= 3
    fig, axes = new_figure(1, len(metrics), figsize=(5.2 * len(metrics), 3.8), squeeze=False)
    for j, metric in enumerate(metrics):
        ax = axes[0, j]
        for i, (label, items) in enumerate(curves.items()):
            items = list(items) if isinstance(items, (list, tuple)) else [items]
            values = _stack([_episodes(it)[metric] for it in items])
            filtered = np.stack([filter_rewards(v, filter_factor) for v in values])
            x = np.arange(1, values.shape[1] + 1)
            colour = policy_colour(label)
            if raw:
                ax.plot(x, values.mean(0), color=colour, lw=0.6, alpha=0.35)
            ax.plot(x, filtered.mean(0), color=colour, lw=1.8,
                    label=f"{label}" + (f" ({len(items)} seeds, 95% band)" if len(items) > 1 and band == "ci"
                                        else f" ({len(items)} seeds)" if len(items) > 1 else ""))
            if len(items) > 1:
                if band == "ci":
                    lo, hi = seed_band(filtered)
                elif band == "minmax":
                    lo, hi = filtered.min(0), filtered.max(0)
                else:
                    lo, hi = filtered.mean(0) - filtered.std(0), filtered.mean(0) + filtered.std(0)
                ax.fill_between(x, lo, hi, color=colour, alpha=0.18, lw=0)
        if thesis and metric in thesis:
            ax.axhline(thesis[metric], color="black", ls=":", lw=1.0, label=f"thesis {thesis[metric]:g}")
        ax.set_xlabel("episode")
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title or (f"thin: per episode; " if raw else "") + f"thick: filtered (factor {filter_factor:g}); "
                          f"band: {_BAND_LABELS[band]} over seeds", fontsize=9)
    return fig


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


def _summary(item: Any, metric: str) -> Mapping[str, float]:
    """mean / ci_low / ci_high of ``metric`` from a summary dict, an EvaluationResult or a list.

    A list of several results (seeds of one setting) gives the mean of the seed means and the 95%
    percentile-bootstrap interval over them (the spread between seeds, not between the episodes of one), with
    the seed means under ``"seed_means"``; one result, the bootstrap interval over its episodes."""
    if isinstance(item, Mapping):
        return item[metric]
    from .measures.evaluation import seed_interval, summarize

    items = list(item) if isinstance(item, (list, tuple)) else [item]
    if len(items) > 1:
        seed_means = np.array([np.nanmean(np.asarray(r.metrics[metric], dtype=float)) for r in items])
        low, high = seed_interval(seed_means)
        return {"mean": float(seed_means.mean()), "ci_low": low, "ci_high": high, "seed_means": seed_means}
    return summarize(np.asarray(items[0].metrics[metric], dtype=float))


MERIT_LABELS = {"kappa": "kappa (eq. 4.5)", "t_eff": "T_eff (moves, eq. 4.7)", "t_mean": "T_mean (moves)",
                "coverage": "coverage (cells)", "illegal_moves": "illegal moves", "return": "return",
                "weighted_idleness": "weighted idleness (moves)"}


def _tick_labels(labels: Sequence[str], xlabel: str | None = None, width: int = 16) -> list[str]:
    """Bar labels that do not run into each other: the axis' own title dropped from the front of
    each (``"epsilon-decay 0.002"`` under the x label ``epsilon-decay``), then wrapped at ``width``."""
    import textwrap

    out = []
    for label in labels:
        text = str(label)
        if xlabel and text.startswith(xlabel + " "):
            text = text[len(xlabel) + 1:]
        out.append(textwrap.fill(text, width, break_on_hyphens=False))
    return out


def merit_bars(results: Mapping[str, Any], metrics: Sequence[str] = ("kappa", "t_eff"), *,
               title: str | None = None, thesis: Mapping[str, Mapping[str, float]] | None = None,
               xlabel: str | None = None, references: Mapping[str, Any] | None = None,
               strict: Mapping[str, Any] | None = None, protocol: str | None = None) -> Figure:
    """Figures of merit (5.12, 5.18, 5.20, 5.33 ...): one panel per metric, a bar per label at the
    mean with its 95% interval: over the seeds where a label has several (the percentile bootstrap
    over the seed means, each seed's mean a dot), else the bootstrap interval over its episodes.

    ``results``: label -> an EvaluationResult, a list of them (one per seed) or a
    summary dict ``{metric: {"mean", "ci_low", "ci_high"}}``. ``thesis``: label -> {metric:
    value} drawn as black diamonds. ``references``: label -> the same kinds of results for the
    classical policies a reader compares with (a random walk, greedy), drawn as a horizontal line
    across each panel at their mean, in their own colour. ``strict``: label -> the same agents
    under a second, stricter test (the greedy protocol beside the thesis' own), drawn as a
    hatched bar to the right of each label's bar; ``protocol`` names the first test in the title.
    """
    labels = list(results)
    strict = dict(strict or {})
    offset = 0.19 if strict else 0.0
    bar_width = 0.36 if strict else 0.7
    width = max(4.0, 0.9 * len(labels) + 1.8)
    if width * len(metrics) > 15:  # many bars: one panel per row
        fig, axes = new_figure(len(metrics), 1, figsize=(min(width, 15.0), 3.4 * len(metrics)), squeeze=False)
        axes = axes.T
    else:
        fig, axes = new_figure(1, len(metrics), figsize=(width * len(metrics), 3.8), squeeze=False)
    for j, metric in enumerate(metrics):
        ax = axes[0, j]
        for i, label in enumerate(labels):
            s = _summary(results[label], metric)
            bars = [(i - offset, s, {"color": policy_colour(label), "alpha": 0.85})]
            if label in strict:
                bars.append((i + offset, _summary(strict[label], metric),
                             {"facecolor": "white", "edgecolor": policy_colour(label), "hatch": "///",
                              "label": "the agent, greedy test" if i == 0 else None}))
            for x, b, style in bars:
                m = b["mean"]
                ax.bar(x, m, width=bar_width, **style)
                ax.errorbar(x, m, yerr=np.array([[max(m - b["ci_low"], 0.0)], [max(b["ci_high"] - m, 0.0)]]),
                            color="black", capsize=3 if strict else 4, lw=1.2)
                if "seed_means" in b:
                    dots = np.asarray(b["seed_means"])
                    spread = bar_width * 0.26
                    ax.plot(np.full(dots.shape, x) + np.linspace(-spread, spread, dots.size), dots, "o", ms=3,
                            color="black", alpha=0.6, label="seed means" if i == 0 and x == i - offset else None)
                ax.annotate(f"{m:.2f}" if metric in ("kappa", "coverage") else f"{m:.1f}", (x, m),
                            ha="left", va="bottom", fontsize=7, xytext=(2, 2), textcoords="offset points")
            if thesis and label in thesis and metric in thesis[label]:
                ax.plot(i - offset, thesis[label][metric], marker="D", color="black", linestyle="none",
                        label="thesis" if i == 0 or not ax.get_legend_handles_labels()[1] else None)
        for ref_label, ref in (references or {}).items():
            r = _summary(ref, metric)
            text = f"{ref_label} {r['mean']:.2f}" if metric in ("kappa", "coverage") else f"{ref_label} {r['mean']:.1f}"
            own = [i for i, label in enumerate(labels) if str(ref_label).endswith(f", {label}")]
            if own:  # a reference of one bar's own map: a segment over that bar only
                for i in own:
                    ax.hlines(r["mean"], i - 0.48, i + 0.48, color=policy_colour(ref_label), ls="--", lw=1.4,
                              label=text)
            else:
                ax.axhline(r["mean"], color=policy_colour(ref_label), ls="--", lw=1.2, label=text)
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(_tick_labels(labels, xlabel), rotation=20 if len(labels) > 3 else 0,
                           ha="right" if len(labels) > 3 else "center", fontsize=8)
        ax.set_ylabel(MERIT_LABELS.get(metric, metric))
        if metric in ("kappa", "coverage"):
            ax.set_ylim(0, 1.05)
        if xlabel:
            ax.set_xlabel(xlabel)
        ax.grid(axis="y", alpha=0.3)
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=7)
    several = any(isinstance(r, (list, tuple)) and len(r) > 1 for r in results.values())
    default = ("mean with its 95% interval over seeds (dots: the seed means)" if several
               else "mean with its 95% bootstrap interval over episodes")
    if protocol:
        default = f"{protocol}" + ("; hatched: the same agents under the greedy test" if strict else "") + \
            f"\n{default}"
    if references:
        names = list(dict.fromkeys(str(k).split(", ")[0] for k in references))
        default += "; dashed: " + " and ".join(names) + " under the same test"
    fig.suptitle(title or default, fontsize=9)
    return fig


def row_profile(curves: Mapping[str, np.ndarray], *, title: str | None = None,
                ylabel: str = "largest |change of Q| from one cell") -> Figure:
    """One line per label over the grid's rows (the blind-row figure of notebook 06): log scale,
    with the rows where a curve is exactly 0 marked, since a log axis cannot show them."""
    fig, ax = new_figure(figsize=(7.0, 3.6))
    for i, (label, values) in enumerate(curves.items()):
        values = np.asarray(values, dtype=float)
        rows = np.arange(len(values))
        shown = np.where(values > 0, values, np.nan)
        ax.plot(rows, shown, marker="o", color=_colour(i), label=label)
        for r in rows[values == 0]:
            ax.annotate("0: blind", (r, np.nanmin(shown)), color=_colour(i), fontsize=8, ha="center",
                        xytext=(0, -14 - 9 * i), textcoords="offset points")
            ax.axvline(r, color=_colour(i), alpha=0.3, lw=4)
    ax.set_yscale("log")
    ax.set_xlabel("grid row (0 = north)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or "which rows reach the Q-values", fontsize=9)
    return fig


def visited_cells(visits: np.ndarray, patrol_map, *, ax=None, title: str | None = None) -> Figure:
    """Panel (b) of 5.5, 5.9, 5.16, 5.34: the visited cells in grey (darker: more visits),
    unvisited cells white, the outside green as in the RGB state."""
    fig = None
    if ax is None:
        fig, ax = new_figure(figsize=(4.6, 4.6))
    visits = np.asarray(visits, dtype=float)
    h, w = patrol_map.shape
    top = max(float(visits.max()), 1.0)
    grey = 0.85 - 0.6 * (visits / top)
    image = np.ones((h, w, 3))
    image[visits > 0] = grey[visits > 0][:, None]
    image[~patrol_map.grid] = (0.55, 0.8, 0.55)
    ax.imshow(image, interpolation="nearest", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    _grid_lines(ax, (h, w), colour="#bdbdbd", lw=0.3)
    draw_outline(ax, patrol_map.grid, lw=1.0)
    _cell_axes(ax, (h, w))
    cells = int(((visits > 0) & patrol_map.metric_mask).sum())
    ax.set_title(title or f"visited cells: {cells} of {int(patrol_map.metric_mask.sum())} "
                          f"(max {int(visits.max())} visits)", fontsize=9)
    return fig if fig is not None else ax.figure


def rgb_state(rgb: np.ndarray, *, ax=None, title: str | None = None) -> Figure:
    """Fig. 5.6 and panel (a) of 5.9, 5.16, 5.34: the RGB state (3, H, W) the network sees:
    impassable green, the agent red, unvisited black, visited grey at 1 - R/255."""
    fig = None
    if ax is None:
        fig, ax = new_figure(figsize=(4.6, 4.6))
    rgb = np.asarray(rgb, dtype=float)
    h, w = rgb.shape[1:]
    ax.imshow(np.clip(np.transpose(rgb, (1, 2, 0)), 0, 1), interpolation="nearest",
              extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    _grid_lines(ax, (h, w), colour="#525252", lw=0.3)
    _cell_axes(ax, (h, w))
    ax.set_title(title or "RGB state (3 x H x W)", fontsize=9)
    return fig if fig is not None else ax.figure


def episode_panels(replay: Any, patrol_map, *, include_rgb: bool = True, title: str | None = None) -> Figure:
    """The thesis' "best found test" figure (5.5, 5.9, 5.16, 5.34): (a) the RGB state at the end,
    (b) the visited cells in grey, (c) R as an interpolated heat map. ``replay``: a
    :class:`etnapatrol.study.EpisodeReplay` (or anything with ``rgb``, ``visit_counts``,
    ``relative_interest``, ``agent_cell`` and ``metrics``)."""
    n = 3 if include_rgb else 2
    fig, axes = new_figure(1, n, figsize=(4.6 * n + 0.6, 4.4))
    k = 0
    letters = "abc"
    if include_rgb:
        rgb_state(replay.rgb, ax=axes[0], title="(a) RGB state")
        k = 1
    visited_cells(replay.visit_counts, patrol_map, ax=axes[k])
    axes[k].set_title(f"({letters[k]}) " + axes[k].get_title(), fontsize=9)
    relative_interest_map(replay.relative_interest, patrol_map, ax=axes[k + 1], agent_cell=replay.agent_cell,
                          title=f"({letters[k + 1]}) R at the end, interpolated")
    m = replay.metrics
    fig.suptitle(title or f"best test: kappa = {m['kappa']:.0%}, T_eff = {m['t_eff']:.1f} moves, "
                          f"illegal moves = {m.get('illegal_moves', 0):.0f}", fontsize=10)
    return fig


def heatmap_panels(fields: Mapping[str, np.ndarray], patrol_map, *, kind: str = "R",
                   subtitles: Mapping[str, str] | None = None, title: str | None = None,
                   vmax: float | None = None) -> Figure:
    """Heat maps side by side (5.11, 5.17, 5.28, 5.29): ``kind="R"`` draws R (blue: interest left,
    the thesis' heat maps), ``kind="visits"`` visit counts; each interpolated over the outline."""
    n = len(fields)
    fig, axes = new_figure(1, n, figsize=(4.3 * n + 0.8, 4.2), squeeze=False)
    if vmax is None:
        vmax = 255.0 if kind == "R" else max(float(np.max(v)) for v in fields.values()) or 1.0
    cmap = R_CMAP if kind == "R" else "magma_r"
    im = None
    for j, (label, values) in enumerate(fields.items()):
        ax = axes[0, j]
        im = _interpolated(ax, np.asarray(values, dtype=float), patrol_map.grid, vmin=0.0, vmax=vmax, cmap=cmap)
        sub = (subtitles or {}).get(label)
        ax.set_title(f"({chr(97 + j)}) {label}" + (f"\n{sub}" if sub else ""), fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), shrink=0.85,
                 label="R = S * R_abs (blue: interest left)" if kind == "R" else "visits")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def fleet_vs_size(tables: Mapping[str, Sequence[Mapping[str, Any]]], learned: Mapping[tuple[str, int], Any] | None = None,
                  metrics: Sequence[str] = ("weighted_idleness", "t_eff")) -> Figure:
    """Notebook 07: each metric against the fleet size N, one row of panels a map. Every strategy
    (rows of :func:`etnapatrol.fleet.fleet_table`) with its 95% band over episodes, the ideal
    I(1)/N from the best single drone (dashed), and the learned fleet (``learned``: (map, N) ->
    :class:`etnapatrol.study.LearnedFleet`) as its seed means with their interval over seeds."""
    labels = {"weighted_idleness": "weighted idleness (moves)", "t_eff": "T_eff (moves)", "kappa": "kappa"}
    learned = learned or {}
    fig, axes = new_figure(len(tables), len(metrics), figsize=(5.2 * len(metrics), 3.9 * len(tables)), squeeze=False)
    for i, (map_name, rows) in enumerate(tables.items()):
        sizes = sorted({int(r["n_drones"]) for r in rows})
        strategies = list(dict.fromkeys(r["strategy"] for r in rows))
        for j, metric in enumerate(metrics):
            ax = axes[i, j]
            for name in strategies:
                mine = sorted((r for r in rows if r["strategy"] == name), key=lambda r: r["n_drones"])
                ns = [r["n_drones"] for r in mine]
                mean = np.array([r["summary"][metric]["mean"] for r in mine])
                low = np.array([r["summary"][metric]["ci_low"] for r in mine])
                high = np.array([r["summary"][metric]["ci_high"] for r in mine])
                colour = policy_colour(name)
                ax.plot(ns, mean, marker="o", ms=4, color=colour, label=name)
                ax.fill_between(ns, low, high, color=colour, alpha=0.15, lw=0)
            singles = [r["summary"][metric]["mean"] for r in rows if r["n_drones"] == 1]
            if singles:
                ns = np.linspace(1, max(sizes), 50)
                ax.plot(ns, min(singles) / ns, "k--", lw=1, label="ideal: best single drone / N")
            points = sorted((n, fleet) for (m, n), fleet in learned.items() if m == map_name and n in sizes)
            if points:
                ns = [n for n, _ in points]
                means = np.array([f.mean(metric) for _, f in points])
                bounds = np.array([f.interval(metric) for _, f in points])
                err = np.where(np.isfinite(bounds), np.abs(bounds - means[:, None]), 0.0).T
                ax.errorbar(ns, means, yerr=err, fmt="*", ms=11, color=policy_colour("learned fleet"), capsize=3,
                            label="learned fleet (seed means; bars: 95% over seeds)")
                for n, fleet in points:
                    ax.annotate(f"{len(fleet.seeds)} seed{'s' if len(fleet.seeds) > 1 else ''}",
                                (n, fleet.mean(metric)), textcoords="offset points", xytext=(6, 6), fontsize=7)
            ax.set_xticks(sizes)
            ax.set_xlabel("drones N")
            ax.set_ylabel(labels.get(metric, metric))
            ax.set_title(f"{map_name}: {labels.get(metric, metric)} (bands: 95% over episodes)", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    return fig


def fleet_joint_visits(results: Mapping[str, Mapping[str, Any]], maps: Mapping[str, Any], *,
                       title: str | None = None) -> Figure:
    """Notebook 07: the joint visits (every drone's together, summed over the test episodes), one
    row of panels a map, one panel a label of ``results[map]`` (label ->
    :class:`etnapatrol.fleet.FleetEvaluationResult`); ``maps``: map name -> its PatrolMap. Each
    panel says how many cells no drone visited."""
    n_rows = len(results)
    n_cols = max(len(r) for r in results.values())
    fig, axes = new_figure(n_rows, n_cols, figsize=(3.4 * n_cols + 1.0, 3.5 * n_rows), squeeze=False)
    for i, (map_name, by_label) in enumerate(results.items()):
        patrol_map = maps[map_name]
        h, w = patrol_map.shape
        counts = {label: np.asarray(r.visit_counts, dtype=float).reshape(-1, h, w).sum(axis=0)
                  for label, r in by_label.items()}
        vmax = max([float(c.max()) for c in counts.values()] + [1.0])
        im = None
        for j, (label, c) in enumerate(counts.items()):
            ax = axes[i, j]
            im = ax.imshow(np.where(patrol_map.grid, c, np.nan), cmap="magma_r", vmin=0.0, vmax=vmax,
                           interpolation="nearest", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
            draw_outline(ax, patrol_map.grid, lw=1.0)
            _cell_axes(ax, (h, w), ticks=False)
            unvisited = int(((c == 0) & patrol_map.metric_mask).sum())
            ax.set_title(f"{map_name}, {label}: {unvisited} cells never visited", fontsize=8)
        for j in range(len(counts), n_cols):
            axes[i, j].set_axis_off()
        fig.colorbar(im, ax=list(axes[i]), shrink=0.85, label="visits (all drones, all episodes)")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def preferred_directions(actions: np.ndarray, patrol_map, *, title: str | None = None,
                         action_names: Sequence[str] = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")) -> Figure:
    """Fig. 5.4: the greedy action at each cell of a position-observation policy, as arrows
    (``actions``: (H, W) action index, -1 outside; see :func:`etnapatrol.study.preferred_directions`)."""
    actions = np.asarray(actions)
    h, w = actions.shape
    fig, ax = new_figure(figsize=(5.4, 5.2))
    image = np.where(patrol_map.grid[..., None], np.array([1.0, 1.0, 1.0]), np.array([0.55, 0.8, 0.55]))
    ax.imshow(image, interpolation="nearest", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    _grid_lines(ax, (h, w), colour="#d9d9d9", lw=0.4)
    draw_outline(ax, patrol_map.grid, lw=1.0)
    rows, cols = np.nonzero(actions >= 0)
    d = ACTION_ARROWS[actions[rows, cols]].astype(float)
    norm = np.hypot(d[:, 0], d[:, 1])
    # angles="xy": arrows in data coordinates, so a south move (d_row = +1) points down the image.
    ax.quiver(cols - 0.35 * d[:, 1] / norm, rows - 0.35 * d[:, 0] / norm, 0.7 * d[:, 1] / norm,
              0.7 * d[:, 0] / norm, angles="xy", scale_units="xy", scale=1, width=0.006,
              color="#08519c")
    _cell_axes(ax, (h, w))
    counts = np.bincount(actions[rows, cols], minlength=8)
    top = ", ".join(f"{action_names[a]} {counts[a]}" for a in np.argsort(-counts)[:3] if counts[a])
    ax.set_title(title or f"greedy action per cell (most frequent: {top})", fontsize=9)
    return fig


# --------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------


def _shape_text(shape: Sequence[int]) -> str:
    return " x ".join(str(int(s)) for s in shape)


def network_diagram(networks: Mapping[str, Sequence[Any]] | Sequence[Any], *, title: str | None = None) -> Figure:
    """Figs. 5.2, 5.7 and 5.25: each network drawn as a column of layer boxes (kind, output
    shape, activation, parameters), from :func:`etnapatrol.learning.networks.describe_network`.

    ``networks``: a list of LayerInfo, or label -> list of LayerInfo for several side by side.
    """
    if not isinstance(networks, Mapping):
        networks = {"": networks}
    n = len(networks)
    depth = max(len(layers) for layers in networks.values())
    fig, axes = new_figure(1, n, figsize=(3.2 * n + 0.4, 1.05 * depth + 1.2), squeeze=False)
    kind_colour = {"Input": "#f0f0f0", "Conv2d": "#c6dbef", "Flatten": "#fdd0a2", "Linear": "#c7e9c0",
                   "Dueling": "#dadaeb"}
    for j, (label, layers) in enumerate(networks.items()):
        ax = axes[0, j]
        ax.set_xlim(0, 1)
        ax.set_ylim(-depth + 0.3, 0.9)
        ax.axis("off")
        total = sum(int(layer.params) for layer in layers)
        for i, layer in enumerate(layers):
            y = -i
            text = f"{layer.kind}" + (f" + {layer.activation}" if layer.activation else "")
            text += f"\n{_shape_text(layer.out_shape)}"
            if layer.params:
                text += f"   ({layer.params:,} params)"
            colour = kind_colour.get(layer.kind, "#ffffff")
            ax.add_patch(FancyBboxPatch((0.06, y - 0.33), 0.88, 0.62, boxstyle="round,pad=0.02",
                                        facecolor=colour, edgecolor="#525252", lw=0.8))
            ax.text(0.5, y - 0.02, text, ha="center", va="center", fontsize=7.5)
            if i:
                ax.annotate("", xy=(0.5, y + 0.31), xytext=(0.5, y + 0.67),
                            arrowprops=dict(arrowstyle="->", color="#525252", lw=0.8))
        ax.set_title((f"{label}\n" if label else "") + f"{total:,} parameters", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


@dataclass
class Table:
    """A small table for the study: ``columns`` names, ``rows`` of values, a title."""

    columns: Sequence[str]
    rows: Sequence[Sequence[Any]]
    title: str = ""
    notes: Sequence[str] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.columns):
                raise ValueError(f"table {self.title!r}: row {list(row)} has {len(row)} values for "
                                 f"{len(self.columns)} columns {list(self.columns)}")

    def cell_text(self, value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    def to_markdown(self) -> str:
        lines = [f"**{self.title}**", ""] if self.title else []
        lines.append("| " + " | ".join(self.columns) + " |")
        lines.append("|" + "---|" * len(self.columns))
        lines += ["| " + " | ".join(self.cell_text(v) for v in row) + " |" for row in self.rows]
        if self.notes:
            lines += [""] + [str(n) for n in self.notes]
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.columns)
        writer.writerows([[v for v in row] for row in self.rows])
        return buf.getvalue()

    def _repr_markdown_(self) -> str:
        return self.to_markdown()


def table_figure(table: Table) -> Figure:
    """A table drawn as a figure (Tables 5.1 and 5.2 as PNG)."""
    n_rows = len(table.rows)
    width = max(4.0, 1.45 * len(table.columns))
    fig, ax = new_figure(figsize=(width, 0.42 * (n_rows + 1) + 0.6 + 0.25 * len(table.notes)))
    ax.axis("off")
    cells = [[table.cell_text(v) for v in row] for row in table.rows]
    tab = ax.table(cellText=cells or [[""] * len(table.columns)], colLabels=list(table.columns), loc="center",
                   cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)
    tab.scale(1.0, 1.3)
    for (r, _c), cell in tab.get_celld().items():
        if r == 0:
            cell.set_facecolor("#deebf7")
            cell.set_text_props(weight="bold")
    if table.title:
        ax.set_title(table.title, fontsize=9)
    if table.notes:
        fig.text(0.01, 0.01, "\n".join(table.notes), fontsize=7, va="bottom")
    return fig


def write_table(table: Table, stem: str | os.PathLike) -> list[Path]:
    """Write ``<stem>.csv``, ``<stem>.md`` and ``<stem>.png``; returns the three paths."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_name(stem.name + ext) for ext in (".csv", ".md", ".png")]
    paths[0].write_text(table.to_csv(), encoding="utf-8")
    paths[1].write_text(table.to_markdown(), encoding="utf-8")
    save_figure(table_figure(table), paths[2])
    return paths
