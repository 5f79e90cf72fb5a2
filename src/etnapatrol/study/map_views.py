"""Notebook 01's views of a map: the gridmap pipeline (thesis 4.1.1) run again on a map's
source image with its parameters changed, static or with JupyterLab widgets (Fig. 4.4), and
the R of a short manual walk (Fig. 4.6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "gridmap_explorer",
    "gridmap_parameters",
    "gridmap_stages",
    "manual_walk",
]


#: Pipeline parameters of a map's metadata that are not arguments of ``compute_gridmap``.
_NOT_PIPELINE_ARGS = ("source_image", "takeoff", "anchor", "places")


def gridmap_parameters(patrol_map: Any) -> dict[str, Any]:
    """The gridmap pipeline's parameters a shipped map was made with (its metadata)."""
    pipeline = dict((patrol_map.metadata or {}).get("pipeline") or {})
    if not pipeline or patrol_map.folder is None:
        raise ValueError(f"map {patrol_map.name!r} was not made by the gridmap pipeline (no 'pipeline' "
                         f"in its metadata.json); load a map folder made by etnapatrol gridmap")
    return {k: v for k, v in pipeline.items() if k not in _NOT_PIPELINE_ARGS}


def gridmap_stages(patrol_map: Any, **overrides: Any) -> Any:
    """Run the gridmap pipeline (thesis 4.1.1) again on a map's source image, with its own
    parameters changed by ``overrides`` (``hsv_ranges``, ``median_ksize``, ``cell_size_m``,
    ``fill_threshold``...); returns the :class:`~etnapatrol.problem.gridmap.GridmapResult`."""
    from ..problem.gridmap import compute_gridmap, read_image

    params = gridmap_parameters(patrol_map)
    source = Path(patrol_map.folder) / patrol_map.metadata["pipeline"]["source_image"]
    params.update(overrides)
    return compute_gridmap(read_image(source), source=str(source), **params)


def gridmap_explorer(patrol_map: Any):
    """JupyterLab widgets (ipywidgets) that move the first HSV range, the median kernel and the
    cell size of a map's pipeline and redraw the four stages (Fig. 4.4). Returns the widget box."""
    import ipywidgets as widgets
    from IPython.display import Image, display

    from .. import plotting
    from ..problem.maps import MapError

    params = gridmap_parameters(patrol_map)
    (lo, hi), *others = [tuple(map(tuple, r)) for r in params["hsv_ranges"]]
    names = ("H", "S", "V")
    limits = (179, 255, 255)
    sliders = [widgets.IntRangeSlider(value=(lo[i], hi[i]), min=0, max=limits[i], description=f"{names[i]} range",
                                      continuous_update=False) for i in range(3)]
    ksize = widgets.IntSlider(value=params["median_ksize"], min=1, max=15, step=2, description="median",
                              continuous_update=False)
    cell = widgets.FloatSlider(value=params["cell_size_m"], min=200, max=1500, step=50, description="cell (m)",
                               continuous_update=False)
    out = widgets.Output()

    def redraw(*_):
        ranges = [((sliders[0].value[0], sliders[1].value[0], sliders[2].value[0]),
                   (sliders[0].value[1], sliders[1].value[1], sliders[2].value[1]))] + list(others)
        out.clear_output(wait=True)
        with out:
            try:
                result = gridmap_stages(patrol_map, hsv_ranges=ranges, median_ksize=int(ksize.value),
                                        cell_size_m=float(cell.value))
            except MapError as exc:
                print(exc)
                return
            # A PNG, not the Figure: shows whatever matplotlib backend the kernel runs.
            display(Image(data=plotting.figure_png(plotting.gridmap_pipeline(result, ranges,
                                                                             median_ksize=int(ksize.value)))))

    for w in (*sliders, ksize, cell):
        w.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox(sliders), widgets.HBox([ksize, cell]), out])


def manual_walk(patrol_map: Any, moves: int = 40, seed: int = 0, relevance: str = "interest") -> Any:
    """R after a short random legal walk from the take-off cell (as in the thesis' manual mode,
    Fig. 4.6): returns the env, whose ``relative_interest()`` is the heat map."""
    from ..problem.env import PatrolEnv

    env = PatrolEnv(map=patrol_map, relevance=relevance, obs="position", start="takeoff", max_steps=max(moves, 1))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(moves):
        legal = np.flatnonzero(env.action_masks())
        env.step(int(rng.choice(legal)))
    return env
