"""What a thesis merit figure shows (issue 18, item 6): the agents under the chosen reading with the
greedy test hatched beside them, the classical policies on the agents' own law as reference lines,
the thesis' marks, and a caption that says so when a best test's drone is stuck."""

from __future__ import annotations

import numpy as np
import pytest

from etnapatrol import plotting, study
from etnapatrol.classical import make_baseline
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.problem.env import PatrolEnv
from etnapatrol.runs.config import RunConfig
from etnapatrol.runs.training import train
from etnapatrol.study.beyond import StuckPolicy


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("merit")
    config = study.EXPERIMENTS["ddqn_interest"].run_config("smoke", 0)
    run = train(config, root / "runs", progress=False)
    run.record = study.write_record(run, root / "results")
    return root, config, run


def test_a_stuck_drone_gets_a_caption_and_a_patrol_none():
    env = PatrolEnv(map="etna", max_steps=60)
    stuck = evaluate_policy(StuckPolicy(), env, n_episodes=2)
    caption = study.stuck_caption(stuck)
    i = stuck.best_episode("kappa")
    last = tuple(int(v) for v in stuck.paths[i, -1])
    assert caption.startswith("The drone of this test is stuck")
    assert f"(row {last[0]}, col {last[1]})" in caption
    assert f"{int(stuck.metrics['illegal_moves'][i])} of its 60 moves are illegal" in caption
    assert study.stuck_caption(evaluate_policy(make_baseline("tour"), env, n_episodes=2)) is None


def test_a_two_cell_loop_is_stuck_too():
    env = PatrolEnv(map="etna", max_steps=40)
    result = evaluate_policy(make_baseline("tour"), env, n_episodes=1)
    a, b = result.paths[0, 20], result.paths[0, 21]
    result.paths[0, 21:] = np.where((np.arange(result.paths.shape[1] - 21) % 2 == 0)[:, None], b, a)
    caption = study.stuck_caption(result)
    assert f"its last 20 of 40 moves stay on cells" in caption and "illegal" not in caption


def test_the_merit_figure_draws_the_reading_the_strict_test_and_the_references(smoke_run):
    root, config, run = smoke_run
    greedy = study.evaluate_runs([run], 3, label="DDQN")
    merit = study.merit_comparison({"DDQN": ("ddqn_interest", [run], greedy)}, 3)
    assert merit.reading_recorded
    (reading,) = merit.bars["results"]["DDQN"]
    assert reading.extra["protocol"] == study.CHOSEN_READING["protocol"]
    assert reading.extra["start"] == study.CHOSEN_READING["start"]
    assert merit.bars["strict"]["DDQN"] == greedy
    # the references fly the agent's own environment, from the reading's start
    refs = merit.bars["references"]
    assert set(refs) == {"random walk", "greedy policy"}
    again = evaluate_policy(make_baseline("greedy"), config.make_env(obs="position"), n_episodes=3,
                            start=study.CHOSEN_READING["start"])
    np.testing.assert_array_equal(refs["greedy policy"][0].metrics["kappa"], again.metrics["kappa"])
    assert merit.numbers["DDQN, greedy test: kappa (mean)"] == pytest.approx(greedy[0].metrics["kappa"].mean(), abs=1e-4)
    fig = plotting.merit_bars(**merit.bars)
    ax = fig.axes[0]
    hatched = [p for p in ax.patches if p.get_hatch()]
    assert len(ax.patches) == 2 and len(hatched) == 1
    assert len(ax.get_lines()) >= 2  # the two dashed reference lines (and the error bars)
    assert "greedy test" in fig._suptitle.get_text()


def test_without_the_reading_recorded_the_figure_says_so_and_trains_nothing(smoke_run):
    root, config, run = smoke_run
    greedy = study.evaluate_runs([run], 2, seed=4, label="DDQN")
    record = study.open_record(root / "results", config)
    record.record = run.record
    record.weights_source = lambda: pytest.fail("trained again for the thesis protocol")
    assert study.evaluate_reading([record], 2) is None
    merit = study.merit_comparison({"DDQN": ("ddqn_interest", [record], greedy)}, 2)
    assert not merit.reading_recorded and merit.bars["strict"] is None
    assert merit.bars["results"]["DDQN"] == greedy
    assert "not recorded" in merit.bars["protocol"]


def test_thesis_marks_are_the_thesis_means_of_each_bar():
    marks = study.thesis_marks({"position": "dqn_position", "RGB": "dqn_rgb", "DDQN": "ddqn_interest"})
    claims = {(c.experiment, c.metric): c.thesis for c in study.THESIS_CLAIMS
              if c.statistic == "mean" and c.bound == "=" and not c.ratio_to}
    assert marks["RGB"] == {"kappa": claims[("dqn_rgb", "kappa")]}
    assert marks["position"]["t_eff"] == claims[("dqn_position", "t_eff")]
    assert "DDQN" not in marks  # the thesis gives DDQN's best test only, not a bar's height


def test_greedy_flies_again_on_each_agents_own_law():
    from types import SimpleNamespace

    runs = {f"{name}_etna": [SimpleNamespace(config=study.EXPERIMENTS[f"{name}_etna"].run_config("smoke", 0))]
            for name in ("tuned", "patrol")}
    thesis_law = {"etna": {"greedy": evaluate_policy(make_baseline("greedy"), PatrolEnv(map="etna", max_steps=30),
                                                     n_episodes=2)}}
    out = study.classical_on_agents_laws(thesis_law, runs, {"tuned DDQN": "tuned", "patrol DDQN": "patrol"}, 2,
                                         max_steps=30)
    assert set(out["etna"]) == {"greedy", "greedy on patrol DDQN's law"}  # tuned learns the thesis' law
    law = {k: v for k, v in runs["patrol_etna"][0].config.env_kwargs().items()
           if k not in ("map", "obs", "relevance", "max_steps")}
    assert law  # the patrol preset's own reward law
    env = PatrolEnv(map="etna", relevance=runs["patrol_etna"][0].config.env_kwargs()["relevance"], max_steps=30, **law)
    again = evaluate_policy(make_baseline("greedy"), env, n_episodes=2)
    np.testing.assert_array_equal(out["etna"]["greedy on patrol DDQN's law"].metrics["return"], again.metrics["return"])
    assert not np.array_equal(again.metrics["return"], thesis_law["etna"]["greedy"].metrics["return"])


def test_a_figure_names_the_seeds_each_arm_was_trained_with(tmp_path):
    from types import SimpleNamespace

    def runs(*seeds):
        return [SimpleNamespace(config=SimpleNamespace(seed=s)) for s in seeds]

    assert study.seeds_by_label({"a": runs(1, 0), "b": runs(0, 1)}) == [0, 1]
    mixed = study.seeds_by_label({"nominal": runs(0, 1, 2, 3, 4), "batch 32": runs(0)})
    assert mixed == {"nominal": [0, 1, 2, 3, 4], "batch 32": [0]}
    entry = study.record_figure("5.20", tmp_path, ours={}, budget="smoke", seeds=mixed)
    assert entry["seeds"] == mixed


def test_sweep_labels_do_not_run_into_each_other():
    ticks = plotting._tick_labels(["epsilon-decay 0.002, rescaled: 0.037", "epsilon-decay 0.0007 (nom.), rescaled: 0.013"],
                                  "epsilon-decay")
    assert ticks[0].startswith("0.002") and all(len(line) <= 16 for t in ticks for line in t.split("\n"))
    assert plotting._tick_labels(["DQN"], None) == ["DQN"]


def test_each_maps_references_lie_over_its_own_bar():
    from matplotlib.collections import LineCollection

    etna = evaluate_policy(make_baseline("random"), PatrolEnv(map="etna", max_steps=30), n_episodes=2)
    alps = evaluate_policy(make_baseline("random"), PatrolEnv(map="alps", max_steps=30), n_episodes=2)
    fig = plotting.merit_bars({"Etna": etna, "Alps": alps}, references={"random walk, Etna": etna,
                                                                        "random walk, Alps": alps})
    segments = [c for c in fig.axes[0].collections if isinstance(c, LineCollection) and c.get_linestyle()[0][1]]
    spans = sorted(tuple(np.round(seg[:, 0], 2)) for c in segments for seg in c.get_segments())
    assert spans == [(-0.48, 0.48), (0.52, 1.48)]
