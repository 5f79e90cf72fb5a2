"""The ``smoke`` budget trains (issue 12, item 5; issue 10): DQN and DDQN differ at it, its run
folders stay small, and the larger budgets' runs keep their hashes."""

from __future__ import annotations

import numpy as np
import pytest

from etnapatrol import plotting, study
from etnapatrol.learning.config import DQNConfig
from etnapatrol.runs.budgets import BUDGETS, SMOKE_BATCH_SIZE
from etnapatrol.runs.config import RunConfig, scale_agent_config
from etnapatrol.runs.executors import train_many

SMOKE = BUDGETS["smoke"]
#: The nominal RGB network on Etna's 16 x 15 grid (thesis 5.1.1, Table 5.1 x1), counted by hand:
#: conv 3 -> 8 filters of 5 x 5 (608), a 6 x 6 x 8 = 288 flat layer, then 288 -> 1024 (295,936),
#: 1024 -> 1024 (1,049,600), 1024 -> 8 (8,200).
NOMINAL_PARAMETERS = 608 + 295_936 + 1_049_600 + 8_200


def test_the_larger_budgets_keep_their_run_hashes():
    """The smoke change leaves every cached quick and thesis run where it is."""
    assert RunConfig.create(map="etna", preset="tuned", budget="thesis").run_hash() == "3c291e53653b"
    assert RunConfig.create(map="etna", preset="tuned", budget="quick").run_hash() == "299efd8c6780"
    assert RunConfig.create(map="etna", preset="ddqn", budget="quick").run_hash() == "54434043f993"


def test_smoke_fills_its_batch_early_and_takes_gradient_steps():
    moves = SMOKE.episodes * SMOKE.max_steps
    for preset in ("dqn", "ddqn", "tuned"):
        config = scale_agent_config(DQNConfig.preset(preset), SMOKE)
        assert config.batch_size == SMOKE_BATCH_SIZE
        # one gradient step per move once the memory holds a batch: 120 - 16 + 1 = 105 steps
        assert moves - config.batch_size + 1 >= 100


@pytest.fixture(scope="module")
def nb3_smoke(tmp_path_factory):
    """Notebook 03's two runs at smoke, trained as its training cell does (StudyContext.train)."""
    root = tmp_path_factory.mktemp("smoke")
    ctx = study.setup("03_dqn_vs_ddqn", budget="smoke", results_dir=root / "results", runs_dir=root / "runs")
    return ctx, ctx.train()


def test_dqn_and_ddqn_differ_in_fig_5_15_at_smoke(nb3_smoke):
    ctx, runs = nb3_smoke
    dqn, ddqn = runs["dqn_interest"][0], runs["ddqn_interest"][0]
    assert dqn.load_agent("last").gradient_steps == SMOKE.episodes * SMOKE.max_steps - SMOKE_BATCH_SIZE + 1
    figure = plotting.learning_curves({"DQN": runs["dqn_interest"], "DDQN": runs["ddqn_interest"]})
    curves = {line.get_label(): np.asarray(line.get_ydata()) for ax in figure.axes for line in ax.get_lines()
              if line.get_label() in ("DQN", "DDQN")}
    assert set(curves) == {"DQN", "DDQN"}
    assert not np.array_equal(curves["DQN"], curves["DDQN"])
    assert not np.array_equal(dqn.episodes["filtered_reward"], ddqn.episodes["filtered_reward"])


def test_a_smoke_run_folder_keeps_only_what_a_finished_run_needs(nb3_smoke):
    """No checkpoint once done (a finished run never resumes); agent.pt holds the last, target and
    best weights of the nominal network (3 x 1,354,344 float32 = 16.25 MB) and a small header."""
    ctx, runs = nb3_smoke
    for run in (runs["dqn_interest"][0], runs["ddqn_interest"][0]):
        files = {p.name: p.stat().st_size for p in run.path.iterdir() if not p.name.startswith(".")}
        assert set(files) == {"agent.pt", "config.json", "done.json", "episodes.csv"}
        weights = 3 * 4 * NOMINAL_PARAMETERS
        assert weights <= files["agent.pt"] <= weights + 100_000
        assert sum(files.values()) <= weights + 120_000


def test_train_many_keeps_the_checkpoint_unless_told(tmp_path):
    config = RunConfig.create(map="etna", preset="tuned", obs="position", budget="smoke", agent={"network_size": 0.1})
    kept, = train_many([config], tmp_path / "a", workers=1, progress=False)
    dropped, = train_many([config], tmp_path / "b", workers=1, progress=False, keep_checkpoint=False)
    assert (kept.path / "checkpoint.pt").exists() and not (dropped.path / "checkpoint.pt").exists()
    np.testing.assert_array_equal(kept.episodes["reward"], dropped.episodes["reward"])
