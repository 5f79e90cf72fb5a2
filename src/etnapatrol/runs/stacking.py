"""Runs of one shape trained stacked: K runs in one process, one batched network pass a step.

:func:`train_stacked` trains runs that differ only in their seed, or in the scalar
hyperparameters of a sweep (:data:`etnapatrol.learning.stacked.PER_AGENT_FIELDS`: learning
rate, gamma, epsilon schedule, target update, ...), with
:class:`~etnapatrol.learning.stacked.StackedLearner`: their K x num_envs envs are one vector env
and their K networks one stacked gradient step. Each run keeps its own folder, exactly as
:func:`~etnapatrol.runs.training.train` writes it (config.json, episodes.csv, evaluations.csv,
agent.pt, checkpoint.pt written atomically, done.json, resume after a kill), and ends with the
result of its solo run bit for bit (``tests/test_stacked.py``); only ``done.json`` says it was
trained stacked (``stacked_with``: the other runs' hashes).

:func:`stack_key` says which runs can share a stack; :func:`stack_groups` splits a plan into
groups (:func:`etnapatrol.runs.executors.train_many` trains each group stacked).

Memory: each run keeps its own replay memory, so a stack of K needs K runs' memory in one
process (a patrol run's memory of 100,000 ego views of Etna is 0.72 GB of palette codes once full,
3.6 GB in float32);
:func:`stack_groups` takes a ``memory_limit`` per stack and ``train_many`` gives each of its
processes an equal share of 60% of the machine's memory (:func:`memory_share`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .config import RunConfig
from .store import Run
from .training import _check_done, _close_env, _run_session, apply_device, as_run_config, prepare, train

__all__ = ["DEFAULT_MAX_STACK", "memory_share", "replay_bytes", "stack_groups", "stack_key", "train_stacked"]

#: The most runs :func:`stack_groups` puts in one stack by default (the issue's five seeds).
DEFAULT_MAX_STACK = 5


def stack_key(run_config: RunConfig) -> str | None:
    """A key equal for runs that can train stacked, or None for a run that cannot (one env, or
    an agent the stacked step does not support: bf16, a dueling head, the autograd step)."""
    from ..learning.stacked import PER_AGENT_FIELDS, stack_problem

    agent = run_config.agent_config()
    if run_config.num_envs < 2 or stack_problem([agent]) is not None:
        return None
    payload = run_config.hash_payload()
    payload.pop("seed")
    payload["agent"] = {k: v for k, v in agent.to_dict().items() if k not in PER_AGENT_FIELDS}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def replay_bytes(run_config: RunConfig) -> int:
    """Bytes of the run's replay memory once full (observations and next observations, as the
    memory's codec stores them: palette codes for float images, the palette itself aside)."""
    from ..learning.replay import observation_codec

    env = run_config.make_env()
    try:
        space = env.observation_space
    finally:
        env.close()
    codec = observation_codec(space.shape, space.dtype)
    return 2 * int(run_config.agent_config().memory_size) * int(math.prod(codec.stored_shape)) * \
        codec.stored_dtype.itemsize


def memory_share(processes: int, fraction: float = 0.6) -> int:
    """``fraction`` of this machine's memory shared by ``processes`` training processes: the
    replay memory one stack may hold (:func:`stack_groups`' ``memory_limit``)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return int(fraction * total / max(1, int(processes)))


def stack_groups(run_configs: Mapping[str, RunConfig], max_stack: int = DEFAULT_MAX_STACK,
                 memory_limit: int | None = None) -> list[list[str]]:
    """The run hashes of ``run_configs`` (hash -> config) in groups to train together: runs of
    one :func:`stack_key`, in plan order, at most ``max_stack`` a group and, with
    ``memory_limit``, at most that many bytes of full replay memory a group (:func:`replay_bytes`);
    a run that cannot be stacked (or ``max_stack=1``) is a group of one."""
    if isinstance(max_stack, bool) or not isinstance(max_stack, int) or max_stack < 1:
        raise ValueError(f"max_stack must be a positive integer, got {max_stack!r}")
    groups: list[list[str]] = []
    open_groups: dict[str, tuple[list[str], list[int]]] = {}
    for run_hash, config in run_configs.items():
        key = stack_key(config) if max_stack > 1 else None
        size = replay_bytes(config) if key is not None and memory_limit is not None else 0
        group, used = open_groups.get(key, (None, [0])) if key is not None else (None, [0])
        if group is None or len(group) >= max_stack or (memory_limit is not None and used[0] + size > memory_limit):
            group, used = [run_hash], [size]
            groups.append(group)
            if key is not None:
                open_groups[key] = (group, used)
        else:
            group.append(run_hash)
            used[0] += size
    return groups


def train_stacked(
    run_configs: Iterable[RunConfig | Mapping[str, Any]],
    runs_dir: str | os.PathLike = "runs",
    *,
    resume: bool = True,
    progress: bool = False,
    checkpoint_every: int = 10,
    device: str | None = None,
    force: bool = False,
    keep_checkpoint: bool = True,
    on_episode: Any = None,
) -> list[Run]:
    """Train runs of one :func:`stack_key` together and return their Runs in input order.

    The arguments are :func:`~etnapatrol.runs.training.train`'s, for every run. Finished runs
    are cache hits; runs resumed from checkpoints at different episodes train in stacks of the
    runs at the same episode (a run alone trains solo). Raises ValueError when the runs cannot
    share a stack.
    """
    configs = [apply_device(as_run_config(c), device) for c in run_configs]
    keys = {stack_key(c) for c in configs}
    if None in keys or len(keys) > 1:
        raise ValueError("these runs cannot train stacked: they differ in more than their seed and "
                         "scalar hyperparameters, or one of them is not stackable (num_envs 1, bf16, "
                         "dueling); train them with train() or train_many(stack=False)")
    runs_dir = Path(runs_dir)
    runs = [Run(runs_dir / c.run_hash(), c) for c in configs]
    todo: dict[str, tuple[Run, RunConfig]] = {}
    for run, config in zip(runs, configs):
        if run.is_done and not force:
            _check_done(run, run.hash)
        else:
            todo.setdefault(run.hash, (run, config))
    if len(todo) == 1:
        (run, config), = todo.values()
        train(config, runs_dir, resume=resume, progress=progress, checkpoint_every=checkpoint_every,
              force=force, keep_checkpoint=keep_checkpoint, on_episode=on_episode)
    elif todo:
        _train_together(list(todo.values()), resume=resume, progress=progress,
                        checkpoint_every=checkpoint_every, force=force,
                        keep_checkpoint=keep_checkpoint, on_episode=on_episode)
    return runs


def _train_together(todo: Sequence[tuple[Run, RunConfig]], **session: Any) -> None:
    from ..learning.stacked import SharedVectorEnv, StackedLearner, move_env

    prepared = [prepare(config) for _, config in todo]  # validates every run before any is touched
    hashes = [run.hash for run, _ in todo]
    with contextlib.ExitStack() as stack:
        for env, _ in prepared:
            stack.callback(_close_env, env)
        logs = [stack.enter_context(_run_session(run, config, agent, stacked_with=tuple(
                    h for h in hashes if h != run.hash), **session))
                for (run, config), (_, agent) in zip(todo, prepared)]
        live = [(config, agent, log) for (_, config), (_, agent), log in zip(todo, prepared, logs)
                if log is not None and agent.episode < config.budget.episodes]
        by_episode: dict[int, list] = {}
        for entry in live:  # resumed runs may stand at different episodes
            by_episode.setdefault(int(entry[1].episode), []).append(entry)
        for episode, entries in sorted(by_episode.items()):
            remaining = entries[0][0].budget.episodes - episode
            if len(entries) == 1:
                _, agent, log = entries[0]
                agent.learn(remaining, callback=log)
                continue
            big = entries[0][0].replace(num_envs=entries[0][0].num_envs * len(entries)).make_training_env()
            shared = SharedVectorEnv(big, len(entries))
            stack.callback(_close_env, big)
            for (_, agent, _), block in zip(entries, shared.blocks):
                move_env(agent, block)
            StackedLearner([agent for _, agent, _ in entries], shared).learn(
                remaining, callbacks=[log for _, _, log in entries])
