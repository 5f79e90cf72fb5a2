"""The general agent's goal (issue 21, item 6): one agent for every map, flown on a map made from
an image that no agent trained on, against a patrol agent trained on that map and the classical
policies on the agent's own law.

    python scripts/general_goal.py map                       # draw the image, grid it (results/general/unseen/)
    python scripts/general_goal.py train general --seed 0    # the general agent (quick), into runs/
    python scripts/general_goal.py train per-map --seed 0    # a patrol agent on the unseen map (quick)
    python scripts/general_goal.py evaluate --seed 0         # results/general/*.json
    python scripts/general_goal.py lookahead --seed 0 --depth 3   # both agents + a lookahead over their Q

The two ``train`` commands are separate processes, so that they train side by side on two cores
(one thread each); each resumes from its checkpoint like any ``etnapatrol train``. ``evaluate``
records each run (its small files, under ``results/general/records/runs/<hash>/``, and its best
weights as a kept policy, ``results/general/weights/<which>-<budget>-seed<S>-best.pt``), tests each
run's best weights on the unseen map (20 episodes of 300 moves from held-out starts, legal moves
only, interest relevance), the classical policies on the patrol law beside them, and writes what
``scripts/patrol_goal.py`` turns into the README's unseen-map rows.

The unseen map is drawn here, not by scripts/draw_maps.py: a horseshoe-shaped valley (an
outline no shipped or generated map has) whose interest falls off from two sites in four colour
classes, gridded by ``etnapatrol gridmap`` at 400 m cells (17 x 20, inside the general agent's
20 x 20 window). The drawing is deterministic; the committed ``source.png`` and map folder are
the reference.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
from pathlib import Path

import numpy as np

from etnapatrol.runs.config import preset_law_args

ROOT = Path(__file__).resolve().parents[1]
FOLDER = Path("results") / "general"  # relative to the repository root (main() works from there), so
UNSEEN = FOLDER / "unseen"              # that the runs' configs name the map the same on every clone
METRES_PER_PIXEL = 10.0
SHAPE_PX = (680, 800)  # rows, columns: 6.8 km x 8 km
#: (level, OpenCV HSV of the class' colour, lower, upper): yellow, orange, magenta, red
CLASSES = ((64, (28, 200, 235), (24, 120, 150), (34, 255, 255)),
           (128, (14, 220, 235), (10, 120, 150), (19, 255, 255)),
           (191, (150, 200, 220), (140, 120, 120), (160, 255, 255)),
           (255, (1, 230, 220), (0, 150, 120), (5, 255, 255)))
SITES_PX = ((150, 400), (500, 140))  # (row, column) of the two sites the interest falls off from
ANCHOR = (46.2, 7.4)
PATROL_LAW = preset_law_args("patrol")  # the patrol preset's reward law as --set arguments
EPISODES = 20  # test episodes (of the env's 300 moves)


def gridmap_args(image: Path = UNSEEN / "source.png", out: Path = UNSEEN) -> list[str]:
    """The ``etnapatrol gridmap`` command line that makes the unseen map from ``image`` into ``out``."""
    args = [str(image), "--metres-per-pixel", str(METRES_PER_PIXEL), "--cell-size", "400",
            "--anchor", f"{ANCHOR[0]},{ANCHOR[1]}", "--name", "unseen", "--force", "-o", str(out)]
    for level, _, lower, upper in CLASSES:
        lo, hi = ",".join(map(str, lower)), ",".join(map(str, upper))
        args += ["--hsv-lower", lo, "--hsv-upper", hi, "--interest-class", lo, hi, str(level)]
    return args


def draw(path: Path) -> None:
    """The image: a horseshoe valley on green terrain, coloured by interest class, with a road."""
    import cv2

    rng = np.random.default_rng(2026)
    rows, cols = SHAPE_PX
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float)
    # terrain: smooth noise in greens and blue-greys (hues 45..100, outside every class' range)
    noise = cv2.GaussianBlur(rng.standard_normal((rows, cols)), (0, 0), 25)
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    hsv = np.zeros((rows, cols, 3), dtype=np.uint8)
    hsv[..., 0] = (45 + 55 * noise).astype(np.uint8)
    hsv[..., 1] = (60 + 90 * noise).astype(np.uint8)
    hsv[..., 2] = (120 + 100 * (1 - noise)).astype(np.uint8)
    # the valley: an arch between radii 110 and 370 px about (500, 400), its rim wobbling,
    # the arch's feet cut at row 600, and a round lobe at the right foot
    angle = np.arctan2(yy - 500, xx - 400)
    wobble = np.interp(angle, np.linspace(-np.pi, np.pi, 17), rng.uniform(-30, 30, 17))
    radius = np.hypot(yy - 500, xx - 400)
    area = (radius > 110 + wobble) & (radius < 370 + 0.8 * wobble) & (yy < 600)
    area |= np.hypot(yy - 560, xx - 650) < 110
    # interest: falls off with the distance to the nearer site, in four classes
    distance = np.min([np.hypot(yy - r, xx - c) for r, c in SITES_PX], axis=0) * METRES_PER_PIXEL
    score = np.exp(-distance / 1800.0)
    level = np.minimum((4 * score).astype(int), 3)
    for k, (_, colour, _, _) in enumerate(CLASSES):
        hsv[area & (level == k)] = colour
    image = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    cv2.polylines(image, [np.array([[0, 640], [300, 630], [560, 670], [799, 650]], np.int32)], False, (90, 90, 90), 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image)


def make_unseen_map() -> int:
    """Draw the image into a scratch folder and grid it: the map folder keeps it as source.png."""
    import tempfile

    from etnapatrol.cli import main as etnapatrol

    with tempfile.TemporaryDirectory() as tmp:
        image = Path(tmp) / "unseen.png"
        draw(image)
        return etnapatrol(["gridmap", *gridmap_args(image)])


def train_args(which: str, seed: int, budget: str = "quick") -> list[str]:
    """``etnapatrol train`` for the general agent or the per-map patrol agent on the unseen map."""
    common = ["--budget", budget, "--seed", str(seed), "--out", "runs", "--no-progress"]
    if which == "general":
        return ["train", "--preset", "general", *common]
    return ["train", "--preset", "patrol", "--map", str(UNSEEN), *common]


def _run_folder(which: str, seed: int, budget: str = "quick") -> Path:
    from etnapatrol.runs.config import RunConfig

    if which == "general":
        config = RunConfig.create(map="etna", preset="general", budget=budget, seed=seed)
    else:
        config = RunConfig.create(map=str(UNSEEN), preset="patrol", budget=budget, seed=seed)
    return Path("runs") / config.run_hash()


def keep_weights(run, which: str, out: Path = FOLDER) -> Path:
    """The run's best weights as a kept policy (a few MB), ``out/weights/<which>-<budget>-seed<S>-best.pt``:
    ``etnapatrol evaluate``, ``--lookahead`` and ``export --weights`` fly it on a clone without runs/."""
    from etnapatrol.study.context import save_kept_policy

    target = out / "weights" / f"{which}-{run.config.budget.name}-seed{run.config.seed}-best.pt"
    target.parent.mkdir(parents=True, exist_ok=True)
    return save_kept_policy(run, target, which)


def evaluate(seed: int, budget: str = "quick", out: Path = FOLDER, episodes: int = EPISODES) -> int:
    """Test both runs of ``seed`` and the classical policies on the unseen map, into ``out``."""
    from etnapatrol.cli import main as etnapatrol

    from etnapatrol.runs.store import Run
    from etnapatrol.study.run_records import write_record

    out.mkdir(parents=True, exist_ok=True)
    for which in ("general", "per-map"):  # the runs' small files (config, episodes, evaluations, done)
        run = Run(_run_folder(which, seed, budget))
        write_record(run, out)
        keep_weights(run, which, out)
    commands = {
        f"general_seed{seed}.json": ["evaluate", str(_run_folder("general", seed, budget)), "--map", str(UNSEEN)],
        f"per_map_seed{seed}.json": ["evaluate", str(_run_folder("per-map", seed, budget))],
    }
    for name, command in commands.items():
        code = etnapatrol([*command, "--masked", "--episodes", str(episodes), "--json", str(out / name)])
        if code:
            return code
    baselines = out / "baselines_unseen.json"
    with contextlib.redirect_stdout(io.StringIO()):
        code = etnapatrol(["baselines", "--map", str(UNSEEN), *PATROL_LAW, "--episodes", str(episodes),
                           "--json", str(baselines)])
    print(f"written to {out}: {', '.join([*commands, baselines.name])}")
    return code


def lookahead(seed: int, depth: int, budget: str = "quick", out: Path = FOLDER, episodes: int = EPISODES,
              which: tuple[str, ...] = ("general", "per-map")) -> int:
    """Both agents on the unseen map with a depth-``depth`` lookahead over their Q on the real
    dynamics (issue 21, item 2): the same test as :func:`evaluate`'s, into
    ``general_lookahead<depth>_seed<seed>.json`` and ``per_map_lookahead<depth>_seed<seed>.json``,
    so that the general agent is held to a per-map agent that searches as deep."""
    from etnapatrol.cli import main as etnapatrol

    out.mkdir(parents=True, exist_ok=True)
    for name in which:
        target = out / f"{name.replace('-', '_')}_lookahead{depth}_seed{seed}.json"
        on_map = ["--map", str(UNSEEN)] if name == "general" else []
        code = etnapatrol(["evaluate", str(_run_folder(name, seed, budget)), *on_map, "--masked",
                           "--lookahead", str(depth), "--episodes", str(episodes), "--json", str(target)])
        if code:
            return code
        print(f"written to {target}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("map", help="draw the unseen map's image and grid it")
    p = sub.add_parser("train", help="train one of the two agents (quick), resuming its checkpoint")
    p.add_argument("which", choices=("general", "per-map"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", default="quick")
    p = sub.add_parser("evaluate", help="test both agents and the classical policies on the unseen map")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", default="quick")
    p.add_argument("--episodes", type=int, default=EPISODES)
    p.add_argument("--out", type=Path, default=FOLDER, help="where the records go (default: results/general)")
    p = sub.add_parser("lookahead", help="test both agents on the unseen map with a lookahead over their Q")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--depth", type=int, default=2, choices=(1, 2, 3, 4))
    p.add_argument("--which", nargs="+", choices=("general", "per-map"), default=["general", "per-map"])
    p.add_argument("--budget", default="quick")
    p.add_argument("--episodes", type=int, default=EPISODES)
    p.add_argument("--out", type=Path, default=FOLDER, help="where the records go (default: results/general)")
    args = parser.parse_args(argv)
    os.chdir(ROOT)
    if args.command == "map":
        return make_unseen_map()
    if args.command == "train":
        from etnapatrol.cli import main as etnapatrol

        return etnapatrol(train_args(args.which, args.seed, args.budget))
    if args.command == "lookahead":
        return lookahead(args.seed, args.depth, args.budget, args.out.resolve(), args.episodes, tuple(args.which))
    return evaluate(args.seed, args.budget, args.out.resolve(), args.episodes)


if __name__ == "__main__":
    sys.exit(main())
