"""Plotting: every figure kind returns a Figure that saves to a PNG, and what it draws is the data
(filtered reward, intervals, arrow directions, colours), checked against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.quiver import Quiver

from etnapatrol import PatrolMap, plotting


@pytest.fixture(scope="module")
def small_map() -> PatrolMap:
    grid = np.array([[1, 1, 1, 0],
                     [1, 1, 1, 1],
                     [0, 1, 1, 1]])
    interest = np.where(grid, 128.0, 0.0)
    interest[0, 0] = 255.0
    return PatrolMap.from_arrays(grid, interest, name="small", takeoff=(1, 1))


def _is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_same_figure_gives_the_same_png(tmp_path, small_map):
    a = plotting.save_figure(plotting.interest_map(small_map), tmp_path / "sub" / "a.png")
    b = plotting.save_figure(plotting.interest_map(small_map), tmp_path / "b.png")
    assert _is_png(a) and a.read_bytes() == b.read_bytes()  # no timestamp in the file


def test_new_figure_needs_no_pyplot_backend():
    fig, ax = plotting.new_figure()
    assert isinstance(fig, Figure) and ax.figure is fig


def test_map_figures(small_map, tmp_path):
    for fig in (plotting.grid_map(small_map), plotting.interest_map(small_map, "homogeneous"),
                plotting.relative_interest_map(small_map.interest * 0.5, small_map, agent_cell=(1, 1))):
        assert isinstance(fig, Figure)
        assert _is_png(plotting.save_figure(fig, tmp_path / "f.png"))


def test_interest_map_masks_the_outside(small_map):
    fig = plotting.interest_map(small_map)
    image = fig.axes[0].images[0].get_array()
    assert image.mask[0, 3] and image.mask[2, 0] and not image.mask[0, 0]
    assert image[0, 0] == 255 and image[1, 1] == 128


def test_learning_curves_draw_the_thesis_filter_and_a_band():
    seeds = [{"reward": np.array([0.0, 1.0, 1.0]), "kappa": np.array([0.1, 0.2, 0.3])},
             {"reward": np.array([2.0, 1.0, 1.0]), "kappa": np.array([0.3, 0.2, 0.1])}]
    fig = plotting.learning_curves({"A": seeds}, metrics=("reward",), band="minmax")
    ax = fig.axes[0]
    lines = [ln for ln in ax.get_lines() if ln.get_linewidth() > 1.5]
    # f1 = r1; f_t = 0.95 f_(t-1) + 0.05 r_t. Seed 1: 0, 0.05, 0.0975; seed 2: 2, 1.95, 1.9025.
    np.testing.assert_allclose(lines[0].get_ydata(), [1.0, 1.0, 1.0])
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1
    verts = bands[0].get_paths()[0].vertices
    assert np.isclose(verts[:, 1].min(), 0.0) and np.isclose(verts[:, 1].max(), 2.0)
    # the default band: the 95% bootstrap interval of the mean over the seeds, within the seeds'
    # range (a Student-t band of two seeds would reach 1 -/+ 12.7 at episode 1: far outside 0..2)
    fig = plotting.learning_curves({"A": seeds}, metrics=("reward",))
    ax = fig.axes[0]
    verts = [c for c in ax.collections if isinstance(c, PolyCollection)][0].get_paths()[0].vertices
    assert 0.0 <= verts[:, 1].min() < 1.0 < verts[:, 1].max() <= 2.0
    assert "2 seeds, 95% band" in ax.get_legend_handles_labels()[1][0]
    assert "band: 95% bootstrap interval of the mean over seeds" in fig._suptitle.get_text()


def test_learning_curves_one_seed_has_no_band():
    fig = plotting.learning_curves({"A": {"reward": np.arange(5.0)}}, metrics=("reward",))
    assert not [c for c in fig.axes[0].collections if isinstance(c, PolyCollection)]
    with pytest.raises(ValueError, match="band"):
        plotting.learning_curves({"A": {"reward": np.arange(5.0)}}, metrics=("reward",), band="iqr")


def test_merit_bars_show_the_mean_and_its_interval():
    summary = {"kappa": {"mean": 0.5, "ci_low": 0.4, "ci_high": 0.7}, "t_eff": {"mean": 80.0, "ci_low": 70.0, "ci_high": 85.0}}
    fig = plotting.merit_bars({"A": summary})
    bar = fig.axes[0].patches[0]
    assert bar.get_height() == pytest.approx(0.5)
    segments = [c for c in fig.axes[0].collections if c.get_segments()]
    (x0, y0), (x1, y1) = segments[0].get_segments()[0]
    assert (y0, y1) == pytest.approx((0.4, 0.7))


def test_visited_cells_grey_white_green(small_map):
    visits = np.zeros(small_map.shape)
    visits[1, 1] = 2
    visits[1, 2] = 1
    fig = plotting.visited_cells(visits, small_map)
    img = fig.axes[0].images[0].get_array()
    assert np.allclose(img[0, 1], 1.0)                      # unvisited: white
    assert np.allclose(img[0, 3], (0.55, 0.8, 0.55))        # outside: green
    assert img[1, 1, 0] < img[1, 2, 0] < 1.0                # more visits, darker grey
    assert np.allclose(img[1, 1], img[1, 1, 0])


def test_preferred_directions_point_the_way_the_action_moves(small_map):
    actions = np.full(small_map.shape, -1)
    actions[1, 1] = 4   # S: row + 1
    actions[1, 2] = 2   # E: col + 1
    fig = plotting.preferred_directions(actions, small_map)
    ax = fig.axes[0]
    q = next(c for c in ax.collections if isinstance(c, Quiver))
    assert ax.yaxis_inverted()  # rows grow downwards, so a positive V points south on screen
    np.testing.assert_allclose(np.c_[q.U, q.V], [[0.0, 0.7], [0.7, 0.0]])


def test_rgb_state_and_episode_panels(small_map):
    rgb = np.zeros((3, *small_map.shape), dtype=np.float32)
    rgb[1][~small_map.grid] = 1.0
    replay = type("Replay", (), dict(rgb=rgb, visit_counts=np.ones(small_map.shape), agent_cell=(1, 1),
                                     relative_interest=small_map.interest,
                                     metrics={"kappa": 0.5, "t_eff": 12.0, "illegal_moves": 0}))()
    fig = plotting.episode_panels(replay, small_map)
    assert len([a for a in fig.axes if a.images]) == 3
    assert "kappa = 50%" in fig._suptitle.get_text()
    assert len([a for a in plotting.episode_panels(replay, small_map, include_rgb=False).axes if a.images]) == 2


def test_heatmap_panels(small_map):
    fig = plotting.heatmap_panels({"a": small_map.interest, "b": small_map.interest / 2}, small_map,
                                  subtitles={"a": "kappa 50%"})
    assert "kappa 50%" in fig.axes[0].get_title()
    fig = plotting.heatmap_panels({"a": np.ones(small_map.shape)}, small_map, kind="visits")
    assert fig.axes[0].images


def test_network_diagram_from_the_model():
    from etnapatrol.learning.networks import build_q_network, describe_network

    layers = describe_network(build_q_network("conv", (3, 16, 15), 8))
    fig = plotting.network_diagram({"x1": layers})
    texts = " ".join(t.get_text() for t in fig.axes[0].texts)
    assert "Conv2d + ELU" in texts and "8 x 6 x 6" in texts
    assert "1,354,344 parameters" in fig.axes[0].get_title()  # thesis Table 5.1 nominal size, ~1.35 M


def test_gridmap_figures_on_a_drawn_image():
    from etnapatrol.problem.gridmap import compute_gridmap

    image = np.zeros((40, 60, 3), dtype=np.uint8)
    image[5:35, 10:50] = (0, 0, 255)  # a red rectangle (BGR)
    ranges = [((0, 100, 100), (10, 255, 255))]
    result = compute_gridmap(image, cell_size_m=100, hsv_ranges=ranges, map_width_m=600, map_height_m=400,
                             median_ksize=3)
    for fig in (plotting.map_image(result), plotting.gridmap_pipeline(result, ranges, median_ksize=3),
                plotting.binary_vs_grid(result)):
        assert isinstance(fig, Figure)
    fig = plotting.gridmap_pipeline(result, ranges, median_ksize=3)
    assert "50% of pixels" in fig.axes[1].get_title()  # 30 x 40 of 40 x 60 pixels


def test_table_files(tmp_path):
    table = plotting.Table(["size", "F"], [["x1", 8], ["x2", 16]], "Table 5.1")
    paths = plotting.write_table(table, tmp_path / "t")
    assert [p.name for p in paths] == ["t.csv", "t.md", "t.png"]
    assert paths[0].read_text() == "size,F\nx1,8\nx2,16\n"
    assert "| x2 | 16 |" in paths[1].read_text()
    assert _is_png(paths[2])
    with pytest.raises(ValueError, match="2 columns"):
        plotting.Table(["a", "b"], [[1]])


def test_a_policy_keeps_its_colour_across_figures_and_maps():
    from etnapatrol.plotting import POLICY_COLOURS, policy_colour

    assert policy_colour("greedy") == policy_colour("greedy, etna") == policy_colour("greedy, alps")
    assert policy_colour("tuned DDQN, Etna") == policy_colour("tuned DDQN, Alps") == POLICY_COLOURS["tuned ddqn"]
    assert policy_colour("DDQN") == POLICY_COLOURS["ddqn"] != policy_colour("tuned DDQN")
    assert policy_colour("planner-revisit") != policy_colour("planner")
    assert policy_colour("batch 32") == policy_colour("batch 32")  # unknown labels: from the name
    known = [policy_colour(n) for n in POLICY_COLOURS]
    assert len(set(known)) == len(known)  # no two known policies share a colour
    # a bar that is a map (5.33) is not drawn in the random walk's grey or any policy's colour
    assert policy_colour("Alps") == POLICY_COLOURS["alps"] and policy_colour("Etna") == POLICY_COLOURS["etna"]
    assert policy_colour("tuned DDQN, Alps") == POLICY_COLOURS["tuned ddqn"]  # a policy keeps its own


def test_seed_band_is_a_bootstrap_interval_within_the_values():
    import numpy as np

    from etnapatrol.plotting import seed_band

    values = np.array([[0.0, 0.1, 0.5], [0.02, 0.3, 0.6], [0.01, 0.2, 0.9]])
    lo, hi = seed_band(values)
    assert (lo >= values.min(0) - 1e-12).all() and (hi <= values.max(0) + 1e-12).all()
    assert (lo <= values.mean(0)).all() and (values.mean(0) <= hi).all()
