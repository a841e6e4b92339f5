"""scripts/readme_results.py: the README's results table is the one the committed result tables give."""

from __future__ import annotations

import runpy
from pathlib import Path

ROOT = Path(__file__).parents[1]
SCRIPT = runpy.run_path(str(ROOT / "scripts" / "readme_results.py"), run_name="readme_results")


def test_the_readme_results_table_is_regenerated_from_the_committed_tables():
    assert SCRIPT["main"](["--check"]) == 0, (
        "README.md's results table differs from results/*/table.csv: run python scripts/readme_results.py"
    )


def test_missing_rows_are_dashes_and_a_row_without_figures_is_left_out(tmp_path):
    (tmp_path / "husky-table").mkdir()
    (tmp_path / "husky-table" / "table.csv").write_text(
        'table,method,paper label accuracy,label accuracy,decoded boundary F1,"per seed (label accuracy, %)"\n'
        "Table I,PICO (frozen library),96%,99.6 +- 0.1%,0.95 +- 0.03,99.7 / 99.5\n"
        "Table I,CTC (MLP),25%,47.2 +- 25.3%,-,4.1 / 69.1\n"
    )
    text = SCRIPT["summary"](tmp_path)
    assert "| PICO, frozen library | 96% | 99.6% |" in text
    assert "| CTC MLP / RNN | 25% / - | 47.2% / - (some seeds 4.1%) |" in text
    assert "| Husky PICO / dial PICO bidirectional / causal | - | 0.95 / - / - |" in text
    assert (
        "Dial, label accuracy" not in text and "Closed-loop" not in text
    )  # no dial or closed-loop table: rows and headings gone
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{SCRIPT['BEGIN']}\nold\n{SCRIPT['END']}\nrest\n")
    assert SCRIPT["main"](["--results", str(tmp_path), "--readme", str(readme), "--check"]) == 1
    assert SCRIPT["main"](["--results", str(tmp_path), "--readme", str(readme)]) == 0
    assert readme.read_text() == f"intro\n{SCRIPT['BEGIN']}\n{text}\n{SCRIPT['END']}\nrest\n"
    assert SCRIPT["main"](["--results", str(tmp_path), "--readme", str(readme), "--check"]) == 0
