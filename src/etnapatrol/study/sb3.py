"""The Stable-Baselines3 comparison of notebook 06 (the thesis' future work): PPO and A2C
trained on the same environment and cached by a hash of their settings (:class:`SB3Run`), and
their models behind the evaluation interface (:class:`SB3Policy`)."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .records import jsonable

__all__ = [
    "MONITOR_FILE",
    "SB3Policy",
    "SB3Run",
    "SB3_ALGORITHMS",
    "evaluate_sb3",
    "sb3_training_cost",
    "train_sb3",
    "train_sb3_all",
]


def _sb3_features_extractor():
    """A small CNN features extractor for SB3 (the 16 x 15 grid is too small for NatureCNN's
    8x8 stride-4 first layer): the thesis' 5x5 stride-2 convolution, then a linear layer."""
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    class PatrolCNN(BaseFeaturesExtractor):
        def __init__(self, observation_space, features_dim: int = 256, filters: int = 16):
            super().__init__(observation_space, features_dim)
            channels = observation_space.shape[0]
            self.cnn = nn.Sequential(nn.Conv2d(channels, filters, 5, stride=2), nn.ELU(), nn.Flatten())
            with torch.no_grad():
                n = self.cnn(torch.zeros(1, *observation_space.shape)).shape[1]
            self.linear = nn.Sequential(nn.Linear(n, features_dim), nn.ELU())

        def forward(self, observations):
            return self.linear(self.cnn(observations))

    return PatrolCNN


SB3_ALGORITHMS = ("ppo", "a2c")
#: SB3's Monitor file (Monitor appends ".monitor.csv" to the name it is given).
MONITOR_FILE = "episodes.monitor.csv"


@dataclass
class SB3Run:
    """A Stable-Baselines3 run of notebook 06: its folder, episodes and model."""

    path: Path
    algorithm: str
    env_kwargs: dict[str, Any]
    record: Path | None = None
    """Its record folder (``records/runs/sb3/<name>``), where the study keeps what it needs."""

    @property
    def hash(self) -> str:
        return self.path.name

    @property
    def weights_path(self) -> Path:
        return self.path / "model.zip"

    @property
    def episodes(self) -> dict[str, np.ndarray]:
        from ..runs.budgets import filter_rewards

        ep = _read_monitor(self.path / MONITOR_FILE)
        ep["filtered_reward"] = filter_rewards(ep["reward"])
        return ep

    def make_env(self, **overrides: Any) -> Any:
        from ..problem.env import PatrolEnv

        return PatrolEnv(**{**self.env_kwargs, **overrides})

    def policy(self) -> Any:
        return SB3Policy(self.load_model(), self.algorithm.upper())

    def load_model(self) -> Any:
        import stable_baselines3 as sb3

        cls = {"ppo": sb3.PPO, "a2c": sb3.A2C}[self.algorithm]
        return cls.load(self.path / "model.zip", device="cpu")


def _read_monitor(path: Path) -> dict[str, np.ndarray]:
    import csv as _csv

    with open(path, newline="", encoding="utf-8") as f:
        rows = list(_csv.DictReader(line for line in f if not line.startswith("#")))
    out: dict[str, np.ndarray] = {}
    for key, name in (("r", "reward"), ("l", "steps"), ("t", "wall_time"), ("kappa", "kappa"),
                      ("t_eff", "t_eff"), ("coverage", "coverage"), ("illegal_moves", "illegal_moves")):
        if rows and key in rows[0]:
            out[name] = np.array([float(r[key]) for r in rows])
    out["env_steps"] = np.cumsum(out.get("steps", np.zeros(0)))
    return out


class SB3Policy:
    """An SB3 model behind the evaluation interface (batched ``predict``, masks ignored)."""

    def __init__(self, model: Any, name: str):
        self.model = model
        self.name = name

    def reset(self, env: Any = None) -> None:
        """Memoryless."""

    def predict(self, obs: Any, deterministic: bool = True, action_mask: Any = None):
        actions, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=deterministic)
        return actions, None

    def act(self, obs: Any, env: Any = None, action_mask: Any = None) -> int:
        return int(self.predict(obs[None])[0][0])


def train_sb3(algorithm: str, env_kwargs: Mapping[str, Any], budget: Any, seed: int,
              runs_dir: str | os.PathLike, results_dir: str | os.PathLike | None = None,
              from_records: bool = False) -> SB3Run:
    """Train SB3's PPO or A2C (default hyperparameters, the small CNN above) on the patrol env,
    unchanged, for the budget's episodes x moves; cached by a hash of the settings.

    With ``results_dir`` the run also has a record (``records/runs/sb3/<name>``: config, the
    monitor CSV, done.json; :mod:`~etnapatrol.study.run_records`), which stands for the run where
    ``runs_dir`` lacks it; ``from_records``: never train (a missing record is an error)."""
    import hashlib
    import shutil

    from ..files import atomic_path
    from ..runs.budgets import get_budget
    from .run_records import RUN_RECORDS_DIR, RecordMissingError

    if algorithm not in SB3_ALGORITHMS:
        raise ValueError(f"unknown SB3 algorithm {algorithm!r}; use one of {SB3_ALGORITHMS}")
    b = get_budget(budget)
    env_kwargs = {**dict(env_kwargs), "max_steps": b.max_steps}
    import stable_baselines3 as sb3

    key = json.dumps({"algorithm": algorithm, "env": jsonable(env_kwargs), "budget": dataclasses.asdict(b),
                      "seed": int(seed), "sb3": sb3.__version__, "v": 1}, sort_keys=True, default=str)
    name = f"{algorithm}-{hashlib.sha256(key.encode()).hexdigest()[:12]}"
    folder = Path(runs_dir) / "sb3" / name
    record = None if results_dir is None else Path(results_dir) / RUN_RECORDS_DIR / "sb3" / name
    run = SB3Run(folder, algorithm, env_kwargs, record)
    if not (folder / "done.json").exists():
        if record is not None and (record / "done.json").exists():
            recorded = SB3Run(record, algorithm, env_kwargs, record)
            if not from_records:  # its model, when a result needs it, by training
                recorded.weights_source = lambda: train_sb3(algorithm, env_kwargs, budget, seed, runs_dir)
            return recorded
        if from_records:
            raise RecordMissingError(f"the {algorithm.upper()} run {name} (seed {seed}) has no record under "
                                     f"{record.parent if record is not None else 'records/runs/sb3'}; run without "
                                     f"--from-records to train it")
        _train_sb3(sb3, algorithm, env_kwargs, b, seed, folder, key)
    if record is not None and not (record / "done.json").exists():
        record.mkdir(parents=True, exist_ok=True)
        for file in ("config.json", MONITOR_FILE, "done.json"):  # done.json last
            with atomic_path(record / file) as tmp:
                shutil.copyfile(folder / file, tmp)
    return run


def _train_sb3(sb3: Any, algorithm: str, env_kwargs: Mapping[str, Any], b: Any, seed: int, folder: Path,
               key: str) -> None:
    from stable_baselines3.common.monitor import Monitor

    from ..problem.env import PatrolEnv

    folder.mkdir(parents=True, exist_ok=True)
    env = Monitor(PatrolEnv(**env_kwargs), str(folder / "episodes"),
                  info_keywords=("kappa", "t_eff", "coverage", "illegal_moves"))
    total = b.episodes * b.max_steps
    policy_kwargs = {"normalize_images": False}
    policy = "MlpPolicy"
    if len(env.observation_space.shape) == 3:
        policy_kwargs["features_extractor_class"] = _sb3_features_extractor()
    if algorithm == "ppo":
        n_steps = min(2048, total)
        model = sb3.PPO(policy, env, n_steps=n_steps, batch_size=min(64, n_steps), seed=int(seed),
                        policy_kwargs=policy_kwargs, device="cpu", verbose=0)
    else:
        model = sb3.A2C(policy, env, seed=int(seed), policy_kwargs=policy_kwargs, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=total)
    model.save(folder / "model.zip")
    env.close()
    (folder / "config.json").write_text(key + "\n", encoding="utf-8")
    (folder / "done.json").write_text(json.dumps({"wall_time_s": time.perf_counter() - start}) + "\n",
                                      encoding="utf-8")



def sb3_training_cost(run: SB3Run) -> dict[str, float]:
    done = json.loads((run.path / "done.json").read_text(encoding="utf-8"))
    ep = run.episodes
    return {"wall_time_s": float(done["wall_time_s"]), "env_steps": float(ep["env_steps"][-1]) if len(ep["env_steps"]) else 0.0}


def train_sb3_all(env_kwargs: Mapping[str, Any], budget: Any, seeds: Sequence[int],
                  runs_dir: str | os.PathLike, results_dir: str | os.PathLike | None = None,
                  from_records: bool = False) -> dict[str, list[SB3Run]]:
    """``"PPO"``, ``"A2C"`` -> their runs, one per seed (:func:`train_sb3`)."""
    return {algo.upper(): [train_sb3(algo, env_kwargs, budget, s, runs_dir, results_dir, from_records)
                           for s in seeds]
            for algo in SB3_ALGORITHMS}


def evaluate_sb3(runs: Mapping[str, Sequence[SB3Run]], n_episodes: int, seed: int = 0) -> dict[str, list[Any]]:
    """Each SB3 run's deterministic policy over ``n_episodes`` seeded episodes (SPEC §3)."""
    from ..measures.evaluation import evaluate_policy
    from .run_records import derived_evaluation

    def one(r: SB3Run) -> Any:
        return derived_evaluation(r, {"n_episodes": int(n_episodes), "seed": int(seed)},
                                  lambda r: evaluate_policy(r.policy(), r.make_env(), n_episodes=n_episodes, seed=seed))

    return {label: [one(r) for r in rs] for label, rs in runs.items()}
