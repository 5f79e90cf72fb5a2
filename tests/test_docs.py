"""The README and docs/ hold what they promise (issue 19): a README of at most 250 lines whose
links and Python API example work, docs pages whose links resolve, and a times table that is the
records' own (scripts/times_table.py), with every time quoted beside it found in the records."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]


def times_module():
    spec = importlib.util.spec_from_file_location("times_table", ROOT / "scripts" / "times_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return {slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", text, re.M)}


def test_the_readme_is_read_in_ten_minutes():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines; move a subject into docs/"
    text = "\n".join(lines)
    for must in ("make reproduce", "make test", "<!-- walkthrough:", "## The Python API", "<!-- thesis-table:start",
                 "results/thesis_vs_ours.md", "docs/study.md", "docs/model.md", "docs/fleet.md"):
        assert must in text, must
    assert "SPEC" not in text and "../shared" not in text   # the model is the project's own page


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_resolves(page):
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        file = page if not path else (page.parent / path)
        if not file.exists():
            broken.append(target)
        elif anchor and file.suffix == ".md" and anchor not in anchors(file):
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)}: broken links {broken}"


def test_the_times_table_is_the_records():
    module = times_module()
    doc = (ROOT / "docs" / "study.md").read_text(encoding="utf-8")
    assert module.with_table(doc, module.times_table()) == doc, \
        "docs/study.md's times table is not what the records give: run python scripts/times_table.py --write"


def test_every_run_time_quoted_in_the_docs_is_a_recorded_one():
    """A time in seconds or minutes written as a wall time of runs (``NNN s``, ``N min``) in the
    README or docs must round one recorded time: a run's training time (done.json), a
    notebook's wall time or their total (manifest.json). Benchmarks and step times are not
    wall times of runs and are left out (docs/benchmarks.md)."""
    module = times_module()
    results = ROOT / "results"
    manifest = json.loads((results / "manifest.json").read_text(encoding="utf-8"))
    seconds = [t for times in module.run_times(results).values() for t in times]
    seconds += [nb["wall_time_s"] for nb in manifest["notebooks"].values()] + [manifest["total_wall_time_s"]]
    recorded = np.array(seconds)
    unmatched = []
    for page in (README, ROOT / "docs" / "study.md"):
        text = page.read_text(encoding="utf-8")
        text = text.split(module.START)[0] + text.split(module.END)[-1] if module.START in text else text
        # the thesis table's block is written by scripts/thesis_tables.py from the records (its mean
        # time a run is no single record's) and tests/test_thesis_tables.py holds it to them
        start, end = "<!-- thesis-table:start", "<!-- thesis-table:end -->"
        text = text.split(start)[0] + text.split(end)[-1] if start in text else text
        for m in re.finditer(r"\b(\d[\d,]*(?:\.\d+)?) (s|min|minutes)\b(?! a step)", text):
            value = float(m.group(1).replace(",", "")) * (60 if m.group(2) != "s" else 1)
            tolerance = 0.5 if m.group(2) == "s" else 30 if "." not in m.group(1) else 3
            if not (np.abs(recorded - value) <= tolerance).any():
                unmatched.append(f"{page.name}: {m.group(0)!r}")
    assert not unmatched, "times that no record holds: " + "; ".join(unmatched)


def test_the_readmes_python_api_runs(tmp_path):
    """The README's API block, verbatim, in a folder holding a tiny trained run."""
    from etnapatrol.cli import main

    text = README.read_text(encoding="utf-8")
    marker = "<!-- api: tests/test_docs.py runs the next block in a folder holding runs/ -->"
    assert marker in text
    block = re.search(r"```python\n(.*?)```", text[text.index(marker):], re.S).group(1)
    assert main(["train", "--map", "etna", "--obs", "position", "--budget", "smoke", "--episodes", "2",
                 "--max-steps", "15", "--set", "batch_size=8", "--set", "network_size=0.1", "--no-progress",
                 "--out", str(tmp_path / "runs")]) == 0
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    summary = done.stdout.strip().splitlines()[-1]
    assert "mean" in summary


def test_a_made_env_answers_its_legal_moves_through_unwrapped():
    """What the README says of ``gymnasium.make`` envs: ``env.unwrapped.action_masks()``."""
    import gymnasium

    import etnapatrol  # noqa: F401 - registers the env

    env = gymnasium.make("etnapatrol/Patrol-v0", map="etna", obs="position", start="takeoff")
    env.reset(seed=0)
    mask = env.unwrapped.action_masks()
    m = env.unwrapped.patrol_map if hasattr(env.unwrapped, "patrol_map") else None
    from etnapatrol.problem.dynamics import ACTION_DELTAS
    from etnapatrol.problem.maps import load_map

    m = m or load_map("etna")
    row, col = m.takeoff
    expected = [0 <= row + dr < m.shape[0] and 0 <= col + dc < m.shape[1] and bool(m.grid[row + dr, col + dc])
                for dr, dc in ACTION_DELTAS]
    assert mask.tolist() == expected and not all(expected)   # the take-off cell is on the area's edge
    assert "env.unwrapped.action_masks()" in README.read_text(encoding="utf-8")


def test_the_architecture_page_draws_the_floors_the_layout_test_holds():
    """docs/ARCHITECTURE.md's drawing lists the subpackages top floor first, as tests/test_layout.py's
    FLOORS (with the package's own __init__ at ROOT_FLOOR) orders them."""
    import test_layout

    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    drawing = re.search(r"## The layers.*?```\n(.*?)```", text, re.S).group(1)
    drawn = [line.split()[0].rstrip("/") for line in drawing.splitlines()
             if line.strip() and not line.strip().startswith("|") and line.startswith(" ") and not line.startswith("   ")]
    floors = [(i, sorted(f)) for i, f in enumerate(test_layout.FLOORS)] + [(test_layout.ROOT_FLOOR, ["etnapatrol"])]
    expected = []
    for _, names in sorted(floors, reverse=True):
        expected.append(names[0])   # a shared floor is drawn by its first name, the others beside it
    assert drawn == expected, f"the drawing shows {drawn}; the floors are {expected}"


def test_the_run_count_quoted_for_the_quick_study_is_the_plans(tmp_path):
    """"60 runs (and 2 SB3 runs)": the count `etnapatrol reproduce --dry-run` gives at quick (the
    plan of every notebook's runs, nothing trained)."""
    from etnapatrol.study.reproduce import format_plan, plan

    summary = format_plan(plan("quick", runs_dir=tmp_path / "runs", results_dir=ROOT / "results")).splitlines()[-1]
    planned = int(re.match(r"(\d+) runs, ", summary).group(1))
    text = (ROOT / "docs" / "study.md").read_text(encoding="utf-8")
    quoted = [int(n) for n in re.findall(r"(\d+) runs,? \(?and 2 SB3 runs", text)]
    assert quoted and set(quoted) == {planned}, f"docs/study.md quotes {quoted} runs; the quick plan has {planned}"



def _script(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name, page, args", [
    ("patrol_table", "study.md", (ROOT / "results" / "patrol",)),  # from the committed evaluations
    ("planners_table", "planners.md", ()),                          # the planners flown again
    ("lookahead_table", "planners.md", (ROOT / "results" / "lookahead",)),  # from the committed records
    ("rollout_table", "planners.md", (ROOT / "results" / "rollout",)),      # from the committed records
    ("scorer_table", "planners.md", (ROOT / "results" / "scorer",)),        # from the committed records
])
def test_a_generated_table_is_what_its_script_gives(name, page, args):
    module = _script(name)
    doc = (ROOT / "docs" / page).read_text(encoding="utf-8")
    assert module.START in doc, f"docs/{page} lost the markers of scripts/{name}.py"
    assert module.with_block(doc, module.render(*args)) == doc, (
        f"docs/{page}'s table is not what scripts/{name}.py gives: run `python scripts/{name}.py --write`")
