"""The analyses of notebook 06, beyond the thesis: the agents against the classical patrol
policies, the stuck drone that the thesis' T_eff hides, the rows the thesis' network cannot see,
the reward laws side by side, and what each policy costs to train."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import evaluate_runs, pooled_summary
from .context import load_kept_policy
from .experiments import REWARD_LAWS, reward_law_experiments

__all__ = [
    "BASELINE_NAMES",
    "GENERAL_LABEL",
    "classical_on_agents_laws",
    "MERIT_METRICS",
    "STUCK_METRICS",
    "StuckPolicy",
    "THESIS_BUDGET_WEIGHTS",
    "agents_comparison",
    "agents_vs_baselines_note",
    "blind_row_curves",
    "blind_row_numbers",
    "cost_rows",
    "cost_table",
    "drl_vs_baselines_note",
    "evaluate_agents",
    "evaluate_baselines",
    "evaluate_general",
    "evaluate_policy_on",
    "evaluate_reward_law_agents",
    "kept_thesis_budget_policy",
    "maps_comparison",
    "reward_law_table",
    "row_sensitivity",
    "stuck_results",
    "stuck_table",
    "training_cost",
]


#: The classical policies of :mod:`etnapatrol.classical.baselines`, in the order the figures show them.
BASELINE_NAMES = ("random", "greedy", "lawnmower", "tour", "planner", "planner-revisit", "planner-idleness", "rollout")


def evaluate_baselines(map: str, n_episodes: int, *, relevance: str = "interest", max_steps: int = 300,
                       names: Sequence[str] = BASELINE_NAMES, seed: int = 0, **env_params: Any) -> dict[str, Any]:
    """Each classical baseline over ``n_episodes`` seeded episodes of ``max_steps`` moves
    (``env_params``: environment parameters, e.g. a reward law; greedy is greedy on it)."""
    from ..classical import make_baseline
    from ..measures.evaluation import evaluate_policy
    from ..problem.env import PatrolEnv

    env = PatrolEnv(map=map, relevance=relevance, obs="position", max_steps=max_steps, **env_params)
    return {name: evaluate_policy(make_baseline(name), env, n_episodes=n_episodes, seed=seed) for name in names}


#: The environment parameters that are not a reward law (a run's map, state and episode length).
_NOT_LAW = ("map", "obs", "relevance", "max_steps")


def classical_on_agents_laws(classical: Mapping[str, Mapping[str, Any]], runs: Mapping[str, Sequence[Any]],
                             labels: Mapping[str, str], n_episodes: int, max_steps: int = 300, *,
                             names: Sequence[str] = ("greedy",)) -> dict[str, dict[str, Any]]:
    """``classical`` (map -> the baselines on the thesis' law) with each of ``names`` flown again
    on the reward law of every agent of ``labels`` (label -> experiment name, ``<name>_<map>``)
    whose law is not the thesis': ``"greedy on <label>'s law"``. A comparison with an agent then
    shows the classical policy on the law the agent learned, not only on another one."""
    from ..classical import make_baseline
    from ..measures.evaluation import evaluate_policy
    from ..problem.env import PatrolEnv

    out = {m: dict(v) for m, v in classical.items()}
    for map_name in out:
        for label, name in labels.items():
            env_kwargs = runs[f"{name}_{map_name}"][0].config.env_kwargs()
            if not {k: v for k, v in env_kwargs.items() if k not in _NOT_LAW}:
                continue  # the thesis' law: the baselines above already fly it
            env = PatrolEnv(**{**env_kwargs, "obs": "position", "max_steps": max_steps})
            for baseline in names:
                out[map_name][f"{baseline} on {label}'s law"] = evaluate_policy(make_baseline(baseline), env,
                                                                               n_episodes=n_episodes)
    return out


class StuckPolicy:
    """A drone that always asks for the same move (north, off the map sooner or later): the
    reference for what the thesis' T_eff rewards (notebook 06, the stuck-drone table)."""

    name = "always north (stuck)"

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: Any, env: Any, action_mask: Any = None) -> int:
        return 0


#: The columns of the stuck-drone table (notebook 06): the thesis' measures, then the stuck-proof ones.
STUCK_METRICS = ("kappa", "t_eff", "weighted_idleness", "reversal_share", "longest_loop", "stuck_steps")


#: The tuned DDQN trained at the thesis' budget (results/thesis_budget/), kept by its README section.
THESIS_BUDGET_WEIGHTS = "weights/tuned_etna-thesis-seed0-best.pt"


def kept_thesis_budget_policy(results_dir: str | os.PathLike) -> tuple[Any, Any] | None:
    """``(policy, env)`` of the thesis-budget tuned DDQN if its weights are in ``results_dir``."""
    path = Path(results_dir) / THESIS_BUDGET_WEIGHTS
    return load_kept_policy(path) if path.exists() else None


def evaluate_agents(runs: Mapping[str, Sequence[Any]], n_episodes: int, labels: Mapping[str, str],
                    maps: Sequence[str] = ("etna", "alps")) -> dict[str, dict[str, list[Any]]]:
    """label -> map -> :func:`evaluate_runs` of the experiment ``<name>_<map>`` (labels: label -> name)."""
    return {label: {m: evaluate_runs(runs[f"{name}_{m}"], n_episodes, label=label) for m in maps}
            for label, name in labels.items()}


#: The general patrol agent's label in notebook 06's tables (issue 21, item 6).
GENERAL_LABEL = "general DDQN (one agent, many maps)"


def evaluate_general(runs: Sequence[Any], n_episodes: int, maps: Sequence[str] = ("etna", "alps"),
                     label: str = GENERAL_LABEL) -> dict[str, list[Any]]:
    """map -> :func:`evaluate_runs` of the general agent's runs (one agent trained on a pool of
    maps, ``--preset general``) flying each map alone, without its training pool (the view of
    ``etnapatrol evaluate RUN --map MAP``). Etna and the Alps are in its pool, mirrored and
    rotated among 32 maps; its figures on a map it never saw are in ``results/general/``."""
    return {m: evaluate_runs(runs, n_episodes, label=label, env_overrides={"map": m, "pool": None}) for m in maps}


def stuck_results(agents: Mapping[str, Mapping[str, Sequence[Any]]], classical: Mapping[str, Any],
                  runs: Mapping[str, Sequence[Any]], n_episodes: int, max_steps: int,
                  results_dir: str | os.PathLike, map: str = "etna") -> dict[str, Any]:
    """The policies of the stuck-drone table: the agents (the tuned DDQN with both kept weights,
    and the thesis-budget one when its weights are there), the classical ones and a stuck drone."""
    out: dict[str, Any] = {
        "tuned DDQN (best weights)": agents["tuned DDQN"][map],
        "tuned DDQN (last weights)": evaluate_runs(runs[f"tuned_{map}"], n_episodes, which="last"),
    }
    kept = kept_thesis_budget_policy(results_dir) if map == "etna" else None
    if kept is not None:
        out["tuned DDQN, thesis budget (best weights)"] = evaluate_policy_on(kept[0], map, n_episodes, max_steps,
                                                                            env=kept[1])
    out["patrol DDQN (evaluation-selected)"] = agents["patrol DDQN"][map]
    if GENERAL_LABEL in agents:
        out[GENERAL_LABEL] = agents[GENERAL_LABEL][map]
    out.update(classical[map])
    out[StuckPolicy.name] = evaluate_policy_on(StuckPolicy(), map, n_episodes, max_steps)
    return out


def stuck_table(results: Mapping[str, Sequence[Any] | Any]) -> Any:
    """label -> results: the mean of :data:`STUCK_METRICS` (with 95% intervals for the first three)."""
    from ..plotting import Table

    rows = []
    for label, res in results.items():
        res = res if isinstance(res, (list, tuple)) else [res]
        row = [label]
        for metric in STUCK_METRICS:
            s = pooled_summary(res, metric)
            digits = 3 if metric in ("kappa", "reversal_share") else 1
            row.append(f"{s['mean']:.{digits}f} [{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}]"
                       if metric in STUCK_METRICS[:3] else f"{s['mean']:.{digits}f}")
        rows.append(row)
    return Table(["policy", "kappa", "T_eff", "weighted idleness", "reversal share", "longest loop",
                  "stuck moves"], rows, "The thesis' T_eff against the stuck-proof measures (Etna, 300 moves)")


def row_sensitivity(policy_or_network: Any, env: Any, n_observations: int = 8, seed: int = 0) -> np.ndarray:
    """Per grid row, the largest change of any Q-value when one cell of that row is redrawn
    (:func:`etnapatrol.learning.networks.cell_sensitivity`), over observations of a random legal walk."""
    from ..classical.baselines import RandomLegalWalk
    from ..learning.networks import cell_sensitivity

    network = getattr(policy_or_network, "network", policy_or_network)
    walk = RandomLegalWalk()
    obs, _ = env.reset(seed=seed)
    walk.reset(env)
    rows = []
    for _ in range(n_observations):
        for _ in range(15):
            obs, *_ = env.step(walk.act(obs, env))
        rows.append(cell_sensitivity(network, obs).amax(dim=1).numpy())
    return np.max(rows, axis=0)


def blind_row_curves(thesis_network: Any, map: str = "etna", seed: int = 0) -> dict[str, np.ndarray]:
    """label -> per-row Q sensitivity of the thesis' network (trained weights, when given) and of a
    freshly initialised one with and without padding 2 (the finding does not depend on training)."""
    from ..learning.networks import build_q_network
    from ..problem.env import PatrolEnv

    env = PatrolEnv(map=map, obs="rgb")
    import torch

    torch.manual_seed(seed)
    curves = {}
    if thesis_network is not None:
        curves["thesis network, trained (no padding)"] = row_sensitivity(thesis_network, env, seed=seed)
    shape = env.observation_space.shape
    for padding in (0, 2):
        net = build_q_network("conv", shape, 8, size=1.0, conv_padding=padding)
        curves[f"thesis network, initialised, padding {padding}"] = row_sensitivity(net, env, seed=seed)
    return curves


def blind_row_numbers(curves: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The record of the blind-row figure: each curve's value at the last row and the row before."""
    out = {}
    for label, values in curves.items():
        out[f"{label}: last row"] = float(values[-1])
        out[f"{label}: row before"] = float(values[-2])
    return out


def evaluate_reward_law_agents(runs: Mapping[str, Sequence[Any]], n_episodes: int) -> dict[str, list[Any]]:
    """reward law -> the evaluations of the patrol agent trained under it."""
    return {law: evaluate_runs(runs[name], n_episodes) for law, name in reward_law_experiments().items()}


def reward_law_table(map: str, n_episodes: int, agents: Mapping[str, Sequence[Any]], *,
                     max_steps: int = 300, names: Sequence[str] = ("greedy", "tour")) -> Any:
    """The reward laws side by side: for each law, the classical policies (greedy is greedy on that
    law) and the patrol agent trained under it: return, kappa, T_eff, weighted idleness."""
    from ..plotting import Table
    from ..runs.config import preset_env

    rows = []
    for law, env_params in REWARD_LAWS.items():
        params = {**preset_env("patrol"), **env_params}
        params.pop("obs", None)
        classical = evaluate_baselines(map, n_episodes, max_steps=max_steps, names=names, **params)
        entries = [(name, [res]) for name, res in classical.items()]
        entries += [("patrol DDQN", list(agents.get(law, [])))]
        for name, res in entries:
            if not res:
                continue
            cells = [law, name]
            for metric, digits in (("return", 1), ("kappa", 3), ("t_eff", 1), ("weighted_idleness", 1)):
                sm = pooled_summary(res, metric)
                cells.append(f"{sm['mean']:.{digits}f} [{sm['ci_low']:.{digits}f}, {sm['ci_high']:.{digits}f}]")
            rows.append(cells)
    return Table(["reward law", "policy", "return", "kappa", "T_eff", "weighted idleness"], rows,
                 f"Reward laws on {map}: classical policies and the patrol agent")


def training_cost(runs: Sequence[Any]) -> dict[str, float]:
    """Wall time (s) and environment steps of a setting's training, mean over its seeds."""
    walls, steps = [], []
    for run in runs:
        ep = run.episodes
        walls.append(float(ep["wall_time"][-1]) if len(ep["wall_time"]) else float("nan"))
        steps.append(float(ep["env_steps"][-1]) if "env_steps" in ep and len(ep["env_steps"]) else
                     float(np.sum(ep["steps"])))
    return {"wall_time_s": float(np.mean(walls)), "env_steps": float(np.mean(steps))}


def cost_table(rows: Sequence[tuple[str, str, Mapping[str, float] | None, Sequence[Any]]]) -> Any:
    """The cost-and-merit table of notebook 06: rows of (policy, map, training cost or None,
    evaluation results); kappa and T_eff with 95% intervals over all episodes of all seeds."""
    from ..plotting import Table

    out = []
    for policy, map_name, cost, results in rows:
        k = pooled_summary(results, "kappa")
        t = pooled_summary(results, "t_eff")
        out.append([policy, map_name,
                    "-" if cost is None else f"{cost['wall_time_s']:.0f}",
                    "-" if cost is None else f"{cost['env_steps']:.0f}",
                    len(results), f"{k['mean']:.3f} [{k['ci_low']:.3f}, {k['ci_high']:.3f}]",
                    f"{t['mean']:.1f} [{t['ci_low']:.1f}, {t['ci_high']:.1f}]"])
    return Table(["policy", "map", "training wall time (s)", "training env steps", "seeds",
                  "kappa (95% CI)", "T_eff (95% CI)"], out, "Cost and merit: DRL against classical patrolling")


def agents_comparison(agents: Mapping[str, Mapping[str, Sequence[Any]]],
                      classical: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``"<policy>, <map>"`` -> results: each agent (label -> map -> results), then the classical
    policies, map by map (notebook 06)."""
    out: dict[str, Any] = {}
    for map_name in next(iter(agents.values()), {}):
        for label, by_map in agents.items():
            out[f"{label}, {map_name}"] = by_map[map_name]
        for name, res in classical.get(map_name, {}).items():
            out[f"{name}, {map_name}"] = res
    return out


def evaluate_policy_on(policy: Any, map: str, n_episodes: int, max_steps: int = 300, *,
                       env: Any = None, relevance: str = "interest", seed: int = 0) -> Any:
    """``policy`` over ``n_episodes`` seeded episodes of ``max_steps`` moves on ``map`` (or on
    ``env``'s parameters with ``max_steps`` moves, for an agent that needs its own observation)."""
    from ..measures.evaluation import evaluate_policy
    from ..problem.env import PatrolEnv

    if env is None:
        env = PatrolEnv(map=map, relevance=relevance, obs="position", max_steps=max_steps)
    elif env.params.max_steps != max_steps:
        env = PatrolEnv(**{**env.init_kwargs, "max_steps": max_steps})
    return evaluate_policy(policy, env, n_episodes=n_episodes, seed=seed)


def maps_comparison(drl: Mapping[str, Sequence[Any]], classical: Mapping[str, Mapping[str, Any]],
                    drl_label: str = "tuned DDQN") -> dict[str, Any]:
    """``"<policy>, <map>"`` -> results, the DRL policy first on each map (notebook 06)."""
    out: dict[str, Any] = {}
    for map_name in drl:
        out[f"{drl_label}, {map_name}"] = drl[map_name]
        for name, res in classical.get(map_name, {}).items():
            out[f"{name}, {map_name}"] = res
    return out


def cost_rows(runs: Mapping[str, Sequence[Any]], drl: Mapping[str, Sequence[Any]],
              classical: Mapping[str, Mapping[str, Any]], drl_label: str = "tuned DDQN",
              general: tuple[Sequence[Any], Mapping[str, Sequence[Any]]] | None = None) -> list[tuple]:
    """Rows of :func:`cost_table`: the DRL policy with its training cost, then the general agent
    (``general``: its runs and map -> results; one training for every map, so its cost is the same
    on each), then each baseline (no training)."""
    rows: list[tuple] = [(drl_label, m, training_cost(runs[f"tuned_{m}"]), drl[m]) for m in drl]
    if general is not None:
        general_runs, by_map = general
        rows += [(GENERAL_LABEL, m, training_cost(general_runs), by_map[m]) for m in by_map]
    rows += [(name, m, None, [res]) for m in classical for name, res in classical[m].items()]
    return rows


#: The figures of merit of notebook 06: the thesis' two and the stuck-proof one.
MERIT_METRICS = ("kappa", "t_eff", "weighted_idleness")


def agents_vs_baselines_note(agents: Mapping[str, Mapping[str, Sequence[Any]]],
                             classical: Mapping[str, Mapping[str, Any]]) -> str:
    """:func:`drl_vs_baselines_note` for each agent (label -> map -> results)."""
    return " ".join(drl_vs_baselines_note(res, classical, drl_label=label) for label, res in agents.items())


def drl_vs_baselines_note(drl: Mapping[str, Sequence[Any]], classical: Mapping[str, Mapping[str, Any]],
                          drl_label: str = "tuned DDQN") -> str:
    """One sentence per map, from the data: the best classical policy (highest kappa, then lowest
    T_eff) against the DRL policy, and whether their 95% intervals separate them."""
    sentences = []
    for map_name, results in drl.items():
        ours_k, ours_t = pooled_summary(results, "kappa"), pooled_summary(results, "t_eff")
        scored = []
        for name, res in classical.get(map_name, {}).items():
            scored.append((pooled_summary([res], "kappa"), pooled_summary([res], "t_eff"), name))
        if not scored:
            continue
        best_k, best_t, best = max(scored, key=lambda x: (round(x[0]["mean"], 3), -x[1]["mean"]))

        def compare(a, b, higher_is_better):
            if a["ci_low"] > b["ci_high"]:
                return "better" if higher_is_better else "worse"
            if a["ci_high"] < b["ci_low"]:
                return "worse" if higher_is_better else "better"
            return "not distinguishable"

        sentences.append(
            f"{map_name}: {drl_label} kappa {ours_k['mean']:.2f} and T_eff {ours_t['mean']:.1f} against the best "
            f"classical policy ({best}) at kappa {best_k['mean']:.2f} and T_eff {best_t['mean']:.1f}; the DDQN is "
            f"{compare(ours_k, best_k, True)} in kappa and {compare(ours_t, best_t, False)} in T_eff (95% intervals).")
    return " ".join(sentences)
