"""The README's "what is reproduced" table: generated from the report CSVs, never a number that
was not measured, and the committed README holds what the committed CSVs give."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from korol.reporting import report, reproduced
from stages.cli import app
from tests.conftest import REPO


def _row(table: str, label: str) -> list[str]:
    line = next(line for line in table.splitlines() if line.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_rows_show_measured_values_gaps_and_seed_counts(tmp_path: Path) -> None:
    """The reference cases' column (the gap is theirs) and the paper ranges' beside it; env's
    rates stand in, marked, where the reference draws from env's ranges and has no rate."""
    (tmp_path / "paper-10.csv").write_text(
        "task,method,mode,distribution,seed,cases,success_rate\n"
        "door,korol-reference,open loop,paper,0,200,0.5\n"
        "door,korol-reference,open loop,paper,1,200,0.7\n"
        "door,korol-reference,open loop,env,0,200,0.9\n"   # stands in for door's reference cases
        "tool,korol-reference,open loop,paper,0,200,0.9\n"
        "tool,korol-reference,open loop,paper,1,200,0.9\n"
        "relocation,korol-reference,open loop,reference,0,200,0.8\n"
        "relocation,korol-reference,open loop,env,0,200,0.1\n"  # other ranges: never stands in
        "reorientation,korol-reference,open loop,reference,0,200,0.4\n"
        "reorientation,korol-reference,open loop,env,0,200,0.2\n")  # a reference rate: env not used
    table = reproduced.markdown(tmp_path)
    assert "| korol, reference cases | gap (points) | korol, paper ranges |" in table
    _, tasks, paper, reference, gap, ranges, _ = _row(table, "Table 1, 10 demos: KOROL")
    assert paper == "98.6 / 94.3 / 99.8 / 55.6"
    assert reference == "90.0* / - / 80.0 / 40.0 (1 seed)" and gap == "-8.6 / - / -19.8 / -15.6"
    assert ranges == "60.0 / 90.0 / - / - (2 seeds)"
    _, _, _, reference, _, ranges, how = _row(table, "Table 1, 10 demos: KODex")
    assert reference == ranges == "-" and "not in paper-10.csv yet" in how
    _, _, _, reference, _, _, how = _row(table, "20 training demos, default profile: KOROL (paper: 200 demos)")
    assert reference == "-" and "results.csv not made yet" in how
    with (tmp_path / "paper-10.csv").open("a") as f:  # a third seed that has reached door only
        f.write("door,korol-reference,open loop,paper,2,200,0.6\n")
    _, _, _, _, _, ranges, _ = _row(reproduced.markdown(tmp_path), "Table 1, 10 demos: KOROL")
    assert ranges == "60.0 / 90.0 / - / - (seeds: 3 / 2 / - / -)"


def test_a_sweep_row_has_one_column_per_swept_value(tmp_path: Path) -> None:
    (tmp_path / "m-ablation.csv").write_text(
        "task,method,mode,distribution,seed,cases,success_rate\n"
        "door,korol-reference (refit_every=1),open loop,paper,0,200,0.25\n"
        "door,korol-reference (refit_every=0),open loop,paper,0,200,0.5\n"
        "door,mean-plan,reference,paper,0,200,0.3\n")
    label = "Ablation of the refit period M (door, 100 epochs; M = 1 / 10 / 20 / 50 / 100 / infinity)"
    _, tasks, paper, reference, gap, ranges, _ = _row(reproduced.markdown(tmp_path), label)
    assert tasks == "door" and paper == "80.4 / 87.2 / 96.2 / 99.9 / 99.9 / 0.0"
    assert ranges == "25.0 / - / - / - / - / 50.0 (1 seed)" and reference == gap == "-"
    with (tmp_path / "m-ablation.csv").open("a") as f:
        f.write("door,korol-reference (refit_every=1),open loop,env,0,200,0.75\n")
    _, _, _, reference, gap, _, _ = _row(reproduced.markdown(tmp_path), label)
    assert reference == "75.0* / - / - / - / - / - (1 seed)" and gap == "-5.4 / - / - / - / - / -"


def test_readme_holds_the_table_of_the_committed_reports() -> None:
    text = (REPO / "README.md").read_text()
    start = text.index(reproduced.BEGIN) + len(reproduced.BEGIN)
    assert text[start:text.index(reproduced.END)].strip() == reproduced.markdown(REPO / "reports").strip(), \
        "README.md is stale: run korol-stage report --readme README.md --readme docs/results.md"
    results = (REPO / "docs/results.md").read_text()
    assert report.has_block(results) and (REPO / "reports/results.md").read_text().strip() in results


def test_readme_without_blocks_is_a_one_line_error(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("# nothing generated here\n")
    result = CliRunner().invoke(app, ["report", "--metrics", str(REPO / "metrics"), "--out", str(tmp_path / "r"),
                                      "--chart", str(tmp_path / "c.png"), "--curves", str(tmp_path / "none"),
                                      "--params", str(REPO / "params.yaml"), "--set", "base.multi_task=[]",
                                      "--readme", str(page)])
    assert result.exit_code == 2 and "holds neither" in result.output
    assert page.read_text() == "# nothing generated here\n"
