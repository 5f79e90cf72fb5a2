"""Manual mode: scripted key presses through the terminal loop, and the widget's construction."""

import numpy as np
import pytest

from etnapatrol import PatrolMap
from etnapatrol.field.manual import ManualSession, PlayWidget, play_terminal


@pytest.fixture
def session():
    grid = np.ones((3, 4), bool)
    return ManualSession(map=PatrolMap.from_arrays(grid, takeoff=(1, 1)), start="takeoff", max_steps=5)


def test_terminal_loop_moves_and_reports(session):
    lines = iter(["d", "d d", "w foo", "r", "E", "!"])
    out = []
    play_terminal(session, read=lambda _prompt: next(lines), write=out.append)
    text = "\n".join(out)
    assert " E to (1, 2): reward +1.000" in text
    assert " E ILLEGAL, stayed: reward -5.000" in text  # the third E leaves the 4-column grid
    assert " N to (0, 3)" in text and "unknown move 'foo'" in text
    assert "new episode" in text
    assert session.env.elapsed_steps == 1 and session.history[-1].action == "E"


def test_illegal_move_is_reported(session):
    session.move("x")  # S to row 2
    record = session.move("x")  # off the grid
    assert record.illegal and record.reward == -5.0 and record.cell == (2, 1)
    assert "illegal 1" in session.status()


def test_battery_ends_the_episode(session):
    for _ in range(5):
        session.move("d" if session.env.agent_cell[1] < 3 else "a")
    assert session.done


def test_widget_builds_and_moves(session):
    widget = PlayWidget(session.env)
    widget._move("E")
    assert "reward" in widget.label.value
