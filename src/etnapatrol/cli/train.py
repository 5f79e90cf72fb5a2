"""``etnapatrol train``, ``etnapatrol evaluate``, ``etnapatrol runs list`` and ``etnapatrol runs plot``.

    etnapatrol train --map etna --preset ddqn --obs rgb --relevance interest --budget quick \\
        --seed 0 --out runs [--num-envs N] [--set learning_rate=1e-4 --set recovery_rate=0.1 ...]
    etnapatrol evaluate RUN --episodes 20 [--masked] [--which best|last] [--json FILE]
    etnapatrol runs list [--dir runs]
    etnapatrol runs plot RUN [-o FILE] [--dir runs]

``--set key=value`` sets any DQNConfig field or environment parameter, parsed to its type
(``agent.key=`` / ``env.key=`` when a name is both). Every input is checked, and the env and agent
are built, before any training: a mistake costs a message (exit 2), not a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import inspect
import json
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal

from . import add_map_changed, int_at_least, one_line, output_file, output_folder

__all__ = ["register", "parse_set_options", "UsageError"]

_BUDGET_NAMES = ("thesis", "study", "quick", "smoke")


class UsageError(ValueError):
    """A command-line input that cannot work; its message says which and how to fix it."""


# --------------------------------------------------------------------------------------------
# --set key=value
# --------------------------------------------------------------------------------------------


def _agent_fields() -> dict[str, Any]:
    from etnapatrol.learning.config import DQNConfig

    return _dataclass_types(DQNConfig)


def _dataclass_types(cls: type) -> dict[str, Any]:
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # noqa: BLE001 - unresolvable annotation: fall back to the default's type
        hints = {}
    out = {}
    for f in dataclasses.fields(cls):
        tp = hints.get(f.name)
        if tp is None or isinstance(tp, str):
            default = f.default if f.default is not dataclasses.MISSING else None
            tp = type(default) if default is not None else Any
        out[f.name] = tp
    return out


def _env_parameters() -> dict[str, Any]:
    """Environment parameters settable with --set: PatrolParams fields and PatrolEnv keywords."""
    params: dict[str, Any] = {}
    try:
        from etnapatrol.problem.dynamics import PatrolParams

        params.update(_dataclass_types(PatrolParams))
    except ImportError:
        pass
    try:
        from etnapatrol.problem.env import PatrolEnv

        signature = inspect.signature(PatrolEnv.__init__)
        try:
            hints = typing.get_type_hints(PatrolEnv.__init__)
        except Exception:  # noqa: BLE001
            hints = {}
        for name, p in signature.parameters.items():
            if name == "self" or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                continue
            tp = hints.get(name)
            if tp is None:
                tp = type(p.default) if p.default not in (inspect.Parameter.empty, None) else Any
            params.setdefault(name, tp)
    except ImportError:
        pass
    # The budget sets the moves; these have their own options.
    for own in ("max_steps", "map", "obs", "relevance", "render_mode"):
        params.pop(own, None)
    return params


def _union_args(tp: Any) -> tuple[Any, ...] | None:
    origin = typing.get_origin(tp)
    if origin is typing.Union or (hasattr(types, "UnionType") and origin is types.UnionType):
        return typing.get_args(tp)
    return None


_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def parse_value(key: str, text: str, tp: Any) -> Any:
    """``text`` parsed to the type ``tp`` of the parameter ``key``; UsageError if it does not fit."""
    union = _union_args(tp)
    if union is not None:
        if type(None) in union and text.strip().lower() in {"none", "null"}:
            return None
        errors = []
        for arg in union:
            if arg is type(None):
                continue
            try:
                return parse_value(key, text, arg)
            except UsageError as exc:
                errors.append(str(exc))
        raise UsageError(errors[0] if errors else f"--set {key}={text}: cannot parse the value")
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        for c in choices:
            if str(c) == text or (isinstance(c, bool) and text.lower() in (_TRUE if c else _FALSE)):
                return c
        raise UsageError(f"--set {key}={text}: choose one of {', '.join(map(str, choices))}")
    if tp is bool:
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise UsageError(f"--set {key}={text}: expected a boolean (true/false)")
    if tp is int:
        try:
            return int(text)
        except ValueError:
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            if math.isfinite(value) and value == int(value):
                return int(value)
            raise UsageError(f"--set {key}={text}: expected a whole number") from None
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise UsageError(f"--set {key}={text}: expected a number") from None
    if tp is str:
        return text
    if origin in (tuple, list) or tp in (tuple, list):
        args = typing.get_args(tp)
        element = args[0] if args else Any
        items = [t.strip() for t in text.strip("()[] ").split(",") if t.strip()]
        parsed = [parse_value(key, t, element) for t in items]
        return tuple(parsed) if (origin is tuple or tp is tuple) else parsed
    # Any or an unusual type: JSON if it parses (numbers, true/false, null, lists), else the text.
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_set_options(items: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``--set key=value`` items -> (DQNConfig overrides, env parameters), each parsed to its type."""
    agent_types = _agent_fields()
    env_types = _env_parameters()
    agent: dict[str, Any] = {}
    env: dict[str, Any] = {}
    for item in items:
        if item.strip() == "list":  # the names, one group a line, instead of in every error message
            print("agent (DQNConfig) fields: " + ", ".join(sorted(agent_types)))
            print("environment parameters: " + ", ".join(sorted(env_types)))
            raise SystemExit(0)
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: write key=value, for example --set learning_rate=1e-4")
        scope = None
        if key.startswith(("agent.", "env.")):
            scope, key = key.split(".", 1)
        in_agent, in_env = key in agent_types, key in env_types
        if key == "max_steps":
            raise UsageError("--set max_steps: the budget sets the moves per episode; use --max-steps N")
        if scope == "agent" and not in_agent or scope == "env" and not in_env or not (in_agent or in_env):
            known = sorted(agent_types) if scope == "agent" else sorted(env_types) if scope == "env" else sorted(
                set(agent_types) | set(env_types)
            )
            close = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            # One screen line: the close names, and where the full list is (`--set list`).
            raise UsageError(f"--set {key}: unknown parameter{hint} (`--set list` names all {len(known)})")
        if scope is None and in_agent and in_env:
            raise UsageError(f"--set {key}: both an agent and an environment parameter; write agent.{key}= or env.{key}=")
        if scope == "agent" or (scope is None and in_agent):
            agent[key] = parse_value(key, text, agent_types[key])
        else:
            env[key] = parse_value(key, text, env_types[key])
    return agent, env


# --------------------------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------------------------


def _error(command: str, exc: BaseException | str) -> int:
    print(f"etnapatrol {command}: error: {one_line(exc)}", file=sys.stderr)
    return 2


def _user_errors() -> tuple[type[BaseException], ...]:
    from etnapatrol.runs.store import CheckpointError, RunLockedError

    errors: list[type[BaseException]] = [ValueError, TypeError, KeyError, FileNotFoundError, CheckpointError,
                                         RunLockedError]
    try:
        from etnapatrol.problem.maps import MapError

        errors.append(MapError)
    except ImportError:
        pass
    return tuple(errors)


def open_run(run: str, runs_dir: str) -> Any:
    """``Run.open``, plus ``latest``: the run most recently started under ``runs_dir``."""
    from etnapatrol.runs.store import CONFIG_FILE, Run

    if str(run) == "latest" and not (Path(run) / CONFIG_FILE).exists():
        folders = [p for p in Path(runs_dir).glob(f"*/{CONFIG_FILE}")] if Path(runs_dir).is_dir() else []
        if not folders:
            raise FileNotFoundError(f"no run under {runs_dir} yet; train one with `etnapatrol train --out {runs_dir}`")
        return Run(max(folders, key=lambda p: p.stat().st_mtime_ns).parent)
    return Run.open(run, runs_dir)


def load_run_agent(run: Any, which: str, env: Any) -> Any:
    """``run.load_agent``, with the command-line fix for weights that cannot be read."""
    try:
        return run.load_agent(which, env=env)
    except ValueError as exc:
        if "agent file" not in str(exc):
            raise
        raise UsageError(f"run {run.hash}: its weights {run.agent_path} cannot be read ({one_line(exc)[:200]}); "
                         f"train it again with `etnapatrol train ... --restart`") from None


def env_on_map(config: Any, map_arg: str, run_hash: str) -> Any:
    """The run's env (``config.make_env``) on another map, ``map_arg`` (a name under maps/ or a map
    folder), without a general run's training pool; a UsageError when the agent's network cannot
    read that map's observations (a per-map agent's view is as large as its own map)."""
    trained = config.make_env(pool=None)
    try:
        env = config.make_env(map=str(map_arg), pool=None)  # loaded with the run's own map options
    finally:
        wanted = trained.observation_space.shape
        trained.close()
    got = env.observation_space.shape
    if wanted != got:
        name = env.patrol_map.name
        env.close()
        general = "" if config.preset == "general" else \
            ", or train a general agent (--preset general), which flies any map up to its window"
        raise UsageError(f"run {run_hash} ({config.describe()}) reads observations of shape {wanted}; map "
                         f"{name!r} gives {got}: evaluate it on its own map (leave out --map), train on this "
                         f"map{general}")
    return env


def _build_run_config(args: argparse.Namespace) -> Any:
    from etnapatrol.runs.budgets import BUDGETS, Budget, get_budget
    from etnapatrol.runs.config import RunConfig

    agent_overrides, env_params = parse_set_options(args.set or [])
    if args.budget not in BUDGETS:
        known = ", ".join(f"{b.name} ({b.episodes} episodes x {b.max_steps} moves)" for b in BUDGETS.values())
        close = difflib.get_close_matches(args.budget, list(BUDGETS), n=1)
        hint = f"did you mean --budget {close[0]}? " if close else ""
        raise UsageError(f"--budget {args.budget}: unknown budget {args.budget!r}; {hint}known budgets: {known}; "
                         f"or give --episodes N --max-steps M for a custom one")
    budget = get_budget(args.budget)
    if args.episodes is not None or args.max_steps is not None:
        budget = Budget(
            "custom",
            episodes=args.episodes if args.episodes is not None else budget.episodes,
            max_steps=args.max_steps if args.max_steps is not None else budget.max_steps,
        )
    return RunConfig.create(map=args.map, preset=args.preset, obs=args.obs, relevance=args.relevance,
                            budget=budget, seed=args.seed, num_envs=args.num_envs,
                            agent=agent_overrides, **env_params)


def _cmd_train(args: argparse.Namespace) -> int:
    from etnapatrol.runs.training import prepare, train

    user_errors = _user_errors()
    if args.drones is not None or args.preset == "fleet":
        from .fleet import train as train_fleet

        return train_fleet(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _error("train", f"--out {out} is a file; give a folder for the run folders (it is made if missing)")
    output_folder(out, "--out")
    try:
        run_config = _build_run_config(args)
        # Build env and agent once: an impossible value fails here, before any training.
        env, _agent = prepare(run_config, device=args.device)
        env.close()
    except user_errors as exc:
        return _error("train", exc)
    try:
        run = train(
            run_config,
            args.out,
            resume=not args.restart,
            progress=not args.no_progress,
            checkpoint_every=args.checkpoint_every,
            device=args.device,
            force=args.restart,
        )
    except user_errors as exc:
        return _error("train", exc)
    except KeyboardInterrupt:
        print(_interrupted_message(run_config, args), file=sys.stderr)
        return 130
    done = run.done_info or {}
    episodes = run.episodes
    print(f"run {run.hash}: {run.config.describe()}")
    lines = [("folder", str(run.path)),
             ("episodes", f"{len(episodes['reward'])}/{run.config.budget.episodes}")]
    if len(episodes["reward"]):
        lines += [("best reward", f"{done.get('best_reward', float('nan')):.3f}"),
                  ("final filtered reward", f"{episodes['filtered_reward'][-1]:.3f}"),
                  ("final kappa", f"{episodes['kappa'][-1]:.3f}")]
    if "wall_time" in done:
        lines.append(("wall time", f"{done['wall_time']:.1f} s"))
    for label, value in lines:
        print(f"  {label:<22}{value}")
    return 0


def _interrupted_message(run_config: Any, args: argparse.Namespace) -> str:
    """One line after Ctrl-C: where the run can resume from, or that nothing was saved yet."""
    from etnapatrol.runs.store import CHECKPOINT_FILE
    from etnapatrol.runs.training import apply_device

    run_dir = Path(args.out) / apply_device(run_config, args.device).run_hash()
    checkpoint = run_dir / CHECKPOINT_FILE
    if checkpoint.exists():
        return (f"etnapatrol train: interrupted; run the same command again to resume from the checkpoint "
                f"{checkpoint}, or add --restart to start over")
    return (f"etnapatrol train: interrupted before the first checkpoint (written every "
            f"{args.checkpoint_every} episodes, --checkpoint-every); nothing to resume: the same command "
            f"starts {run_dir} afresh")


_METRICS = (("kappa", "kappa"), ("t_mean", "T_mean"), ("t_eff", "T_eff"),
            ("weighted_idleness", "weighted idle"), ("illegal_moves", "illegal moves"),
            ("reversal_share", "reversals"), ("longest_loop", "longest loop"), ("stuck_steps", "stuck steps"),
            ("return", "return"))


def with_lookahead(policy: Any, depth: int, config: Any) -> Any:
    """``policy`` searched ``depth`` moves ahead on the env's dynamics, at its run's discount
    (:class:`etnapatrol.learning.lookahead.LookaheadPolicy`)."""
    from etnapatrol.learning.lookahead import LookaheadPolicy

    return LookaheadPolicy(policy, depth=depth, gamma=config.agent.gamma)


def _as_policy(agent: Any) -> Any:
    """The agent, if it speaks the PatrolPolicy protocol (reset, act)."""
    if callable(getattr(agent, "act", None)) and callable(getattr(agent, "reset", None)):
        return agent
    raise TypeError("the agent does not implement the PatrolPolicy protocol (reset, act)")


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from etnapatrol.measures.evaluation import evaluate_policy

    if args.json:
        output_file(args.json, "--json")
    user_errors = _user_errors()
    from .fleet import evaluate as evaluate_fleet, is_fleet_run

    if is_fleet_run(args.run):
        if args.map is not None:
            return _error("evaluate", f"--map flies a single drone's run on another map; {args.run} is a fleet "
                                      f"run: leave out --map to test it on its own map")
        return evaluate_fleet(args)
    try:
        if Path(args.run).suffix == ".pt" and Path(args.run).is_file():  # a kept policy (results/weights)
            from etnapatrol.study import load_kept_policy

            policy, env = load_kept_policy(args.run)
            config, run_hash, which = policy.run_config, policy.run_hash, f"kept ({Path(args.run).name})"
            if args.map is not None:
                env.close()
                env = env_on_map(config, args.map, run_hash)
        else:
            run = open_run(args.run, args.dir)
            if args.map is None:
                run.check_map(allow_changed=args.map_changed == "ok")
                env = run.make_env()
            else:
                env = env_on_map(run.config, args.map, run.hash)
            policy = _as_policy(load_run_agent(run, args.which, env))
            config, run_hash, which = run.config, run.hash, f"{args.which} weights"
            policy.training_epsilon = config.final_epsilon()
        if args.map is not None:
            which += f", flown on map {env.patrol_map.name!r} (--map)"
        if args.lookahead is not None:
            policy = with_lookahead(policy, args.lookahead, config)
            which += f", lookahead {args.lookahead}"
    except user_errors as exc:
        return _error("evaluate", exc)
    result = evaluate_policy(policy, env, n_episodes=args.episodes, seed=args.seed, masked=args.masked,
                             protocol=args.protocol, epsilon=args.epsilon, start=args.start)
    summary = result.summary()
    if getattr(policy, "masks_illegal", False):
        mask = "on (legal moves only: the agent's own, mask_illegal)"
    else:
        mask = "on (legal moves only)" if args.masked else "off (illegal moves possible)"
    from etnapatrol.problem.dynamics import PatrolParams

    moves, thesis_moves = env.params.max_steps, PatrolParams().max_steps
    print(f"run {run_hash} ({config.describe()}), {which}")
    print(f"  {args.episodes} episodes x {moves} moves, action mask {mask}"
          + ("" if moves == thesis_moves else
             f"; not comparable with {thesis_moves}-move episodes (the thesis', `etnapatrol baselines`')"))
    print(f"  {_protocol_line(result.extra, config.final_epsilon())}")
    print(f"  {'metric':<14}{'mean':>10}{'std':>10}{'95% CI':>22}")
    for key, label in _METRICS:
        if key not in summary:
            continue
        s = summary[key]
        ci = f"[{s['ci_low']:.3f}, {s['ci_high']:.3f}]"
        print(f"  {label:<14}{s['mean']:>10.3f}{s['std']:>10.3f}{ci:>22}")
    if args.json:
        data = result.to_dict() if hasattr(result, "to_dict") else {"summary": summary}
        data = {"run": run_hash, "which": args.which, "masked": result.masked, "seed": args.seed, **data}
        Path(args.json).write_text(json.dumps(data, indent=2, default=_json_default) + "\n")
        print(f"  written to {args.json}")
    env.close()
    return 0


def _protocol_line(extra: dict, final_epsilon: float) -> str:
    """What the test was: its protocol, its epsilon and where its episodes started."""
    eps, protocol = float(extra["epsilon"]), str(extra["protocol"])
    if eps == 0:
        how = "greedy (every move the agent's own)"
    else:
        own = " (the run's final training epsilon, as the thesis' tests)" if eps == final_epsilon else ""
        how = f"epsilon-greedy at epsilon {eps:g}{own}: a uniformly random move of the 8 with that probability"
    starts = "the map's take-off cell" if extra["start"] == "takeoff" else "seeded random cells"
    return f"protocol {protocol}: {how}; starts: {starts}"


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number: give a probability such as 0.1") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability: give a value from 0 to 1")
    return value


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def _cmd_runs_list(args: argparse.Namespace) -> int:
    from etnapatrol.runs.store import format_runs_table, list_runs

    rows = list_runs(args.dir)
    if not rows:
        print(f"no runs under {args.dir}")
        return 0
    sys.stdout.write(format_runs_table(rows))
    return 0


def _cmd_runs_plot(args: argparse.Namespace) -> int:
    from etnapatrol import plotting

    if args.output:
        output_file(args.output, "-o")
    user_errors = _user_errors()
    try:
        run = open_run(args.run, args.dir)
        episodes = run.episodes
    except user_errors as exc:
        return _error("runs plot", exc)
    done = len(episodes["reward"])
    if done == 0:
        return _error("runs plot", f"run {run.hash} has no finished episode yet; plot it once one has ended")
    total = run.config.budget.episodes
    title = f"{run.config.describe()}: {done}/{total} episodes"
    figure = plotting.learning_curves({run.hash: run}, metrics=tuple(args.metrics), title=title)
    path = plotting.save_figure(figure, args.output or (run.path / "training.png"))
    last = {m: float(episodes[m][-1]) for m in args.metrics}
    print(f"run {run.hash}: {done}/{total} episodes; last " +
          ", ".join(f"{m} {v:.3f}" for m, v in last.items()) + f"; written to {path}")
    return 0


def _cmd_runs_help(parser: argparse.ArgumentParser) -> Any:
    def handler(args: argparse.Namespace) -> int:
        parser.print_help(sys.stderr)
        return 2

    return handler


# --------------------------------------------------------------------------------------------
# registration
# --------------------------------------------------------------------------------------------


_positive_int = int_at_least(1)
_non_negative_int = int_at_least(0)


def _set_handler(parser: argparse.ArgumentParser, handler: Any) -> None:
    parser.set_defaults(handler=handler, func=handler)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train``, ``evaluate`` and ``runs`` to the ``etnapatrol`` command."""
    p = subparsers.add_parser(
        "train",
        help="train a DQN / Double DQN agent into a run folder (cached, resumable)",
        description="Train an agent; the run folder is named by the config's hash, so a finished "
        "run is returned at once and a killed run resumes from its last checkpoint.",
    )
    p.add_argument("--map", default="etna", help="map name under maps/ or a map folder (default: etna)")
    p.add_argument("--preset", default="ddqn",
                   help="agent preset: dqn, ddqn, tuned (thesis), appendix, appendix-tuned (the thesis' "
                        "code), patrol (beyond the thesis) or general (the patrol on a pool of maps, flies any map "
                        "of at most 20 x 20 cells; docs/general.md) (default: ddqn)")
    p.add_argument("--obs", default=None,
                   help="observation: rgb, channels, position or ego (default: the preset's, else rgb)")
    p.add_argument("--relevance", default="interest", help="interest or homogeneous (default: interest)")
    p.add_argument("--budget", default="quick", help=f"training budget: {', '.join(_BUDGET_NAMES)} (default: quick)")
    p.add_argument("--episodes", type=_positive_int, default=None, help="override the budget's episodes")
    p.add_argument("--max-steps", type=_positive_int, default=None, help="override the budget's moves per episode")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="run seed (default: 0)")
    p.add_argument("--drones", type=_positive_int, default=None, metavar="N",
                   help="train a fleet of N drones (one shared Double DQN, the fleet preset; issue 20)")
    p.add_argument("--out", default="runs", help="folder of the run folders (default: runs)")
    p.add_argument("--num-envs", type=_positive_int, default=None,
                   help="parallel environments (default: the preset's, else 1)")
    p.add_argument("--device", default=None, help="cpu, cuda or auto (default: the config's)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="set a DQNConfig field or an environment parameter (repeatable), e.g. --set learning_rate=1e-4",
    )
    p.add_argument("--checkpoint-every", type=_positive_int, default=10, help="episodes between checkpoints")
    p.add_argument("--restart", action="store_true", help="train from scratch even if the run exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _set_handler(p, _cmd_train)

    p = subparsers.add_parser(
        "evaluate",
        help="evaluate a trained run over N seeded episodes (kappa, T_mean, T_eff, illegal moves)",
    )
    p.add_argument("run", metavar="RUN", help="a run folder, a run hash (prefix) under --dir, latest, or a kept "
                                             "policy file (results/weights/*.pt)")
    p.add_argument("--dir", default="runs", help="folder of the run folders (default: runs)")
    p.add_argument("--episodes", type=_positive_int, default=20, help="evaluation episodes (default: 20)")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="seed of the episodes' starts (default: 0)")
    p.add_argument("--masked", action="store_true", help="choose among legal moves only (action mask)")
    p.add_argument("--which", choices=("best", "last"), default="best", help="weights to evaluate (default: best)")
    p.add_argument("--protocol", choices=("greedy", "thesis"), default="greedy",
                   help="test protocol: greedy (every move the agent's own; default) or thesis (epsilon-greedy "
                        "at the run's final training epsilon, as the thesis' own tests)")
    p.add_argument("--epsilon", type=_probability, default=None, metavar="E",
                   help="test epsilon-greedy at E instead (a random move of the 8 with probability E)")
    p.add_argument("--start", choices=("random", "takeoff"), default=None,
                   help="where episodes start: seeded random cells or the map's take-off cell "
                        "(default: the run's own start rule)")
    p.add_argument("--lookahead", type=_positive_int, default=None, metavar="D",
                   help="search D moves ahead on the env's own dynamics, the agent's Q at the leaves "
                        "(8**D move sequences a move; D in 1..4); default: the agent's greedy act")
    p.add_argument("--map", default=None, metavar="MAP",
                   help="fly the run on another map (a name under maps/ or a map folder): any map for a general "
                        "run (--preset general) up to its window, a map of the same size for a per-map run; "
                        "default: the run's own map")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the per-episode results as JSON")
    add_map_changed(p)
    _set_handler(p, _cmd_evaluate)

    runs = subparsers.add_parser("runs", help="list the training runs, plot one")
    runs_sub = runs.add_subparsers(dest="runs_command", metavar="{list,plot}")
    p = runs_sub.add_parser("list", help="one line per run: hash, map, preset, obs, budget, seed, status")
    p.add_argument("--dir", default="runs", help="folder of the run folders (default: runs)")
    _set_handler(p, _cmd_runs_list)
    p = runs_sub.add_parser("plot", help="learning curves of a run, finished or still training (PNG)")
    p.add_argument("run", metavar="RUN", help="a run folder, a run hash (prefix) under --dir, or latest")
    p.add_argument("--dir", default="runs", help="folder of the run folders (default: runs)")
    p.add_argument("-o", "--output", default=None, metavar="FILE",
                   help="PNG to write (default: training.png in the run folder)")
    p.add_argument("--metrics", nargs="+", default=["reward", "kappa", "t_eff"],
                   choices=["reward", "kappa", "t_eff", "t_mean", "coverage", "illegal_moves", "loss", "epsilon"],
                   help="episode columns to draw (default: reward kappa t_eff)")
    _set_handler(p, _cmd_runs_plot)
    _set_handler(runs, _cmd_runs_help(runs))
