"""results/thesis_vs_ours.md is generated from the run records: the committed file is what
scripts/thesis_tables.py writes from them, so no number, seed list or time in it can go stale."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("thesis_tables", ROOT / "scripts" / "thesis_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_committed_table_is_the_records():
    committed = (ROOT / "results" / "thesis_vs_ours.md").read_text()
    assert _script().render() == committed, (
        "results/thesis_vs_ours.md is not what the records give: run `python scripts/thesis_tables.py`")


def test_the_figures_use_the_reading_measured_closest():
    from etnapatrol.study.readings import CHOSEN_READING, closest_reading

    script = _script()
    rows, _ = script.reading_table(script.RESULTS)
    best = closest_reading(rows)
    assert {k: best[k] for k in CHOSEN_READING} == CHOSEN_READING, (
        f"the records now measure {best['setting']} / {best['protocol']} / {best['start']} closest: "
        "set etnapatrol.study.readings.CHOSEN_READING to it and regenerate the figures")


def test_the_readme_holds_the_table_of_the_records():
    script = _script()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    committed = (ROOT / "results" / "thesis_vs_ours.md").read_text()
    assert script.README_START in readme and script.README_END in readme, "the README lost its thesis-table markers"
    assert script.with_readme_block(readme, committed) == readme, (
        "the README's thesis-vs-ours table is not results/thesis_vs_ours.md's: run `python scripts/thesis_tables.py`")
