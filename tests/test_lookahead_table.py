"""scripts/lookahead_table.py (issue 21, item 2): an agent trained on the idleness law is measured
under that law, its records named by its run, beside the patrol agent's (which it never replaces)."""

import importlib.util
import json
from pathlib import Path

from etnapatrol.cli import main

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("lookahead_table", ROOT / "scripts" / "lookahead_table.py")
lookahead_table = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(lookahead_table)


def _train(runs: Path, *extra: str) -> Path:
    before = set(runs.iterdir()) if runs.is_dir() else set()
    assert main(["train", "--preset", "patrol", "--budget", "smoke", "--no-progress", "--out", str(runs), *extra]) == 0
    (folder,) = set(runs.iterdir()) - before
    return folder


def test_an_idleness_trained_agent_is_measured_under_its_law_beside_the_patrol_agent(tmp_path):
    runs, records = tmp_path / "runs", tmp_path / "records"
    patrol = _train(runs)
    idle = _train(runs, "--set", "env.reward=idleness")
    for folder in (patrol, idle):
        lookahead_table.measure(str(folder), depths=(2,), n_episodes=2, out=records, kinds=("agent",))
    names = sorted(p.name for p in records.glob("*.json"))
    slug = idle.name[:6]
    assert names == sorted(["etna_agent_agent.json", "etna_agent_agent_lookahead2.json",
                            f"etna_idleness_agent_{slug}.json", f"etna_idleness_agent_{slug}_lookahead2.json"])
    idle_record = json.loads((records / f"etna_idleness_agent_{slug}.json").read_text())
    assert idle_record["law"] == "idleness" and idle_record["env"]["reward"] == "idleness"
    assert idle_record["run"] == idle.name
    table = lookahead_table.render(records)
    rows = [line for line in table.splitlines() if line.startswith("| idleness")]
    # the idleness-trained agent's rows say what its training env changed beyond the law, and its gamma
    assert f"| the agent of run {idle.name} (gamma 0.98): greedy act |" in rows[0]
    assert f"| the agent of run {idle.name} (gamma 0.98) + lookahead 2 |" in rows[1]
    assert f"run {patrol.name} (gamma 0.98); run {idle.name} (gamma 0.98), best weights" in table
    assert "| the agent's (relevance, r_max a first visit) | the agent's greedy act |" in table
