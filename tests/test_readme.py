"""The README's walkthrough ("Bring your own map: from an image to a mission") works as written.

The test reads the fenced block after the walkthrough marker in README.md and runs its commands,
verbatim and in order, with bash in a scratch folder (``maps/`` linked to the repository's), the
venv's ``etnapatrol`` first on PATH. README and test cannot drift apart: change the block and
this runs the new one.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from qgc_plan import read_plan

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- walkthrough: tests/test_readme.py runs every command of the next block, in order -->"


def walkthrough_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert MARKER in text, "the README lost its walkthrough marker"
    block = re.search(r"```bash\n(.*?)```", text[text.index(MARKER):], re.S)
    assert block, "no ```bash block after the walkthrough marker"
    commands, current = [], ""
    for line in block.group(1).splitlines():
        current += line.rstrip("\\").rstrip() + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            if current.strip() and not current.strip().startswith("#"):
                commands.append(current.strip())
            current = ""
    return commands


def test_the_walkthrough_is_etnapatrol_commands_that_end_in_a_plan():
    commands = walkthrough_commands()
    assert all(c.startswith("etnapatrol ") for c in commands)
    steps = [c.split()[1] for c in commands]
    assert steps[0] == "gridmap" and "train" in steps and steps[-3:] == ["export"] * 3
    assert any(c.endswith(".plan") for c in commands)


@pytest.mark.slow
def test_a_fresh_folder_follows_the_walkthrough_verbatim(tmp_path):
    (tmp_path / "maps").symlink_to(ROOT / "maps", target_is_directory=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", ETNAPATROL_PROGRESS="0", MPLBACKEND="Agg")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    if not (Path(sys.executable).parent / "etnapatrol").exists():
        pytest.skip("the etnapatrol command is not installed beside this Python (run `make setup`)")
    # the installed command must run this checkout's code (an editable install, or PYTHONPATH)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT / "src"), env.get("PYTHONPATH")) if p)
    for command in walkthrough_commands():
        done = subprocess.run(["bash", "-c", command], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
        assert "Traceback" not in done.stderr, done.stderr
    # the mission file a newcomer ends with, read back by QGroundControl's rules: take-off,
    # waypoints at 60 m, return to launch, an inclusion geofence
    for name in ("my_area-agent.plan", "my_area-tour.plan"):
        plan = read_plan(tmp_path / name)
        takeoff, *waypoints, rtl = plan["items"]
        assert (takeoff["command"], rtl["command"]) == (22, 20) and len(waypoints) > 100
        assert {(i["command"], i["frame"], i["params"][6]) for i in waypoints} == {(16, 3, 60)}
        assert [f["inclusion"] for f in plan["polygons"]] == [True]
    assert (tmp_path / "my_area" / "grid.csv").is_file() and (tmp_path / "my_area-tour.png").stat().st_size > 0
