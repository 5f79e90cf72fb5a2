"""The study registry and the small functions the notebooks call."""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap, study


def test_registry_covers_every_thesis_figure_and_table():
    expected = {"4.1", "4.3", "4.4", "4.5", "4.6", "table5.1", "table5.2"} | {f"5.{i}" for i in range(1, 35)}
    assert set(study.THESIS_FIGURE_IDS) == expected
    assert expected <= set(study.FIGURES)
    assert "4.2" not in study.FIGURES  # the sign convention drawing is no result


def test_figure_files_are_stable_and_unique():
    files = [f.file for f in study.FIGURES.values()]
    assert len(files) == len(set(files))
    assert study.FIGURES["5.15"].file == "fig5_15_dqn_vs_ddqn_training.png"
    for fig_id, spec in study.FIGURES.items():
        if spec.is_table:
            assert re.fullmatch(r"table[0-9a-z_]+", spec.file), spec.file
            assert spec.relpath() == f"tables/{spec.file}.md"
        else:
            stem = "fig" + fig_id.replace(".", "_") if not fig_id.startswith("beyond") else "fig_beyond"
            assert spec.file.startswith(stem + "_") and spec.file.endswith(".png"), spec.file
        assert spec.notebook in study.NOTEBOOKS


def test_every_notebook_makes_figures_and_the_issue_assigns_them():
    by_notebook = {nb: {f.id for f in study.figures_of(nb)} for nb in study.NOTEBOOKS}
    assert {"4.1", "4.3", "4.4", "4.5", "4.6", "5.1", "5.13", "5.30", "5.31", "5.32"} == by_notebook["01_gridmap"]
    assert {f"5.{i}" for i in range(2, 13)} == by_notebook["02_state_representations"]
    assert {f"5.{i}" for i in range(14, 19)} == by_notebook["03_dqn_vs_ddqn"]
    assert {f"5.{i}" for i in range(19, 30)} | {"table5.1", "table5.2"} <= by_notebook["04_hyperparameters"]
    assert {"5.33", "5.34"} == by_notebook["05_alps_transfer"]
    assert by_notebook["06_beyond"]
    with pytest.raises(ValueError, match="unknown notebook"):
        study.figures_of("07_nothing")


def test_thesis_numbers_from_the_text():
    assert study.FIGURES["5.18"].thesis_numbers == {"DDQN: kappa (max)": 0.91, "DDQN: T_eff (min)": 73}
    assert study.FIGURES["5.29"].thesis_numbers["tuned: best test kappa"] == 0.90
    assert study.FIGURES["5.33"].thesis_numbers == {"Etna: kappa (mean)": 0.82, "Alps: kappa (mean)": 0.80,
                                                   "Alps / Etna T_eff": 1.15}
    assert study.FIGURES["5.8"].thesis_numbers["rgb: max reward"] == 64
    assert study.FIGURES["5.34"].thesis_numbers == {"Alps: kappa (max)": 0.85}


def test_experiments_follow_the_thesis():
    ex = study.EXPERIMENTS
    assert (ex["dqn_position"].obs, ex["dqn_position"].relevance, ex["dqn_position"].preset) == \
        ("position", "homogeneous", "dqn")
    assert [v for v, _ in study.SWEEPS["batch_size"].points] == [32, 64, 128, 256, 512]
    assert [v for v, _ in study.SWEEPS["learning_rate"].points] == [1e-1, 1e-2, 1e-3, 1e-4]
    assert [v for v, _ in study.SWEEPS["epsilon_decay"].points] == [2e-3, 1e-3, 7e-4]
    assert [v for v, _ in study.SWEEPS["network_size"].points] == [2.0, 1.0, 0.5, 0.25, 0.1]
    for sweep in (*study.SWEEPS.values(), *study.REWARD_SWEEPS.values()):
        assert dict(sweep.points)[sweep.nominal] == "ddqn_interest"  # the nominal run is shared
        for value, name in sweep.points:
            if name != "ddqn_interest":
                e = ex[name]
                assert dict(e.agent or e.env) == {sweep.parameter: value}
    for names in study.NOTEBOOK_EXPERIMENTS.values():
        assert set(names) <= set(ex)


def test_runs_are_shared_between_notebooks_through_the_cache():
    nb3 = study.notebook_run_configs("03_dqn_vs_ddqn", "smoke", [0])
    nb4 = study.notebook_run_configs("04_hyperparameters", "smoke", [0])
    nb5 = study.notebook_run_configs("05_alps_transfer", "smoke", [0])
    assert nb3["ddqn_interest"][0].run_hash() == nb4["ddqn_interest"][0].run_hash()
    assert nb4["tuned_etna"][0].run_hash() == nb5["tuned_etna"][0].run_hash()
    tuned = nb4["tuned_etna"][0].agent
    assert (tuned.batch_size, tuned.learning_rate, tuned.epsilon_decay, tuned.memory_size, tuned.gamma) == \
        (32, 1e-4, 2e-3, 1000, 0.99)  # Table 5.2 (at the thesis scale; the budget scales the decay)
    hashes = [c.run_hash() for cs in nb4.values() for c in cs]
    assert len(hashes) == len(set(hashes))
    assert nb4["ddqn_illegal_penalty_10"][0].env["illegal_penalty"] == 10.0


def test_eval_episodes_by_budget():
    assert study.eval_episodes("quick", 500) == 500
    assert study.eval_episodes("thesis") == 20
    assert study.eval_episodes("smoke", 500) == 8


def test_setup_checks_its_parameters(tmp_path):
    ctx = study.setup("02_state_representations", budget="smoke", seeds=[1, 2], results_dir="res",
                      base_dir=tmp_path)
    assert ctx.results_dir == (tmp_path / "res").resolve()
    assert ctx.runs_dir == (tmp_path / "runs").resolve()
    assert (ctx.results_dir / "figures").is_dir() and ctx.seeds == (1, 2)
    with pytest.raises(ValueError, match="unknown budget"):
        study.setup("02_state_representations", budget="quik", results_dir=tmp_path)
    with pytest.raises(ValueError, match="seeds"):
        study.setup("02_state_representations", seeds=[], results_dir=tmp_path)
    with pytest.raises(ValueError, match="workers"):
        study.setup("02_state_representations", workers=0, results_dir=tmp_path)


def test_record_figure_writes_and_replaces(tmp_path):
    first = study.record_figure("5.18", tmp_path, ours={"DDQN: kappa (max)": np.float64(0.8)}, budget="smoke", seeds=[0])
    assert first["file"] == "figures/fig5_18_dqn_vs_ddqn_merit.png" and first["notebook"] == "03_dqn_vs_ddqn"
    study.record_figure("5.18", tmp_path, ours={"DDQN: kappa (max)": 0.85}, budget="quick", seeds=[0, 1])
    study.record_figure("5.14", tmp_path, ours={}, budget="quick", seeds=[0])
    records = json.loads((tmp_path / "records" / "03_dqn_vs_ddqn.json").read_text())
    assert set(records) == {"5.18", "5.14"}
    assert records["5.18"]["ours"] == {"DDQN: kappa (max)": 0.85} and records["5.18"]["budget"] == "quick"
    rows = study.comparison_rows(records["5.18"])
    assert rows[0] == ("DDQN: kappa (max)", "0.91", "0.85") and rows[1] == ("DDQN: T_eff (min)", "73", "-")
    with pytest.raises(KeyError, match="did you mean '5.18'"):
        study.record_figure("5.188", tmp_path, budget="smoke", seeds=[0])


def test_publish_saves_under_the_registry_name(tmp_path):
    from etnapatrol import plotting

    ctx = study.setup("01_gridmap", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs")
    m = PatrolMap.from_arrays(np.ones((3, 3)), name="tiny")
    shown = ctx.publish("4.1", plotting.grid_map(m), ours=study.map_numbers(m))
    assert (tmp_path / "r" / "figures" / "fig4_1_gridmap.png").exists()
    assert "data:image/png;base64," in shown._repr_html_()
    assert "| grid (rows x cols) |  | 3 x 3 |" in shown.markdown()
    with pytest.raises(ValueError, match="belongs to notebook 03"):
        ctx.publish("5.15", plotting.grid_map(m))
    with pytest.raises(ValueError, match="is a table"):
        study.setup("04_hyperparameters", results_dir=tmp_path / "r").publish("table5.1")
    assert "run it first" in ctx.show("5.30")
    assert ctx.show("4.1").entry["id"] == "4.1"


def _result(kappa, t_eff):
    return SimpleNamespace(metrics={"kappa": np.asarray(kappa, float), "t_eff": np.asarray(t_eff, float)},
                           n_episodes=len(kappa))


def test_merit_numbers_by_hand():
    numbers = study.merit_numbers({"A": [_result([0.5, 0.7], [80, 60]), _result([0.6, 0.6], [70, 70])]})
    assert numbers["A: kappa (mean)"] == pytest.approx(0.6)
    assert numbers["A: kappa (max)"] == pytest.approx(0.7)
    assert numbers["A: T_eff (min)"] == pytest.approx(60)
    # two seeds with the same mean: the interval over seeds has no width, whatever the episodes do
    assert numbers["A: kappa (95% CI over 2 seeds)"] == [pytest.approx(0.6), pytest.approx(0.6)]
    assert numbers["A: kappa (seed means)"] == [0.6, 0.6] and "A: kappa (95% CI)" not in numbers
    low, high = study.merit_numbers({"A": _result([0.5, 0.7], [80, 60])})["A: kappa (95% CI)"]
    assert 0.5 <= low <= 0.6 <= high <= 0.7  # one seed: over its episodes
    s = study.pooled_summary([_result([0.5, 0.7], [1, 1]), _result([0.6, 0.6], [1, 1])], "kappa")
    assert s["n_seeds"] == 2 and s["seed_ci_low"] == pytest.approx(0.6) == s["seed_ci_high"]
    assert (s["ci_low"], s["ci_high"]) == (s["seed_ci_low"], s["seed_ci_high"])
    assert s["episode_ci_low"] < 0.6 < s["episode_ci_high"]
    # seeds 0.5 and 0.7: the percentile bootstrap over the two seed means stays within [0.5, 0.7]
    # (a Student-t interval would be 0.6 -/+ 1.27: [-0.67, 1.87], outside kappa's range)
    s = study.pooled_summary([_result([0.5], [1]), _result([0.7], [1])], "kappa")
    assert 0.5 <= s["ci_low"] < 0.6 < s["ci_high"] <= 0.7
    ratio = study.transfer_numbers([_result([0.8], [100])], [_result([0.8], [115])])["Alps / Etna T_eff"]
    assert ratio == pytest.approx(1.15)


def test_training_numbers_by_hand():
    env = PatrolEnv(map=PatrolMap.from_arrays(np.ones((2, 5)), name="strip"), obs="position")
    run = SimpleNamespace(episodes={"reward": np.array([-3.0, 2.0, 1.0]),
                                    "filtered_reward": np.array([-3.0, -2.75, -2.5625]),
                                    "coverage": np.array([0.2, 0.6, 0.4])}, make_env=lambda: env)
    n = study.training_numbers("X", [run])
    assert n == {"X: max reward": 2.0, "X: max filtered reward": -2.56, "X: final filtered reward": -2.56,
                 "X: max cells visited": 6.0, "X: episodes": 3}  # 0.6 of the 10 cells


class _SouthOnTopHalf:
    """Position policy: S where row/(H-1) < 0.5, else E (a known answer for preferred_directions)."""

    def predict(self, obs, deterministic=True):
        obs = np.asarray(obs)
        return np.where(obs[:, 0] < 0.5, 4, 2), None


def test_preferred_directions_and_their_numbers():
    grid = np.ones((3, 3), dtype=int)
    grid[2, 2] = 0
    m = PatrolMap.from_arrays(grid, name="l")
    actions = study.preferred_directions(_SouthOnTopHalf(), m)
    np.testing.assert_array_equal(actions, [[4, 4, 4], [2, 2, 2], [2, 2, -1]])
    numbers = study.direction_numbers(actions, m)
    # E from (1,2) and (2,1)->(2,2) outside the area / off the grid; (2,1) E lands on the hole.
    assert numbers["directions used"] == 2
    assert numbers["cells whose greedy move is illegal"] == 2
    assert numbers["most frequent direction"].startswith("E (6")  # 5 of 8 cells


def test_replay_episode_matches_evaluation():
    from etnapatrol.classical import make_baseline
    from etnapatrol.measures.evaluation import evaluate_policy

    env = PatrolEnv(map="etna", obs="position", max_steps=40)
    res = evaluate_policy(make_baseline("greedy"), env, n_episodes=3, seed=5)
    replay = study.replay_episode(make_baseline("greedy"), env, seed=5 + 2)
    assert replay.metrics["kappa"] == pytest.approx(res.metrics["kappa"][2])
    np.testing.assert_array_equal(replay.visit_counts, res.visit_counts[2])
    assert replay.rgb.shape == (3, 16, 15)  # the RGB state is drawn even for a position env
    assert not env.patrol_map.grid[0, 0] and tuple(replay.rgb[:, 0, 0]) == (0.0, 1.0, 0.0)  # outside: green


def test_tables():
    table = study.network_size_table()
    assert [row[:4] for row in table.rows] == [["x2", 16, 2048, 2048], ["x1 (nom.)", 8, 1024, 1024],
                                              ["x0.5", 4, 512, 512], ["x0.25", 2, 256, 256], ["x0.1", 1, 128, 128]]
    assert table.rows[1][4] == "1,354,344"
    tuned = study.tuned_table("quick")
    row = {r[0]: r for r in tuned.rows}
    assert row["Batch Size"][1:3] == [32, 32]
    from etnapatrol.runs.budgets import BUDGETS

    # the decay is scaled to the quick budget's episodes (SPEC §5)
    assert float(row["epsilon-decay"][3]) == pytest.approx(2e-3 * 1500 / BUDGETS["quick"].episodes)


def test_gridmap_stages_reproduce_the_shipped_maps():
    from etnapatrol import load_map

    for name in ("etna", "alps"):
        m = load_map(name)
        stages = study.gridmap_stages(m)
        np.testing.assert_array_equal(stages.grid, m.grid)
    coarse = study.gridmap_stages(load_map("etna"), cell_size_m=1000.0)
    assert coarse.grid.shape == (8, 8)  # ceil(7900 / 1000) x ceil(7400 / 1000), eq. 4.1


def test_manual_walk_leaves_a_trail():
    env = study.manual_walk("etna", moves=10, seed=1)
    assert env.elapsed_steps == 10
    assert env.relative_interest()[env.agent_cell] == 0.0  # S = 0 under the agent (eq. 4.2)


def test_kept_weights_round_trip(tmp_path):
    from etnapatrol.measures.evaluation import evaluate_policy
    from etnapatrol.runs.training import train

    run = train(study.EXPERIMENTS["dqn_position"].run_config("smoke", 0), tmp_path / "runs", progress=False)
    ctx = study.setup("02_state_representations", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs")
    (path,) = ctx.keep_weights("dqn_position", [run])
    assert path.name == "dqn_position-smoke-seed0-best.pt"
    listing = json.loads((tmp_path / "r" / "records" / "02_state_representations.weights.json").read_text())
    assert listing[path.name]["run"] == run.hash
    policy, env = study.load_kept_policy(path)
    original = run.load_agent("best").policy("best")
    a = evaluate_policy(policy, env, n_episodes=3)
    b = evaluate_policy(original, run.make_env(), n_episodes=3)
    np.testing.assert_array_equal(a.paths, b.paths)
    with pytest.raises(ValueError, match="not a kept policy"):
        study.load_kept_policy(run.agent_path)


def test_kept_weights_follow_the_notebooks_records_budget(tmp_path):
    """A kept file of a larger budget beside them (one thesis-budget seed kept with a quick study)
    does not send this budget's weights to scratch; the notebook's figure records of a larger
    budget do."""
    from etnapatrol.runs.training import train
    from etnapatrol.study.figures import figures_of
    from etnapatrol.study.records import record_figure

    run = train(study.EXPERIMENTS["dqn_position"].run_config("smoke", 0), tmp_path / "runs", progress=False)
    results = tmp_path / "r"
    listing_path = results / "records" / "02_state_representations.weights.json"
    listing_path.parent.mkdir(parents=True)
    listing_path.write_text(json.dumps({"dqn_position-thesis-seed0-best.pt": {
        "experiment": "dqn_position", "run": "0" * 12, "budget": "thesis", "seed": 0, "weights": "best",
        "file": "weights/dqn_position-thesis-seed0-best.pt", "bytes": 1}}))
    ctx = study.setup("02_state_representations", results_dir=results, runs_dir=tmp_path / "runs")
    (path,) = ctx.keep_weights("dqn_position", [run])
    assert path == results / "weights" / "dqn_position-smoke-seed0-best.pt"
    assert set(json.loads(listing_path.read_text())) == {"dqn_position-thesis-seed0-best.pt", path.name}

    record_figure(figures_of("02_state_representations")[0].id, results, ours={}, budget="study", seeds=[0], note=None)
    (path,) = ctx.keep_weights("dqn_position", [run])
    assert path == results / "executed" / "scratch-smoke" / "weights" / "dqn_position-smoke-seed0-best.pt"


def test_gridmap_explorer_widgets_redraw():
    from etnapatrol import load_map

    box = study.gridmap_explorer(load_map("etna"))
    h_range = box.children[0].children[0]
    assert h_range.value == (0, 14)  # the Etna area's hue range in its metadata
    h_range.value = (0, 20)  # moving a slider runs the pipeline again without error
    box.children[1].children[0].value = 3


def test_a_smaller_budget_never_overwrites_a_larger_ones_figure(tmp_path):
    from etnapatrol import plotting

    m = PatrolMap.from_arrays(np.ones((3, 3)), name="tiny")
    quick = study.setup("01_gridmap", budget="quick", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs")
    quick.publish("4.1", plotting.grid_map(m), ours={"flyable cells": 9})
    before = (tmp_path / "r" / "figures" / "fig4_1_gridmap.png").read_bytes()
    smoke = study.setup("01_gridmap", budget="smoke", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs")
    shown = smoke.publish("4.1", plotting.grid_map(PatrolMap.from_arrays(np.ones((2, 2)), name="other")))
    assert (tmp_path / "r" / "figures" / "fig4_1_gridmap.png").read_bytes() == before
    assert study.read_records(tmp_path / "r")["4.1"]["budget"] == "quick"
    assert (tmp_path / "r" / "executed" / "scratch-smoke" / "figures" / "fig4_1_gridmap.png").exists()
    assert "Kept the quick-budget result" in shown.markdown()
    study.setup("01_gridmap", budget="thesis", results_dir=tmp_path / "r").publish("4.1", plotting.grid_map(m))
    assert study.read_records(tmp_path / "r")["4.1"]["budget"] == "thesis"  # a larger budget replaces it


def test_budget_agent_overrides_apply_to_every_run_of_that_budget(monkeypatch):
    monkeypatch.setitem(study.BUDGET_AGENT_OVERRIDES, "smoke", {"bf16": True, "batch_size": 64})
    smoke = study.EXPERIMENTS["ddqn_batch_size_32"].run_config("smoke", 0).agent
    assert smoke.bf16 and smoke.batch_size == 32  # the experiment's own value wins
    assert not study.EXPERIMENTS["ddqn_batch_size_32"].run_config("quick", 0).agent.bf16


def test_drl_vs_baselines_note_reads_the_intervals():
    drl = {"etna": [_result([0.80, 0.82, 0.84, 0.81], [70, 72, 74, 71])]}
    classical = {"etna": {"tour": _result([1.0, 1.0, 1.0, 1.0], [58, 59, 58, 59]),
                          "random": _result([0.6, 0.62, 0.58, 0.6], [70, 71, 69, 70])}}
    note = study.drl_vs_baselines_note(drl, classical)
    assert "best classical policy (tour) at kappa 1.00" in note
    assert "worse in kappa and worse in T_eff" in note


def test_anchor_sentences_read_a_t_eff_won_by_not_covering_as_no_win():
    """The results README's anchor sentences: the anchors for T_eff and idleness are the classical
    policies that cover the area; a lower T_eff at a low kappa is called what it is."""
    ours = {}
    for label, (k, t, w) in {"tuned DDQN, etna": (0.10, 30.0, 280.0), "patrol DDQN, etna": (0.78, 62.0, 164.0),
                             "greedy, etna": (0.83, 58.0, 152.0), "tour, etna": (1.0, 58.5, 142.0),
                             "planner, etna": (1.0, 34.0, 157.0)}.items():
        ours.update({f"{label}: kappa (mean)": k, f"{label}: T_eff (mean)": t,
                     f"{label}: weighted_idleness (mean)": w})
    text = study.anchor_sentences({"ours": ours})
    assert "etna, tuned DDQN: kappa 0.100 against 1.000 (tour): does not beat it" in text
    assert "T_eff 30.0 against 34.0 (planner): lower, but at kappa 0.10" in text  # greedy (0.83) is no anchor
    assert "weighted idleness 164.0 against 142.0 (tour): does not beat it" in text
    rows = dict(study.anchor_rows({"ours": ours}))
    assert rows["planner, etna"] == ["1.000", "34.0", "157.0"]


def test_the_study_modules_share_only_public_names():
    """One module per job (issue 11): a study module imports only the public names of another,
    names all its own functions and classes in its __all__, and the package re-exports them."""
    import ast
    import importlib
    from pathlib import Path

    for path in sorted(Path(study.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                assert not [a.name for a in node.names if a.name.startswith("_")], (path.name, node.module)
        if path.stem != "__init__":
            module = importlib.import_module(f"etnapatrol.study.{path.stem}")
            own = {name for name, value in vars(module).items()
                   if not name.startswith("_") and getattr(value, "__module__", None) == module.__name__}
            assert own <= set(module.__all__), (path.name, own - set(module.__all__))
            # reproduce is the study's runner, a floor above the rest: its names stay its own
            if path.stem != "reproduce":
                assert set(module.__all__) <= set(study.__all__)
    assert all(hasattr(study, name) for name in study.__all__)


def test_the_context_trains_the_plan_reproduce_lists(tmp_path):
    """ctx.train() (no arguments) trains exactly the runs of reproduce's plan: the sweep points of
    04 at the first seed, its tuned DDQN at every seed."""
    from etnapatrol.study import reproduce

    seeds = [0, 1, 2, 3, 4]
    ctx = study.setup("04_hyperparameters", budget="quick", seeds=seeds, results_dir=tmp_path / "r")
    configs = ctx.run_configs()
    assert len(configs["tuned_etna"]) == 5 and len(configs["ddqn_batch_size_32"]) == 1
    planned = {r["hash"] for r in reproduce.plan("quick", only=["04"], seeds=seeds, runs_dir=tmp_path / "runs")}
    assert {c.run_hash() for cs in configs.values() for c in cs} == planned
    assert len(ctx.run_configs(names=["ddqn_batch_size_32"])["ddqn_batch_size_32"]) == 5  # asked for by name
