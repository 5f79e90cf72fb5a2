"""Manual mode (thesis 4.2.1: "a program was devised for offline testing of the reward policy"):
fly the drone by hand and watch each move's reward, the R heat map and the metrics.

* In a terminal: ``etnapatrol play --map etna`` (keys below, one per line, several allowed).
* In JupyterLab: ``etnapatrol.field.manual.PlayWidget(map="etna")`` shows eight arrow buttons,
  the R heat map and the metrics after each move.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..problem.dynamics import ACTION_NAMES
from ..problem.env import PatrolEnv

# keyboard layout around 's': q w e / a . d / z x c
KEYS = {"w": 0, "e": 1, "d": 2, "c": 3, "x": 4, "z": 5, "a": 6, "q": 7}
HELP = ("moves: q w e / a . d / z x c  (w = N, e = NE, d = E, c = SE, x = S, z = SW, a = W, q = NW)\n"
        "       or the names N NE E SE S SW W NW; r = new episode, h = help, ! = quit")


@dataclass
class MoveRecord:
    """What one manual move did."""

    step: int
    action: str
    reward: float
    illegal: bool
    cell: tuple[int, int]
    info: dict


class ManualSession:
    """An episode flown by hand; shared by the terminal and the widget front ends."""

    def __init__(self, env: PatrolEnv | None = None, seed: int = 0, **env_kwargs):
        self.env = env if env is not None else PatrolEnv(**{"obs": "position", **env_kwargs})
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.env.reset(seed=self.seed)
        self.seed += 1
        self.history: list[MoveRecord] = []
        self.total_reward = 0.0
        self.done = False

    def move(self, action: int | str) -> MoveRecord:
        if isinstance(action, str):
            key = action.strip()
            if key in KEYS:  # lower-case keys of the pad; upper-case names are directions ('E' = east)
                action = KEYS[key]
            elif key.upper() in ACTION_NAMES:
                action = ACTION_NAMES.index(key.upper())
            else:
                raise ValueError(f"unknown move {key!r}; {HELP}")
        if not 0 <= int(action) < 8:
            raise ValueError(f"unknown move {action!r}; {HELP}")
        _, reward, terminated, truncated, info = self.env.step(int(action))
        record = MoveRecord(step=self.env.elapsed_steps, action=ACTION_NAMES[int(action)], reward=reward,
                            illegal=bool(self.env.dynamics.illegal[0]), cell=self.env.agent_cell, info=info)
        self.total_reward += reward
        self.history.append(record)
        self.done = terminated or truncated
        return record

    def status(self) -> str:
        info = self.history[-1].info if self.history else self.env._info(0)
        return (f"step {self.env.elapsed_steps}/{self.env.params.max_steps}  return {self.total_reward:+.2f}  "
                f"kappa {info['kappa']:.3f}  T_mean {info['t_mean']:.1f}  T_eff {info['t_eff']:.1f}  "
                f"illegal {info['illegal_moves']}")

    def heat_map_text(self) -> str:
        """R = S * R_abs as digits 0-9 (tenths of 255); '@' the drone, '#' outside, '.' unvisited."""
        return self.env.ansi()


def _tokens(line: str) -> list[str]:
    """'wwd' -> ['w', 'w', 'd']; 'NE E quit' -> ['NE', 'E', 'quit']."""
    tokens = []
    for word in line.split():
        tokens.extend([word] if word.upper() in ACTION_NAMES or len(word) > 2 and word.isalpha() else list(word))
    return tokens


def play_terminal(session: ManualSession, read: Callable[[str], str] = input,
                  write: Callable[[str], None] = print) -> ManualSession:
    """The terminal loop: read moves, print reward, heat map and metrics after each."""
    write(HELP)
    write(session.heat_map_text())
    write(session.status())
    while True:
        try:
            line = read("move> ")
        except EOFError:
            break
        for key in _tokens(line):
            if key in ("!", "quit", "exit"):
                return session
            if key == "h":
                write(HELP)
                continue
            if key == "r":
                session.reset()
                write("new episode")
                continue
            try:
                record = session.move(key)
            except ValueError as exc:
                write(str(exc))
                continue
            what = "ILLEGAL, stayed" if record.illegal else f"to {record.cell}"
            write(f"{record.action:>2} {what}: reward {record.reward:+.3f}")
            if session.done:
                write("battery empty: episode over (r = new episode)")
                break
        write(session.heat_map_text())
        write(session.status())
    return session


class PlayWidget:
    """A JupyterLab widget: eight arrow buttons, the R heat map and the metrics after each move.

    ``PlayWidget(map="etna").show()`` (or just leave the object as the last expression of a cell).
    """

    ARROWS = {"NW": "↖", "N": "↑", "NE": "↗", "W": "←", "E": "→", "SW": "↙", "S": "↓", "SE": "↘"}

    def __init__(self, env: PatrolEnv | None = None, seed: int = 0, **env_kwargs):
        import ipywidgets as widgets

        self.session = ManualSession(env, seed=seed, **env_kwargs)
        self.output = widgets.Output()
        self.label = widgets.HTML()
        buttons = {}
        for name, arrow in self.ARROWS.items():
            b = widgets.Button(description=arrow, layout=widgets.Layout(width="48px"), tooltip=name)
            b.on_click(lambda _b, n=name: self._move(n))
            buttons[name] = b
        reset = widgets.Button(description="⟲", layout=widgets.Layout(width="48px"), tooltip="new episode")
        reset.on_click(lambda _b: self._reset())
        pad = widgets.GridBox(
            [buttons["NW"], buttons["N"], buttons["NE"], buttons["W"], reset, buttons["E"],
             buttons["SW"], buttons["S"], buttons["SE"]],
            layout=widgets.Layout(grid_template_columns="repeat(3, 52px)"))
        self.widget = widgets.HBox([widgets.VBox([pad, self.label]), self.output])
        self._draw()

    def _move(self, name: str) -> None:
        record = self.session.move(name)
        self._draw(f"{record.action}: reward {record.reward:+.3f}" + (" (illegal)" if record.illegal else ""))

    def _reset(self) -> None:
        self.session.reset()
        self._draw("new episode")

    def _draw(self, message: str = "") -> None:
        import matplotlib.pyplot as plt

        env = self.session.env
        self.label.value = f"<pre>{message}\n{self.session.status()}</pre>"
        with self.output:
            self.output.clear_output(wait=True)
            fig, ax = plt.subplots(figsize=(4, 4))
            R = np.where(env.patrol_map.grid, env.relative_interest(), np.nan)
            image = ax.imshow(R, cmap="coolwarm_r", vmin=0, vmax=env.params.interest_scale)
            r, c = env.agent_cell
            ax.plot(c, r, "k^", markersize=10)
            ax.set_title("R = S * R_abs")
            fig.colorbar(image, ax=ax, shrink=0.8)
            plt.show()

    def show(self):
        from IPython.display import display

        display(self.widget)

    def _ipython_display_(self):
        self.show()
