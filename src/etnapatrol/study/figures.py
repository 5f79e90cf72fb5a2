"""The figure registry: the study notebooks and, for every figure and table of the thesis (and
each ``beyond`` figure it does not have), a :class:`FigureSpec` with its stable file name, the
notebook that makes it, its caption and the thesis' own reported value where it gives one."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "FIGURES",
    "FigureSpec",
    "NOTEBOOKS",
    "THESIS_FIGURE_IDS",
    "check_notebook",
    "figure_spec",
    "figures_of",
]


#: The study notebooks, in the order ``etnapatrol reproduce`` runs them.
NOTEBOOKS: tuple[str, ...] = (
    "01_gridmap",
    "02_state_representations",
    "03_dqn_vs_ddqn",
    "04_hyperparameters",
    "05_alps_transfer",
    "06_beyond",
    "07_fleet",
)


@dataclass(frozen=True)
class FigureSpec:
    """One figure or table of the study.

    Attributes:
        id: the thesis' number (``"5.15"``, ``"table5.1"``) or ``"beyond.<name>"``.
        file: stable file name under ``results/figures/`` (a ``.png``) or, for a table, the stem
            of the ``.csv``/``.md``/``.png`` trio under ``results/tables/``.
        notebook: the notebook that makes it (a name of :data:`NOTEBOOKS`).
        caption: the thesis' caption (ours for a ``beyond`` figure).
        thesis_value: what the thesis reports beside it, in words, or None.
        thesis_numbers: the same as numbers (or short texts) keyed like our own numbers, so that
            the README can put them side by side.
    """

    id: str
    file: str
    notebook: str
    caption: str
    thesis_value: str | None = None
    thesis_numbers: Mapping[str, Any] = field(default_factory=dict)

    @property
    def is_table(self) -> bool:
        return self.file.startswith("table") or self.id.startswith("table")

    def relpath(self) -> str:
        """Path of the main file relative to the results folder (a table: its markdown file)."""
        return f"tables/{self.file}.md" if self.is_table else f"figures/{self.file}"

    def paths(self, results_dir: str | os.PathLike) -> list[Path]:
        """Every file the figure or table is written to."""
        root = Path(results_dir)
        if self.is_table:
            return [root / "tables" / f"{self.file}{ext}" for ext in (".csv", ".md", ".png")]
        return [root / "figures" / self.file]


def _fig(id, file, notebook, caption, thesis_value=None, **numbers) -> FigureSpec:
    return FigureSpec(id, file, notebook, caption, thesis_value, dict(numbers.pop("numbers", {})))


_NB1, _NB2, _NB3, _NB4, _NB5, _NB6, _NB7 = NOTEBOOKS

_FIGURE_LIST: list[FigureSpec] = [
    # ---- chapter 4 and the maps (notebook 01) ----
    _fig("4.1", "fig4_1_gridmap.png", _NB1, "Gridmap for the scenario."),
    _fig("4.3", "fig4_3_etna_map.png", _NB1, "Map for Mount Etna."),
    _fig("4.4", "fig4_4_gridmap_pipeline_etna.png", _NB1, "Gridmap generation program interface."),
    _fig("4.5", "fig4_5_binary_vs_grid_etna.png", _NB1,
         "Comparison between initial binary map and its discretization.",
         "a grid of 15 x 16 cells of about 500 m", numbers={"grid (rows x cols)": "16 x 15"}),
    _fig("4.6", "fig4_6_relative_interest_heatmap.png", _NB1, "Heatmap representation for R matrix.",
         "high interest in blue, recently visited cells warm"),
    _fig("5.1", "fig5_1_homogeneous_interest_etna.png", _NB1,
         "Map of absolute importance in the problem of homogeneous coverage."),
    _fig("5.13", "fig5_13_interest_etna.png", _NB1,
         "Map of absolute importance in the problem of non-homogeneous coverage.",
         "higher interest near the crater and the infrastructure"),
    _fig("5.30", "fig5_30_alps_map.png", _NB1, "Map for Swiss Alps."),
    _fig("5.31", "fig5_31_gridmap_pipeline_alps.png", _NB1,
         "Gridmap generation program interface for Swiss Alps case."),
    _fig("5.32", "fig5_32_interest_alps.png", _NB1,
         "Map of absolute importance in non-homogeneous coverage of Swiss Alps.",
         "one area disconnected, joined by cells of minimal interest"),
    # ---- 5.1: state representations (notebook 02) ----
    _fig("5.2", "fig5_2_network_position.png", _NB2, "Neural network with agent position as input."),
    _fig("5.3", "fig5_3_training_position.png", _NB2, "Results training with s as position.",
         "reward peak below 0, at most about 55 new cells; mean coverage of 20 games below 40%",
         numbers={"position: max reward": "< 0", "position: max cells visited": 55,
                  "position: kappa (mean)": "< 0.40"}),
    _fig("5.4", "fig5_4_preferred_directions.png", _NB2, "Map of preferred directions resulting from training.",
         "a vector map of closed loops with little inclination to explore"),
    _fig("5.5", "fig5_5_best_test_position.png", _NB2,
         "Result of best found test with 300 moves using training 1: (a) visited cells in gray, "
         "(b) the matrix R as an interpolated heat map."),
    _fig("5.6", "fig5_6_rgb_state.png", _NB2, "RGB image of the state considering the R matrix."),
    _fig("5.7", "fig5_7_network_rgb.png", _NB2,
         "Convolutional neural network with RGB image of the scenario as input."),
    _fig("5.8", "fig5_8_training_rgb.png", _NB2, "Results training with s as complete RGB.",
         "maximum reward 64; mean coverage of 20 games 62%",
         numbers={"rgb: max reward": 64, "rgb: kappa (mean)": 0.62}),
    _fig("5.9", "fig5_9_best_test_rgb.png", _NB2,
         "Result of best found test with 300 moves using training 2: (a) the RGB input, "
         "(b) visited cells in gray, (c) the matrix R as an interpolated heat map.",
         "80% of the area visited", numbers={"rgb: best test kappa": 0.80}),
    _fig("5.10", "fig5_10_position_vs_rgb_training.png", _NB2,
         "Comparison of training results with s as position and s as complete RGB.",
         "similar learning outcome; the RGB state covers more uniformly"),
    _fig("5.11", "fig5_11_position_vs_rgb_coverage.png", _NB2,
         "Coverage comparison for the 2 possible inputs to DQN algorithm with 300 moves patrolling.",
         "RGB covers more and more uniformly"),
    _fig("5.12", "fig5_12_position_vs_rgb_merit.png", _NB2,
         "Figures of merit comparison for the 2 possible inputs to DQN algorithm with 300 moves patrolling.",
         "RGB better in kappa and T_eff"),
    # ---- 5.2-5.3: DQN vs DDQN (notebook 03) ----
    _fig("5.14", "fig5_14_dqn_interest_training.png", _NB3, "Training results for DQN in non-homogeneous case.",
         "unstable training and catastrophic forgetting"),
    _fig("5.15", "fig5_15_dqn_vs_ddqn_training.png", _NB3,
         "Comparison for training results between DQN and DDQN algorithms.",
         "DDQN reward about 700 at the end, improving more or less monotonically; DQN forgets after "
         "episode 500 (700 is more than 300 moves x r_max = 1 can give under the reward law of 4.2.1, "
         "so the thesis' reward scale must differ from its text)",
         numbers={"DDQN: final filtered reward": "~700"}),
    _fig("5.16", "fig5_16_best_test_ddqn.png", _NB3,
         "Result of best found test with 300 moves using training 3: (a) the RGB input, (b) visited "
         "cells in gray, (c) the matrix R as an interpolated heat map."),
    _fig("5.17", "fig5_17_dqn_vs_ddqn_heatmaps.png", _NB3,
         "Comparison of heat maps obtained using DQN (a) and DDQN (b) algorithms.",
         "cells of higher interest visited more often"),
    _fig("5.18", "fig5_18_dqn_vs_ddqn_merit.png", _NB3,
         "Figures of merit comparison for DQN and DDQN algorithms with 300 moves patrolling.",
         "DDQN: kappa up to 91%, T_eff down to 73 moves",
         numbers={"DDQN: kappa (max)": 0.91, "DDQN: T_eff (min)": 73}),
    # ---- 5.4: hyperparameters (notebook 04) ----
    _fig("5.19", "fig5_19_batch_size_training.png", _NB4, "Training results for various batch sizes."),
    _fig("5.20", "fig5_20_batch_size_coverage.png", _NB4, "Mean coverage of 20 episodes for various batch sizes.",
         "a larger batch does not necessarily learn better"),
    _fig("5.21", "fig5_21_learning_rate_training.png", _NB4, "Training results for various learning rates.",
         "1e-1 makes the training unstable"),
    _fig("5.22", "fig5_22_learning_rate_coverage.png", _NB4,
         "Mean coverage of 20 episodes for various learning rates.",
         "keep the learning rate below the nominal 1e-3"),
    _fig("5.23", "fig5_23_epsilon_decay_training.png", _NB4, "Training results for various epsilon-decays."),
    _fig("5.24", "fig5_24_epsilon_decay_coverage.png", _NB4, "Mean coverage of 20 episodes for various epsilon-decays.",
         "a larger epsilon-decay than nominal improves speed and performance"),
    _fig("5.25", "fig5_25_network_sizes.png", _NB4, "Neural network structure and size (F, L1, L2)."),
    _fig("5.26", "fig5_26_network_size_training.png", _NB4, "Training results for various neural network sizes.",
         "smaller networks are unstable; larger ones no better"),
    _fig("5.27", "fig5_27_network_size_coverage.png", _NB4,
         "Mean coverage of 20 episodes for various neural network sizes.", "the nominal size is adequate"),
    _fig("5.28", "fig5_28_network_size_heatmaps.png", _NB4,
         "Comparison of heat maps obtained using DDQN with various neural network sizes."),
    _fig("5.29", "fig5_29_tuned_heatmap.png", _NB4,
         "Heat map obtained using DDQN algorithm with close to optimal hyperparameters.",
         "kappa = 90%, T_eff = 83 moves", numbers={"tuned: best test kappa": 0.90, "tuned: best test T_eff": 83}),
    _fig("table5.1", "table5_1_network_sizes", _NB4, "Trained neural network sizes.",
         "x2: 16/2048/2048, x1: 8/1024/1024, x0.5: 4/512/512, x0.25: 2/256/256, x0.1: 1/128/128"),
    _fig("table5.2", "table5_2_tuned_hyperparameters", _NB4, "Tuned hyperparameters.",
         "memory 1000, batch 32, learning rate 1e-4, epsilon-decay 2e-3, gamma 0.99"),
    _fig("beyond.reward_training", "fig_beyond_reward_parameters_training.png", _NB4,
         "Beyond the thesis: training results for various reward parameters (C_illegal, r_max, r_min).",
         "named critical (4.2.1) but never varied"),
    _fig("beyond.reward_merit", "fig_beyond_reward_parameters_merit.png", _NB4,
         "Beyond the thesis: figures of merit for various reward parameters."),
    # ---- 5.5: the Alps (notebook 05) ----
    _fig("5.33", "fig5_33_etna_vs_alps_merit.png", _NB5,
         "Figures of merit comparison for DDQN algorithm applied to Mount Etna and Swiss Alps scenarios.",
         "500 episodes each: kappa 82% on Etna, 80% on the Alps; T_eff 15% higher on the Alps",
         numbers={"Etna: kappa (mean)": 0.82, "Alps: kappa (mean)": 0.80, "Alps / Etna T_eff": 1.15}),
    _fig("5.34", "fig5_34_best_test_alps.png", _NB5,
         "Result of best found test with 300 moves for Swiss Alps scenario: (a) the RGB input, (b) "
         "visited cells in gray, (c) the matrix R as an interpolated heat map.",
         "best kappa 85%", numbers={"Alps: kappa (max)": 0.85}),
    # ---- beyond the thesis (notebook 06) ----
    _fig("beyond.baselines", "fig_beyond_drl_vs_baselines.png", _NB6,
         "Beyond the thesis: the tuned DDQN and the patrol agent against classical patrol policies on "
         "Etna and the Alps: kappa, T_eff and the stuck-proof weighted idleness, 95% intervals over "
         "seeds and episodes."),
    _fig("beyond.stuck", "table_beyond_stuck_drone", _NB6,
         "Beyond the thesis: what the thesis' T_eff hides. Per policy, the stuck-proof measures: "
         "weighted idleness, share of reversals, longest loop on two cells, stuck moves.",
         "T_eff only (it is 0 for a drone that never leaves its start cell)"),
    _fig("beyond.blind_row", "fig_beyond_blind_row.png", _NB6,
         "Beyond the thesis: how much each row of the Etna grid can move the Q-values of the thesis' "
         "network (5x5, stride 2, no padding) and of the same network padded by 2.",
         "not reported: its network never sees row 15"),
    _fig("beyond.rewards", "table_beyond_reward_laws", _NB6,
         "Beyond the thesis: the reward laws side by side (thesis gradient, the ancestor's scale, "
         "first visit = r_max: the patrol preset's), with the classical policies (greedy is greedy "
         "on each law) and the patrol agent trained under each."),
    _fig("beyond.cost", "table_beyond_training_cost", _NB6,
         "Beyond the thesis: what each policy costs to obtain and what it achieves."),
    _fig("beyond.sb3_training", "fig_beyond_sb3_training.png", _NB6,
         "Beyond the thesis (its future work): PPO and A2C of Stable-Baselines3 on the same environment."),
    _fig("beyond.sb3_merit", "fig_beyond_sb3_merit.png", _NB6,
         "Beyond the thesis: figures of merit of DDQN, PPO and A2C on Etna."),
    # ---- beyond the thesis: a fleet (notebook 07, issue 20) ----
    _fig("beyond.fleet_size", "fig_beyond_fleet_vs_size.png", _NB7,
         "Beyond the thesis (its chapter 1's next step): weighted idleness and T_eff against the fleet "
         "size N for the classical fleet strategies (cyclic, partition, the planner with reservations, "
         "greedy) and the learned fleet, with the ideal: the best single drone's value divided by N.",
         "not studied: one drone"),
    _fig("beyond.fleet_table", "table_beyond_fleet", _NB7,
         "Beyond the thesis: the fleet table, every strategy and the learned fleet at every fleet size "
         "with 95% intervals, and each one's share of the ideal N-fold drop of the weighted idleness."),
    _fig("beyond.fleet_visits", "fig_beyond_fleet_joint_visits.png", _NB7,
         "Beyond the thesis: the joint visits of the largest fleet, every drone's together over the "
         "test episodes, per strategy and map."),
]

#: figure id -> :class:`FigureSpec`, in the thesis' order.
FIGURES: dict[str, FigureSpec] = {f.id: f for f in _FIGURE_LIST}

#: The figures and tables of the thesis the study must cover (SPEC §6).
THESIS_FIGURE_IDS: tuple[str, ...] = (
    ("4.1", "4.3", "4.4", "4.5", "4.6") + tuple(f"5.{i}" for i in range(1, 35)) + ("table5.1", "table5.2"))


def figures_of(notebook: str) -> list[FigureSpec]:
    """The figures a notebook makes, in registry order."""
    check_notebook(notebook)
    return [f for f in FIGURES.values() if f.notebook == notebook]


def check_notebook(notebook: str) -> str:
    """``notebook`` when it is one of :data:`NOTEBOOKS`; else a ValueError that lists them."""
    if notebook not in NOTEBOOKS:
        raise ValueError(f"unknown notebook {notebook!r}; the study notebooks are {', '.join(NOTEBOOKS)}")
    return notebook


def figure_spec(fig_id: str) -> FigureSpec:
    """The :class:`FigureSpec` of ``fig_id``; a KeyError naming the closest id for an unknown one."""
    try:
        return FIGURES[fig_id]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(fig_id, list(FIGURES), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise KeyError(f"unknown figure id {fig_id!r}{hint} (see etnapatrol.study.FIGURES)") from None
