"""The thesis-budget runs side by side: the tuned DDQN under the thesis' text settings (Table 4.2 /
5.2, its reward law) and under its appendix code's settings (preset ``appendix-tuned``: memory
10,000, gamma 0.95, epsilon max(1 - e/1500, 0.1), on the ancestor's environment and reward scale),
with the thesis' Fig. 5.15 level (a filtered reward of about 700) as a dotted line.

    python scripts/thesis_budget_figure.py [--out results/thesis_budget/text_vs_appendix.png]

Reads ``results/thesis_budget/*/episodes.csv`` (a run still training is drawn as far as it got).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from etnapatrol import plotting
from etnapatrol.runs.store import read_episodes

RUNS = {"text settings (tuned, Table 4.1 reward)": "tuned_etna_seed0",
        "appendix settings (appendix-tuned, ancestor reward)": "appendix_tuned_etna_seed0"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", default="results/thesis_budget")
    parser.add_argument("--out", default="results/thesis_budget/text_vs_appendix.png")
    args = parser.parse_args()
    curves = {}
    for label, folder in RUNS.items():
        path = Path(args.dir) / folder / "episodes.csv"
        if path.exists():
            episodes = read_episodes(path)
            curves[f"{label}, {len(episodes['reward'])} episodes"] = episodes
    figure = plotting.learning_curves(curves, metrics=("reward", "kappa"), thesis={"reward": 700.0},
                                      title="Etna, tuned DDQN at the thesis budget (1500 x 300): text against appendix")
    print(f"written to {plotting.save_figure(figure, args.out)}")


if __name__ == "__main__":
    main()
