"""``etnapatrol export``: a policy's patrol on a map as GeoJSON, a QGroundControl .plan, a MAVLink
WPL file or a PNG (:mod:`etnapatrol.field.export`).

    etnapatrol export RUN [--dir runs] [--which best|last] [--map MAP] ... -o patrol.plan
    etnapatrol export --policy tour --map etna --moves 300 --start 14,7 --altitude 60 -o tour.plan
    etnapatrol export --policy general --map my_area [--weights RUN_OR_AGENT_PT] -o patrol.plan
    etnapatrol export --policy rollout-learned --map my_area --weights results/scorer/search/pooled_seed{0,1,2,3,4}.json [--horizon 300] -o patrol.plan
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import UserError, add_map_changed, comma_ints, int_at_least, one_line, output_file


_cell = comma_ints(2, "ROW,COL (two integers, e.g. 14,7)")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def register(subparsers) -> None:
    """Add ``export`` to the ``etnapatrol`` command."""
    from ..field.export import DEFAULT_ALTITUDE_M, FORMATS, MISSION_ENDS

    p = subparsers.add_parser(
        "export", help="write a patrol (a trained run or a baseline) as GeoJSON, .plan, WPL or PNG",
        description="Fly a policy for --moves moves from --start on a map and write its path: GeoJSON "
                    "(RFC 7946), a QGroundControl .plan (take-off, one waypoint a cell at --altitude "
                    "metres above the start cell, return to launch or land, a geofence around the area), "
                    "a MAVLink QGC WPL 110 file with the same items, or a PNG over the map. The map needs a geographic anchor (`etnapatrol gridmap --anchor`).")
    p.add_argument("run", nargs="?", metavar="RUN",
                   help="a trained run: its folder, its hash (prefix) under --dir, or latest; or give --policy")
    p.add_argument("--policy", metavar="NAME",
                   help="a baseline instead of a run: random, greedy, lawnmower, tour, or any name "
                        "`etnapatrol baselines` knows; or general: a trained general agent (--weights, "
                        "else the latest finished general run under --dir) on any map that fits its window; "
                        "or planner-learned: the scored planner of a policy search (--weights FILE.json, "
                        "e.g. results/scorer/search/pooled_seed0.json), on any map; or rollout-learned: the "
                        "rollout over the scored planners of one or more policy searches and the idleness "
                        "planner (--weights FILE.json ...; five searches: the goal table's learned row)")
    p.add_argument("--weights", type=Path, nargs="+", default=None, metavar="PATH",
                   help="--policy general: a general run's folder, its agent.pt, or a kept policy file; "
                        "--policy planner-learned: a policy search's file; --policy rollout-learned: one "
                        "or more policy searches' files")
    p.add_argument("--horizon", type=int_at_least(1), default=None, metavar="H",
                   help=f"--policy {LEARNED_ROLLOUT}: the moves each rollout flies (default 100; 300 flies "
                        f"lower on the unseen map, at about twice the time)")
    p.add_argument("--dir", default="runs", help="folder of the run folders (default: runs)")
    p.add_argument("--which", choices=("best", "last"), default="best", help="a run's weights (default: best)")
    p.add_argument("--lookahead", type=int_at_least(1), default=None, metavar="D",
                   help="a trained agent (a RUN, or --policy general) searching D moves ahead on the "
                        "map's dynamics (D in 1..4; default: its greedy act)")
    add_map_changed(p)
    p.add_argument("--map", default=None,
                   help="map name or folder (default: the run's own map; etna for a --policy)")
    p.add_argument("--moves", type=int_at_least(1), default=300, help="moves to fly (default: 300)")
    p.add_argument("--start", type=_cell, nargs="+", default=None, metavar="ROW,COL",
                   help="start cell (default: the map's take-off cell); with --drones N, one a drone "
                        "(default: the take-off cell and its nearest cells)")
    p.add_argument("--drones", type=int_at_least(1), default=None, metavar="N",
                   help="a fleet of N drones (a fleet run, or --policy cyclic|partition|planner|greedy|random): "
                        "one .plan/.wpl a drone, or one GeoJSON, and a PNG of every path")
    p.add_argument("--seed", type=int_at_least(0), default=0,
                   help="episode seed: the random and greedy baselines' choices follow it (default: 0)")
    p.add_argument("--altitude", type=_positive_float, default=DEFAULT_ALTITUDE_M, metavar="M",
                   help=f"flight altitude above the take-off point, metres (default: {DEFAULT_ALTITUDE_M:g})")
    p.add_argument("--speed", type=_positive_float, default=15.0, metavar="M/S",
                   help="cruise speed in metres per second: the .plan's cruiseSpeed and the flight time printed "
                        "(default: 15)")
    p.add_argument("--end", choices=MISSION_ENDS, default="rtl",
                   help="how the .plan / WPL mission ends: rtl (return to launch) or land where the patrol "
                        "ends (default: rtl)")
    p.add_argument("--hold", type=float, default=0.0, metavar="S", help="hold time at each waypoint, seconds "
                                                                         "(default: 0)")
    p.add_argument("--format", choices=tuple(FORMATS), default=None,
                   help="file format (default: from the suffix of -o: "
                        + ", ".join(f"{s} = {f}" for f, (_w, s) in FORMATS.items()) + ")")
    p.add_argument("-o", "--out", type=Path, required=True, metavar="FILE", help="the file to write")
    p.set_defaults(handler=run_export)


def _format(args) -> str:
    from ..field.export import FORMATS

    if args.format:
        return args.format
    by_suffix = {suffix: name for name, (_writer, suffix) in FORMATS.items()}
    by_suffix[".json"] = "geojson"
    suffix = args.out.suffix.lower()
    if suffix not in by_suffix:
        raise UserError(f"-o {args.out}: cannot tell the format from the suffix {suffix or '(none)'}; "
                        f"add --format {'|'.join(FORMATS)}")
    return by_suffix[suffix]


#: The --policy name of the scored planner whose coefficients a policy search learned.
LEARNED_PLANNER = "planner-learned"
#: The --policy name of the rollout over one or more learned planners and the idleness planner.
LEARNED_ROLLOUT = "rollout-learned"


def run_export(args) -> int:
    from ..field.export import patrol_path, write_patrol
    from ..problem.maps import load_map, map_frame

    if (args.run is None) == (args.policy is None):
        raise UserError("give a trained RUN or --policy NAME (one of the two), e.g. "
                        "`etnapatrol export --policy tour --map etna -o tour.plan`")
    if args.out.is_dir():
        raise UserError(f"-o {args.out} is a folder; give a file name, e.g. {args.out / 'patrol.plan'}")
    if args.lookahead is not None and ((args.policy is not None and args.policy != "general")
                                       or args.drones is not None):
        raise UserError("--lookahead searches a trained single-drone agent's Q-values (a RUN, or --policy "
                        "general); leave it out for a baseline --policy and for --drones")
    output_file(args.out, "-o")
    fmt = _format(args)
    if args.drones is not None:
        from .fleet import export as export_fleet

        return export_fleet(args, fmt)
    if args.start is not None and len(args.start) > 1:
        raise UserError(f"--start names {len(args.start)} cells for one drone; give one, or --drones {len(args.start)}")
    args.start = args.start[0] if args.start else None
    if args.weights is not None and args.policy not in ("general", LEARNED_PLANNER, LEARNED_ROLLOUT):
        raise UserError("--weights names a general agent's weights (--policy general) or policy searches' "
                        f"files (--policy {LEARNED_PLANNER}, --policy {LEARNED_ROLLOUT}); use it with one of them")
    if args.horizon is not None and args.policy != LEARNED_ROLLOUT:
        raise UserError(f"--horizon is the rollout's, for --policy {LEARNED_ROLLOUT}; leave it out for "
                        f"{'a trained RUN' if args.policy is None else '--policy ' + args.policy}")
    if args.weights is not None and len(args.weights) > 1 and args.policy != LEARNED_ROLLOUT:
        raise UserError(f"--weights names {len(args.weights)} files; --policy {args.policy} flies one "
                        f"(several searches make one policy only as --policy {LEARNED_ROLLOUT})")
    if args.policy == "general":
        path = _general_path(args)
    elif args.policy is not None:
        from ..classical import make_baseline

        patrol_map = load_map(args.map or "etna")
        map_frame(patrol_map)   # a map without an anchor fails before any flying
        policy = (_learned_planner(args.weights) if args.policy == LEARNED_PLANNER
                  else _learned_rollout(args.weights, args.horizon or 100) if args.policy == LEARNED_ROLLOUT
                  else make_baseline(args.policy))
        path = patrol_path(policy, patrol_map, moves=args.moves, start=args.start, seed=args.seed)
    else:
        path = _run_path(args)
    write_patrol(path, args.out, fmt, altitude_m=args.altitude, hold_s=args.hold, speed_m_s=args.speed,
                 end=args.end)
    steps, _cells = path.waypoints()
    mission = {"rtl": "take-off, waypoints, return to launch, geofence",
               "land": "take-off, waypoints, landing at the end, geofence"}[args.end]
    print(f"wrote {args.out} ({fmt}): {path.policy} on {path.patrol_map.name}, {path.moves} moves from "
          f"{path.start}, {len(steps)} waypoints, {path.illegal_moves} illegal moves"
          + (f", {args.altitude:g} m above take-off ({mission})" if fmt in ("plan", "wpl") else ""))
    minutes = (path.length_m / args.speed + args.hold * len(steps)) / 60
    print(f"mission: {path.length_m / 1000:.1f} km, {minutes:.0f} min at {args.speed:g} m/s"
          + (f" with {args.hold:g} s holds" if args.hold else "") + f"; {_masking(path)}")
    stuck = _stuck_warning(path)
    if stuck:
        print(f"etnapatrol export: warning: {stuck}", file=sys.stderr)
    return 0


def _learned_planner(weights):
    """The scored planner of a saved policy search (etnapatrol.runs.policy_search)."""
    from ..runs.policy_search import load_planner

    if weights is None:
        raise UserError(f"--policy {LEARNED_PLANNER} flies the coefficients of a policy search: give its file "
                        f"with --weights, e.g. --weights results/scorer/search/pooled_seed0.json "
                        f"(made by scripts/scorer_table.py --measure)")
    try:
        return load_planner(weights[0])
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(f"--weights: {exc}") from None


def _learned_rollout(weights, horizon: int = 100):
    """The rollout over the scored planners of saved policy searches and the idleness planner
    (:class:`etnapatrol.classical.rollout.MultiBaseRollout`): one base a search, and the hand one."""
    from ..classical.rollout import MultiBaseRollout, RolloutPlanner
    from ..classical.scored import ScoredRollout
    from ..runs.policy_search import SearchResult

    if weights is None:
        raise UserError(f"--policy {LEARNED_ROLLOUT} flies the rollout over the planners of policy searches: "
                        f"give their files with --weights, e.g. --weights "
                        f"results/scorer/search/pooled_seed0.json ... pooled_seed4.json "
                        f"(made by scripts/scorer_table.py --measure)")
    bases = []
    for path in weights:
        try:
            bases.append(ScoredRollout(SearchResult.load(path).coefficients, horizon=horizon))
        except (FileNotFoundError, ValueError) as exc:
            raise UserError(f"--weights: {exc}") from None
    return MultiBaseRollout(bases + [RolloutPlanner(horizon=horizon)],
                            name=f"{LEARNED_ROLLOUT} ({len(bases)} searches, horizon {horizon})")


def _masking(path) -> str:
    """What the mask did to the path, in words (:attr:`PatrolPath.masked_moves`)."""
    if path.masked_moves is None:
        return "the policy chose among legal moves only (moves out of the area masked)"
    if path.masked_moves == 0:
        return "the agent never chose a move out of the area"
    return (f"masked {path.masked_moves} of the agent's {path.moves} moves: it chose a move out of the area "
            f"and flew its best legal move instead")


def _stuck_warning(path) -> str | None:
    """A warning when the path spends a tenth of its moves or more stuck, by the package's path
    measures: going back and forth on two cells (``stuck_steps``,
    :func:`etnapatrol.problem.metrics.path_metrics`), or round one cycle of a few cells, at most a
    quarter of the reachable area (:func:`etnapatrol.problem.metrics.longest_cycle`); else None."""
    from ..problem.metrics import STUCK_MIN_MOVES, longest_cycle, path_metrics

    m = path.patrol_map
    least = max(STUCK_MIN_MOVES, path.moves // 10)
    measures = path_metrics(path.cells[None], m.interest, m.metric_mask)
    stuck = int(measures["stuck_steps"][0])
    if stuck >= least:
        return (f"the path is stuck: {stuck} of its {path.moves} moves go back and forth on two cells "
                f"(longest {int(measures['longest_loop'][0])} moves); not a patrol worth flying")
    reachable = int((m.grid & ~m.unreachable).sum())
    moves, period, start = longest_cycle(path.cells, max(2, reachable // 4))
    if moves >= least and moves >= 2 * period:   # the cycle flown at least twice over
        return (f"the path is stuck: {moves} of its {path.moves} moves (from step {start}) go round the same "
                f"{period} cells of the {reachable} it can reach; not a patrol worth flying")
    return None


def _run_path(args):
    from ..field.export import patrol_path
    from ..problem.env import PatrolEnv
    from ..problem.maps import load_map, map_frame
    from .train import load_run_agent, open_run, with_lookahead

    try:
        run = open_run(args.run, args.dir)
    except FileNotFoundError as exc:
        raise UserError(f"{exc}; or export a baseline with --policy NAME") from None
    if args.map is None:
        run.check_map(allow_changed=args.map_changed == "ok")
    if not run.is_done:
        print(f"etnapatrol export: warning: run {run.hash} is not finished ({run.status}): its weights "
              f"are not those of a trained agent", file=sys.stderr)
    # one map, the one flown: a general run's training pool stays out
    env_kwargs = {k: v for k, v in run.env_kwargs.items() if k not in ("map", "max_steps", "start", "pool")}
    patrol_map = load_map(args.map if args.map is not None else run.config.env.get("map", "etna"))
    map_frame(patrol_map)
    trained_env = run.make_env(pool=None)  # its network's shape; a general run's pool is not needed
    try:
        agent = load_run_agent(run, args.which, trained_env)
        export_env = PatrolEnv(map=patrol_map, **env_kwargs)
        wanted, got = trained_env.observation_space.shape, export_env.observation_space.shape
        export_env.close()
        if wanted != got:
            raise UserError(f"run {run.hash} learned on {run.config.describe()} with observations of shape {wanted}; "
                            f"map {patrol_map.name!r} gives {got}: export it on its own map (leave out --map) "
                            f"or train on this map")
    finally:
        trained_env.close()
    name = f"run {run.hash} ({args.which} weights)"
    if args.lookahead is not None:
        agent = with_lookahead(agent, args.lookahead, run.config)
        name = f"run {run.hash} ({args.which} weights, lookahead {args.lookahead})"
    return patrol_path(agent, patrol_map, moves=args.moves, start=args.start, seed=args.seed,
                       name=name, **env_kwargs)


GENERAL_FIX = ("train one with `etnapatrol train --preset general --out runs`, or give --weights RUN_FOLDER "
               "or --weights AGENT.pt")


def _general_path(args):
    """``--policy general``: fly a general agent (a run of the ``general`` preset) on ``--map``."""
    from ..runs.store import AGENT_FILE, CONFIG_FILE, Run

    weights = args.weights[0] if args.weights else None
    if weights is None:
        runs_dir = Path(args.dir)
        folders = sorted((p.parent for p in runs_dir.glob(f"*/{CONFIG_FILE}") if (p.parent / AGENT_FILE).is_file()),
                         key=lambda f: (f / AGENT_FILE).stat().st_mtime_ns) if runs_dir.is_dir() else []
        general = [f for f in folders if "pool" in Run(f).config.env]
        if not general:
            raise UserError(f"no trained general agent under {runs_dir}: {GENERAL_FIX}")
        weights = general[-1]
    if not weights.exists():
        raise UserError(f"--weights {weights} does not exist: {GENERAL_FIX}")
    if weights.is_dir():
        if not (weights / CONFIG_FILE).is_file():
            raise UserError(f"--weights {weights} is a folder but not a run folder (no {CONFIG_FILE}): {GENERAL_FIX}")
        if "pool" not in Run(weights).config.env:
            raise UserError(f"run {weights} is not a general run (it trained on one map, "
                            f"{Run(weights).config.describe()}); export it as `etnapatrol export {weights}` on "
                            f"its own map, or {GENERAL_FIX}")
        args.run = str(weights)
        args.map = args.map or "etna"
        return _run_path(args)
    return _general_file_path(args, weights)


def _is_kept_policy(path: Path) -> bool:
    """Whether ``path`` is a kept policy file (:func:`etnapatrol.study.context.save_kept_policy`)."""
    import torch

    from ..study.context import KEPT_POLICY_FORMAT

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - not a torch file: DQNAgent.load says what it is
        return False
    return isinstance(data, dict) and data.get("format") == KEPT_POLICY_FORMAT


def _general_file_path(args, weights: Path):
    """Fly a general agent's weights file: the general preset's environment, at the window its
    network reads (from the weights' observation shape)."""
    from ..field.export import patrol_path
    from ..learning.agent import DQNAgent
    from ..problem.env import PatrolEnv
    from ..problem.maps import load_map, map_frame
    from ..runs.config import preset_env

    patrol_map = load_map(args.map or "etna")
    map_frame(patrol_map)
    try:
        if _is_kept_policy(weights):  # a kept policy (scripts/general_goal.py's results/general/weights/)
            from ..study.context import load_kept_policy

            agent, kept_env = load_kept_policy(weights)
            shape, gamma = kept_env.observation_space.shape, agent.run_config.agent_config().gamma
            kept_env.close()
        else:
            agent = DQNAgent.load(weights, weights=args.which)
            shape, gamma = agent.observation_space.shape, agent.config.gamma
    except Exception as exc:  # noqa: BLE001 - a file that is not weights: one line, not a traceback
        raise UserError(f"--weights {weights} cannot be read as an agent's weights ({one_line(exc)[:200]}): "
                        f"{GENERAL_FIX}") from None
    if len(shape) != 3 or shape[0] != 5:
        raise UserError(f"--weights {weights}: the agent reads observations of shape {shape}, not a general "
                        f"agent's drone-centred window (5, rows, columns): {GENERAL_FIX}")
    env_kwargs = {k: v for k, v in preset_env("general").items() if k != "pool"}
    env_kwargs["window"] = ((shape[1] + 1) // 2, (shape[2] + 1) // 2)
    PatrolEnv(map=patrol_map, **env_kwargs).close()  # a map larger than the window fails here, in one line
    name = f"general agent {weights.name} ({args.which} weights)"
    if args.lookahead is not None:
        from ..learning.lookahead import LookaheadPolicy

        agent = LookaheadPolicy(agent, depth=args.lookahead, gamma=gamma)
        name = f"general agent {weights.name} ({args.which} weights, lookahead {args.lookahead})"
    return patrol_path(agent, patrol_map, moves=args.moves, start=args.start, seed=args.seed, name=name,
                       **env_kwargs)
