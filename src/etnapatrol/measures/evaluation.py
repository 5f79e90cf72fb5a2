"""Evaluation shared by agents and baselines (SPEC §3): N episodes of ``max_steps`` moves from
seeded random starts, per-episode metrics, the visit-count and R maps the heat-map figures need,
and mean, std and a 95% bootstrap interval.

Episode ``i`` starts from ``env.reset(seed=seed + i)``, so two policies evaluated with the same
seed fly from the same start cells. A policy with an SB3-style batched ``predict`` (the DQN
agents) is evaluated on all episodes at once in a :class:`PatrolVectorEnv`; the result is the same
as one episode after the other, only faster.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from ..files import atomic_path
from ..problem.env import PatrolEnv, PatrolVectorEnv
from ..problem.metrics import LOWER_IS_BETTER, METRIC_NAMES, metrics_from_log, path_metrics


def confidence_interval(values: np.ndarray, confidence: float = 0.95, n_resamples: int = 2000,
                        seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (scipy.stats.bootstrap)."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    if values.size == 1 or np.all(values == values[0]):
        return float(values[0]), float(values[0])
    res = stats.bootstrap((values,), np.mean, confidence_level=confidence, n_resamples=n_resamples,
                          method="percentile", rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def seed_interval(seed_means: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean over training seeds (one value per seed): with five seeds a
    bootstrap of five numbers is too coarse; the t interval is the usual choice (Henderson et al.
    2018, "Deep RL that matters")."""
    values = np.asarray(seed_means, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size < 2:
        return (float(values[0]), float(values[0])) if values.size else (float("nan"), float("nan"))
    half = stats.t.ppf(0.5 + confidence / 2, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
    return float(values.mean() - half), float(values.mean() + half)


def summarize(values: np.ndarray) -> dict[str, float]:
    """mean, std, 95% bootstrap interval (and n) of one metric over episodes."""
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    low, high = confidence_interval(finite)
    return {"mean": float(finite.mean()) if finite.size else float("nan"),
            "std": float(finite.std(ddof=1)) if finite.size > 1 else 0.0,
            "ci_low": low, "ci_high": high, "n": int(values.size)}


@dataclass
class EvaluationResult:
    """What :func:`evaluate_policy` measured, episode by episode."""

    policy: str
    seed: int
    masked: bool
    metrics: dict[str, np.ndarray]
    """metric name -> (n_episodes,): kappa, t_mean, t_eff, coverage, avg_idleness, worst_idleness,
    illegal_moves, full_coverage_step, the stuck-proof weighted_idleness, reversal_share,
    longest_loop and stuck_steps (:func:`etnapatrol.problem.metrics.path_metrics`), and the return."""
    visit_counts: np.ndarray
    """(n_episodes, H, W) visits per cell."""
    final_interest: np.ndarray
    """(n_episodes, H, W) R = S * R_abs at the end of each episode (the heat maps of the thesis)."""
    paths: np.ndarray
    """(n_episodes, max_steps + 1, 2) the agent's (row, col) after each move, start included."""
    map_name: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def n_episodes(self) -> int:
        return len(self.metrics["kappa"])

    def summary(self) -> dict[str, dict[str, float]]:
        return {name: summarize(values) for name, values in self.metrics.items()}

    def best_episode(self, metric: str = "kappa") -> int:
        """Index of the best episode: the highest kappa (or return), the lowest T_eff or idleness."""
        values = self.metrics[metric]
        return int(np.argmin(values) if metric in LOWER_IS_BETTER else np.argmax(values))

    def table(self, metrics=("kappa", "t_mean", "t_eff", "illegal_moves")) -> str:
        """One line per metric: mean, std and the 95% interval."""
        lines = []
        for name, s in self.summary().items():
            if name in metrics:
                lines.append(f"{name:>14}  {s['mean']:9.3f} +- {s['std']:8.3f}   95% CI [{s['ci_low']:.3f}, {s['ci_high']:.3f}]")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"policy": self.policy, "seed": self.seed, "masked": self.masked, "map": self.map_name,
                "n_episodes": self.n_episodes, "summary": self.summary(),
                "episodes": {k: v.tolist() for k, v in self.metrics.items()}, **self.extra}

    def save(self, path: str | Path, atomic: bool = False) -> Path:
        """Write the summary and per-episode metrics as JSON, and the maps as ``.npz`` beside it
        (``atomic``: each through a temporary file renamed into place); :meth:`load` reads both."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.to_dict(), indent=2, default=float)
        maps = {"visit_counts": self.visit_counts, "final_interest": self.final_interest, "paths": self.paths}
        npz = path.with_suffix(".npz")
        if not atomic:
            path.write_text(text)
            np.savez_compressed(npz, **maps)
            return path
        with atomic_path(npz) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **maps)
        with atomic_path(path) as tmp:  # the JSON last: its presence means the pair is whole
            tmp.write_text(text)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "EvaluationResult":
        """The result :meth:`save` wrote (its JSON and the ``.npz`` beside it)."""
        path = Path(path)
        data = json.loads(path.read_text())
        with np.load(path.with_suffix(".npz")) as maps:
            visit_counts, final_interest, paths = maps["visit_counts"], maps["final_interest"], maps["paths"]
        known = {"policy", "seed", "masked", "map", "n_episodes", "summary", "episodes"}
        return cls(policy=data["policy"], seed=int(data["seed"]), masked=bool(data["masked"]),
                   metrics={k: np.asarray(v, dtype=float) for k, v in data["episodes"].items()},
                   visit_counts=visit_counts, final_interest=final_interest, paths=paths,
                   map_name=data.get("map", ""), extra={k: v for k, v in data.items() if k not in known})


def _policy_name(policy) -> str:
    return getattr(policy, "name", type(policy).__name__)


def evaluate_policy(policy, env: PatrolEnv, n_episodes: int = 20, seed: int = 0, masked: bool = False,
                    batched: bool | None = None) -> EvaluationResult:
    """Fly ``n_episodes`` episodes with ``policy`` (greedy for agents) and measure them (SPEC §3).

    Args:
        policy: anything with ``reset(env)`` and ``act(obs, env, action_mask=None)`` (baselines),
            or with an SB3-style batched ``predict(obs, deterministic=True, action_mask=None)``.
        env: the :class:`PatrolEnv` to evaluate on (its parameters, map and observation).
        masked: offer the policy the legal-move mask (agents then never move illegally); always
            on for a policy that masks by itself (``policy.masks_illegal``, an agent trained
            with ``mask_illegal=True``), and the result says so.
        batched: evaluate all episodes at once in a vector env; default: when the policy has
            ``predict``.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes={n_episodes}: evaluate at least one episode")
    if not isinstance(env, PatrolEnv):
        env = getattr(env, "unwrapped", env)
        if not isinstance(env, PatrolEnv):
            raise TypeError("evaluate_policy needs an etnapatrol PatrolEnv (or a wrapper of one)")
    masked = bool(masked) or bool(getattr(policy, "masks_illegal", False))
    if batched is None:
        batched = hasattr(policy, "predict")
    run = _evaluate_batched if batched else _evaluate_sequential
    return run(policy, env, n_episodes, seed, masked)


def _evaluate_sequential(policy, env: PatrolEnv, n_episodes, seed, masked) -> EvaluationResult:
    steps = env.params.max_steps
    logs, returns, visits, interest = [], np.zeros(n_episodes), [], []
    paths = np.zeros((n_episodes, steps + 1, 2), dtype=np.int16)
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed + i)
        policy.reset(env)
        paths[i, 0] = env.agent_cell
        for t in range(1, steps + 1):
            mask = env.action_masks() if masked else None
            obs, reward, terminated, truncated, _ = env.step(policy.act(obs, env, action_mask=mask))
            returns[i] += reward
            paths[i, t] = env.agent_cell
            if terminated or truncated:
                paths[i, t + 1:] = env.agent_cell
                break
        logs.append(env.dynamics.visit_log())
        visits.append(env.visit_counts())
        interest.append(env.relative_interest())
    log = {k: np.concatenate([lg[k] for lg in logs]) for k in logs[0]}
    return _result(policy, env, seed, masked, log, returns, np.stack(visits), np.stack(interest), paths)


def _evaluate_batched(policy, env: PatrolEnv, n_episodes, seed, masked) -> EvaluationResult:
    venv = PatrolVectorEnv(n_episodes, **env.init_kwargs)
    d = venv.dynamics
    steps = env.params.max_steps
    obs, _ = venv.reset(seed=seed)
    returns = np.zeros(n_episodes)
    paths = np.zeros((n_episodes, steps + 1, 2), dtype=np.int16)
    paths[:, 0] = np.stack(np.divmod(d.positions, d.width), axis=1)
    running = np.ones(n_episodes, dtype=bool)
    for t in range(1, steps + 1):
        mask = venv.action_masks() if masked else None
        actions, _ = policy.predict(obs, deterministic=True, action_mask=mask)
        # Finished episodes are frozen: step only the running ones (no autoreset here).
        rewards, illegal = d.step(np.asarray(actions, dtype=np.int64).reshape(n_episodes), running)
        returns += np.where(running, rewards, 0.0)
        paths[:, t] = np.stack(np.divmod(d.positions, d.width), axis=1)
        if env.params.terminate_on_illegal:
            running &= ~illegal
        if not running.any():
            paths[:, t + 1:] = paths[:, t:t + 1]
            break
        obs = d.observe(venv.obs_kind, venv._obs).copy()
    return _result(policy, env, seed, masked, d.visit_log(), returns, d.visit_counts(),
                   d.relative_interest(), paths)


def _result(policy, env, seed, masked, log, returns, visits, interest, paths) -> EvaluationResult:
    shape = env.patrol_map.shape
    interest0, metric_mask = env.dynamics.interest0.reshape(shape), env.dynamics.metric_mask.reshape(shape)
    episodes = metrics_from_log(log, interest0, metric_mask)
    metrics = {name: np.array([getattr(m, name) for m in episodes], dtype=np.float64) for name in METRIC_NAMES}
    metrics.update(path_metrics(paths, interest0, metric_mask))
    metrics["return"] = returns
    return EvaluationResult(policy=_policy_name(policy), seed=seed, masked=masked, metrics=metrics,
                            visit_counts=visits, final_interest=interest, paths=paths,
                            map_name=env.patrol_map.name)
