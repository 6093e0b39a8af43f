"""Results across seeds (korol.reporting.seeds): the aggregation's arithmetic, the paper's
column, and reading a profile's metrics out of real DVC experiments."""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from korol.errors import KorolError
from korol.reporting.repo import current_outputs, experiment_metrics
from korol.reporting.seeds import CSV_COLUMNS, SeedRow, aggregate, fill_in, markdown, read_csv, write_csv

WRITER = """import json, sys, yaml
from pathlib import Path
seed = yaml.safe_load(open("params.yaml"))["base"]["seed"]
method = sys.argv[1] if len(sys.argv) > 1 else "korol"
out = Path(f"metrics/door/{method}.json"); out.parent.mkdir(parents=True, exist_ok=True)
rate = {"cases": 200, "successes": 20 * (seed + 1), "success_rate": 0.1 * (seed + 1), "replan_every": 0}
out.write_text(json.dumps({"task": "door", "method": method, "reference_method": False,
                           "distributions": ["paper"], "paper": rate}))
"""


def _report(root: Path, *args: str, profile: str = "paper-10"):
    """``korol-stage report --profile profiles/<profile>.yaml`` run in ``root`` (its CLI result)."""
    from typer.testing import CliRunner

    from stages.cli import app

    cwd = os.getcwd()
    try:
        os.chdir(root)
        return CliRunner().invoke(app, ["report", "--profile", f"profiles/{profile}.yaml", "--params", "params.yaml",
                                        "--out", "reports", *args])
    finally:
        os.chdir(cwd)


def _metrics(folder: Path, task: str, method: str, rates: dict[str, float]) -> None:
    path = folder / task / f"{method}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"task": task, "method": method, "reference_method": False, "distributions": list(rates),
                                **{d: {"cases": 200, "success_rate": r, "replan_every": 0} for d, r in rates.items()}}))


def _seed_folder(tmp: Path, seed: int, name: str | None = None) -> Path:
    """A metrics folder of door korol-reference at success 0.1 (seed + 1) / 0.5 + 0.1 seed."""
    folder = tmp / f"seed{name or seed}"
    _metrics(folder, "door", "korol-reference", {"paper": 0.1 * (seed + 1), "env": 0.5 + 0.1 * seed})
    return folder


def _dvc_repo(root: Path, seed: int, method: str = "korol"):
    """A git + DVC repository at ``root`` with one evaluate stage (``WRITER``, door's ``method``)
    that depends on ``base.seed``; returns a function that runs a command there."""
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "DVC_NO_ANALYTICS": "1"}

    def run(*cmd: str) -> None:
        cmd = (sys.executable, "-m", *cmd) if cmd[0] == "dvc" else cmd
        subprocess.run(cmd, cwd=root, env=env, check=True, capture_output=True)

    run("git", "init", "-q")
    run("dvc", "init", "-q")
    (root / "params.yaml").write_text(f"base:\n  seed: {seed}\n")
    (root / "write.py").write_text(WRITER)
    (root / "dvc.yaml").write_text(f"stages:\n  evaluate:\n    cmd: python write.py {method}\n    deps: [write.py]\n"
                                   f"    params: [base.seed]\n    metrics:\n      - metrics/door/{method}.json:\n"
                                   "          cache: false\n")
    return run


def test_mean_and_spread_over_seeds(tmp_path: Path) -> None:
    rates = {0: (0.9, 0.5), 1: (0.8, 0.7), 2: (1.0, 0.6)}
    runs = {}
    for seed, (paper, env) in rates.items():
        _metrics(tmp_path / str(seed), "door", "korol-reference", {"paper": paper, "env": env})
        runs[seed] = tmp_path / str(seed)
    rows = aggregate(runs, ["door"], ["korol-reference"])
    by = {r.distribution: r for r in rows}
    assert by["paper"].mean == pytest.approx(0.9) and by["paper"].std == pytest.approx(statistics.stdev([0.9, 0.8, 1.0]))
    assert by["env"].rates == {0: 0.5, 1: 0.7, 2: 0.6}
    text = markdown(rows, demos=10)
    assert "90.0 ± 10.0 [80.0-100.0] (paper 98.6)" in text and "60.0 ± 10.0 [50.0-70.0]" in text
    with pytest.raises(KorolError, match="seed 3: missing metrics"):
        aggregate({**runs, 3: tmp_path / "none"}, ["door"], ["korol-reference"])


def test_kinova_rows_stand_beside_the_real_robot_table_of_their_demo_count(tmp_path: Path) -> None:
    """The paper's Kinova successes are of 20 cases (pickup, KOROL: 17 at 20 demos, 19 at 50);
    door at 20 demos has no paper column, and Table 1 has no Kinova value."""
    for task in ("pickup", "door"):
        _metrics(tmp_path, task, "korol", {"paper": 0.5, "env": 0.5})
    rows = aggregate({0: tmp_path}, ["pickup", "door"], ["korol"])
    cells = {demos: markdown(rows, demos=demos).splitlines()[4].split(" | ")[2:] for demos in (10, 20, 50)}
    assert cells[20] == ["50.0 ± 0.0 [50.0-50.0] (paper 85)", "50.0 ± 0.0 [50.0-50.0] |"]
    assert cells[50][0].endswith("(paper 95)") and cells[10][0] == "50.0 ± 0.0 [50.0-50.0]"
    assert cells[10][1] == "50.0 ± 0.0 [50.0-50.0] (paper 98.6) |"


def test_a_variant_an_experiment_did_not_run_leaves_its_seed_out(tmp_path: Path) -> None:
    """A profile that gained a variant after seed 0 ran: seed 0's own params.yaml says it did
    not run it, so that row has seed 1 alone; a variant it ran but has no file of is an error."""
    import yaml

    for seed, methods in ((0, ["korol-reference"]), (1, ["korol-reference", "ndp-gt"])):
        _metrics(tmp_path / str(seed) / "metrics", "door", "korol-reference", {"paper": 0.5 + 0.1 * seed})
        if "ndp-gt" in methods:
            _metrics(tmp_path / str(seed) / "metrics", "door", "ndp-gt", {"paper": 0.3})
        (tmp_path / str(seed) / "params.yaml").write_text(yaml.safe_dump({"base": {"methods": methods}}))
    runs = {s: tmp_path / str(s) / "metrics" for s in (0, 1)}
    rows = {r.method: r for r in aggregate(runs, ["door"], ["korol-reference", "ndp-gt"])}
    assert rows["korol-reference"].rates == {0: 0.5, 1: pytest.approx(0.6)} and rows["ndp-gt"].rates == {1: 0.3}
    # seeds that ran door only (a first try with --set base.tasks=[door]): no tool row, no error
    for seed, methods in ((0, ["korol-reference"]), (1, ["korol-reference", "ndp-gt"])):
        (tmp_path / str(seed) / "params.yaml").write_text(yaml.safe_dump({"base": {"methods": methods,
                                                                                   "tasks": ["door"]}}))
    rows = aggregate(runs, ["door", "tool"], ["korol-reference", "ndp-gt"])
    assert {(r.task, r.method): r.rates for r in rows}[("door", "ndp-gt")] == {1: 0.3}
    (tmp_path / "0" / "params.yaml").write_text(yaml.safe_dump({"base": {"methods": ["korol-reference"]}}))
    with pytest.raises(KorolError, match="seed 0: missing metrics files .*tool"):  # seed 0 ran every task
        aggregate(runs, ["door", "tool"], ["korol-reference", "ndp-gt"])
    (tmp_path / "1" / "params.yaml").write_text(yaml.safe_dump({"base": {"methods": ["korol-reference", "ndp-gt"]}}))
    (tmp_path / "1" / "metrics" / "door" / "ndp-gt.json").unlink()
    with pytest.raises(KorolError, match="seed 1: missing metrics files .*ndp-gt.json"):
        aggregate(runs, ["door"], ["korol-reference", "ndp-gt"])


def test_swept_rows_carry_the_papers_value_of_their_point(tmp_path: Path) -> None:
    _metrics(tmp_path / "0", "door", "korol-reference", {"paper": 0.25})
    rows = aggregate({0: tmp_path / "0"}, ["door"], ["korol-reference"])
    rows[0].method = "korol-reference (refit_every=1)"
    text = markdown(rows, demos=10, paper_rows={"korol-reference (refit_every=1)": {"door": 80.4}})
    assert "| korol-reference (refit_every=1) | open loop | 25.0 ± 0.0 [25.0-25.0] (paper 80.4) |" in text


def test_metrics_come_out_of_real_dvc_experiments(tmp_path: Path) -> None:
    run = _dvc_repo(tmp_path, seed=0)
    run("git", "add", "-A")
    run("git", "commit", "-qm", "init")
    for seed in (0, 1):
        run("dvc", "exp", "run", "-n", f"p-seed{seed}", "-S", f"base.seed={seed}")
    runs = experiment_metrics(tmp_path, {0: "p-seed0", 1: "p-seed1"}, tmp_path / "out")
    rows = aggregate(runs, ["door"], ["korol"])
    assert rows[0].rates == {0: pytest.approx(0.1), 1: pytest.approx(0.2)}
    with pytest.raises(KorolError, match="no DVC experiment named p-seed7"):
        experiment_metrics(tmp_path, {7: "p-seed7"}, tmp_path / "out2")
    assert list(experiment_metrics(tmp_path, {0: "p-seed0", 7: "p-seed7"}, tmp_path / "out3", missing_ok=True)) == [0]


def test_a_report_csv_reads_back_as_it_was_written(tmp_path: Path) -> None:
    rows = aggregate({s: _seed_folder(tmp_path, s) for s in (0, 1)}, ["door"], ["korol-reference"])
    write_csv(rows, tmp_path / "r.csv")
    back = read_csv(tmp_path / "r.csv")
    assert [(r.task, r.method, r.mode, r.distribution, r.rates, r.cases) for r in back] == \
        [(r.task, r.method, r.mode, r.distribution, r.rates, r.cases) for r in rows]
    (tmp_path / "bad.csv").write_text("task,method\ndoor,korol\n")
    with pytest.raises(KorolError, match="not a seeds report"):
        read_csv(tmp_path / "bad.csv")
    (tmp_path / "bad.csv").write_text(",".join(CSV_COLUMNS) + "\ndoor,korol,open loop,paper,one,200,0.5\n")
    with pytest.raises(KorolError, match="line 2: expected an integer seed"):
        read_csv(tmp_path / "bad.csv")


def test_fill_in_adds_the_recorded_seeds_it_is_told_to_keep_and_never_overrides(tmp_path: Path) -> None:
    """Seed 0 ran earlier (its experiment gone: only the committed CSV has it), seed 1 ran now:
    the row holds both; a rate measured now is never replaced by a recorded one, and a recorded
    row that ``keep`` refuses (a task the profile no longer runs) stays out."""
    now = aggregate({1: _seed_folder(tmp_path, 1)}, ["door"], ["korol-reference"])
    recorded = aggregate({0: _seed_folder(tmp_path, 0), 1: _seed_folder(tmp_path, 5, name="1b")}, ["door"],
                         ["korol-reference"])
    recorded += [SeedRow("tool", "korol-reference", "open loop", "paper", {0: 0.9}, 200)]
    rows = fill_in(now, recorded, lambda row, seed: row.task == "door")
    assert [(r.task, r.distribution, r.rates) for r in rows] == [
        ("door", "paper", {0: pytest.approx(0.1), 1: pytest.approx(0.2)}),
        ("door", "env", {0: pytest.approx(0.5), 1: pytest.approx(0.6)})]


def test_a_regenerated_profile_report_keeps_the_committed_seeds_whose_experiments_are_gone(
        repo: Path, tmp_path: Path) -> None:
    """A new clone has no DVC experiments (local git refs): the profile's report regenerated there
    keeps every seed of the committed CSV, table and CSV unchanged, and says so."""
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    shutil.copytree(repo / "profiles", tmp_path / "profiles")
    shutil.copy(repo / "params.yaml", tmp_path / "params.yaml")
    (tmp_path / "reports").mkdir()
    shutil.copy(repo / "reports" / "paper-10.csv", tmp_path / "reports" / "paper-10.csv")
    before = read_csv(tmp_path / "reports" / "paper-10.csv")
    result = _report(tmp_path)
    assert result.exit_code == 0, result.output
    after = read_csv(tmp_path / "reports" / "paper-10.csv")
    assert [(r.task, r.method, r.distribution, r.rates) for r in after] == \
        [(r.task, r.method, r.distribution, r.rates) for r in before]
    text = (tmp_path / "reports" / "paper-10.md").read_text()
    seeds = sorted({s for r in before for s in r.rates})
    assert f"{len(seeds)} of them from the committed reports/paper-10.csv" in text
    kodex = next(r for r in before if (r.task, r.method, r.distribution) == ("door", "kodex", "paper"))
    assert f"| kodex | open loop | {100 * kodex.mean:.1f} ± " in text


def test_current_outputs_are_the_files_a_real_dvc_repro_made_for_these_params(tmp_path: Path) -> None:
    """A metrics file counts as the run's when the run's dvc.lock vouches for it: made by
    ``dvc repro`` with these params; a file left by hand, or one whose params changed since, does not."""
    run = _dvc_repo(tmp_path, seed=1)
    _metrics(tmp_path / "metrics", "tool", "korol", {"paper": 0.9})  # left from another checkout
    run("dvc", "repro", "-q")
    door, tool = tmp_path / "metrics/door/korol.json", tmp_path / "metrics/tool/korol.json"
    assert door in current_outputs(tmp_path) and tool not in current_outputs(tmp_path)
    (tmp_path / "params.yaml").write_text("base:\n  seed: 2\n")  # not reproduced since
    assert door not in current_outputs(tmp_path)
    (tmp_path / "params.yaml").write_text("base:\n  seed: 1\n")
    (tmp_path / "write.py").write_text(WRITER + "\n")  # a dep changed since
    assert door not in current_outputs(tmp_path)


def _lock_for(root: Path, files: list[str], seed: int = 1) -> None:
    """A dvc.lock that vouches for ``files`` under ``root`` (what dvc repro writes after a stage)."""
    import hashlib

    import yaml

    stages = {f"evaluate@{n}": {"cmd": "korol-stage evaluate", "params": {"params.yaml": {"base.seed": seed}},
                                "outs": [{"path": f, "hash": "md5", "md5": hashlib.md5((root / f).read_bytes()).hexdigest()}]}
              for n, f in enumerate(files)}
    (root / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": stages}))


def test_a_run_folder_of_a_seed_adds_the_tasks_it_has_finished(repo: Path, tmp_path: Path) -> None:
    """``report --profile --run 1=FOLDER``: seed 1's run (a dvc repro in a copy) has evaluated door
    and tool's kodex, and its other tool files are stale (no lock entry): those cells average
    seeds 0 and 1, the rest keep the committed seed 0 and say so; bad --run values are one-line errors."""
    import yaml
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    shutil.copytree(repo / "profiles", tmp_path / "profiles")
    shutil.copy(repo / "params.yaml", tmp_path / "params.yaml")
    (tmp_path / "reports").mkdir()
    methods = ["kodex", "korol-reference", "mean-plan", "nearest-demo"]
    modes = {"mean-plan": "reference", "nearest-demo": "reference"}
    committed = [SeedRow(t, m, modes.get(m, "open loop"), d, {0: 0.1 + 0.05 * i}, 200)  # seed 0, as committed
                 for i, (t, m, d) in enumerate((t, m, d) for t in ("door", "tool") for m in methods
                                               for d in ("paper", "env"))]
    seed0 = {(r.task, r.method, r.distribution): r for r in committed}
    committed.append(SeedRow("tool", "mean-plan", "reference", "paper", {1: 0.7}, 200))  # seed 1, run before
    write_csv(committed, tmp_path / "reports" / "paper-10.csv")
    run = tmp_path / "seed1"
    (run / "params.yaml").parent.mkdir()
    (run / "params.yaml").write_text(yaml.safe_dump({"base": {"seed": 1, "methods": methods}}))
    for task in ("door", "tool"):
        for m in methods:
            _metrics(run / "metrics", task, m, {"paper": 0.5, "env": 0.25})
    _lock_for(run, [f"metrics/door/{m}.json" for m in methods] + ["metrics/tool/kodex.json"])

    result = _report(tmp_path, "--run", f"1={run / 'metrics'}")
    assert result.exit_code == 0, result.output
    rows = {(r.task, r.method, r.distribution): r for r in read_csv(tmp_path / "reports" / "paper-10.csv")}
    door = rows[("door", "korol-reference", "paper")]
    assert door.rates == {0: seed0[("door", "korol-reference", "paper")].rates[0], 1: 0.5}
    assert rows[("tool", "korol-reference", "paper")].rates == seed0[("tool", "korol-reference", "paper")].rates
    assert rows[("tool", "kodex", "paper")].rates == {**seed0[("tool", "kodex", "paper")].rates, 1: 0.5}
    text = (tmp_path / "reports" / "paper-10.md").read_text()
    assert ("seed 1 has no results for tool: korol-reference, nearest-demo; "
            "relocation: kodex, korol-reference, mean-plan, nearest-demo; reorientation: kodex") in text.splitlines()[0]
    assert rows[("tool", "mean-plan", "paper")].rates == {0: seed0[("tool", "mean-plan", "paper")].rates[0], 1: 0.7}
    assert " seeds 0 (paper 94.3)" in text  # tool's korol-reference: seed 1 has not evaluated it
    for bad, message in ((f"one={run / 'metrics'}", "expected SEED=FOLDER"), (f"7={run / 'metrics'}", "not one of"),
                         (f"2={run / 'metrics'}", "has base.seed 1, not 2"),
                         (f"1={tmp_path / 'none'}", "expected a metrics folder")):
        result = _report(tmp_path, "--run", bad)
        assert result.exit_code != 0 and message in result.output, (bad, result.output)


def test_a_run_of_one_case_distribution_keeps_the_committed_rates_of_the_others(repo: Path, tmp_path: Path) -> None:
    """A run of seed 0 that evaluated door's kodex on the ``reference`` cases alone adds that row
    and leaves the committed seed-0 rates of the ``paper`` and ``env`` cases as they were; a
    distribution it did evaluate takes the new rate."""
    import yaml
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    shutil.copytree(repo / "profiles", tmp_path / "profiles")
    shutil.copy(repo / "params.yaml", tmp_path / "params.yaml")
    (tmp_path / "reports").mkdir()
    committed = [SeedRow("door", "kodex", "open loop", d, {0: rate, 1: rate / 2}, 200)
                 for d, rate in (("paper", 0.6), ("env", 0.9))]
    write_csv(committed, tmp_path / "reports" / "paper-10.csv")
    run = tmp_path / "seed0"
    run.mkdir()
    (run / "params.yaml").write_text(yaml.safe_dump({"base": {"seed": 0, "methods": ["kodex"]}}))
    _metrics(run / "metrics", "door", "kodex", {"reference": 0.8, "env": 0.7})
    _lock_for(run, ["metrics/door/kodex.json"], seed=0)
    result = _report(tmp_path, "--run", f"0={run / 'metrics'}")
    assert result.exit_code == 0, result.output
    rows = {(r.task, r.method, r.distribution): r.rates for r in read_csv(tmp_path / "reports" / "paper-10.csv")}
    assert rows[("door", "kodex", "paper")] == {0: 0.6, 1: 0.3}
    assert rows[("door", "kodex", "env")] == {0: 0.7, 1: 0.45}
    assert rows[("door", "kodex", "reference")] == {0: 0.8}
    modes = {r.mode for r in read_csv(tmp_path / "reports" / "paper-10.csv")}
    assert modes == {"open loop"}  # the `reference` distribution is not the flag of a reference method
    # the committed report's order of distributions stays, whatever order the run evaluated them in
    assert [r.distribution for r in read_csv(tmp_path / "reports" / "paper-10.csv")] == ["paper", "env", "reference"]


def test_an_experiment_of_fewer_variants_keeps_the_committed_seed_of_the_rest(repo: Path, tmp_path: Path) -> None:
    """A real DVC experiment of seed 1 that ran door's kodex only (``-S base.tasks=[door] -S
    base.methods=[kodex]``, e.g. a rerun of one variant): that cell takes the experiment's rate,
    and the committed CSV's seed-1 rates of every variant and task it did not run stay."""
    run = _dvc_repo(tmp_path, seed=0, method="kodex")
    shutil.copytree(repo / "profiles", tmp_path / "profiles")
    shutil.copy(repo / "params.yaml", tmp_path / "params.yaml")
    (tmp_path / "reports").mkdir()
    committed = [SeedRow(t, m, "open loop", "paper", {0: 0.9, 1: 0.8}, 200)
                 for t, m in (("door", "kodex"), ("door", "ndp-gt"), ("tool", "kodex"))]
    write_csv(committed, tmp_path / "reports" / "paper-10.csv")
    run("git", "add", "-A")
    run("git", "commit", "-qm", "init")
    run("dvc", "exp", "run", "-n", "paper-10-seed1", "-S", "base.seed=1", "-S", "base.tasks=[door]",
        "-S", "base.methods=[kodex]", "-S", "base.multi_task=[]", "-S", "base.multi_tasks=[]")
    result = _report(tmp_path)
    assert result.exit_code == 0, result.output
    rows = {(r.task, r.method): r.rates for r in read_csv(tmp_path / "reports" / "paper-10.csv")
            if r.distribution == "paper"}
    assert rows[("door", "kodex")] == {0: 0.9, 1: pytest.approx(0.2)}  # WRITER: 0.1 (seed + 1)
    assert rows[("door", "ndp-gt")] == {0: 0.9, 1: 0.8} and rows[("tool", "kodex")] == {0: 0.9, 1: 0.8}


def test_a_run_folders_gaps_are_said_once_when_every_task_lacks_the_same_variants() -> None:
    from korol.reporting.profile_report import _not_finished
    assert _not_finished({"door": ["dp-gt"], "tool": ["dp-gt"]}) == "dp-gt on every task"
    assert _not_finished({"door": [], "tool": ["kodex", "dp-gt"]}) == "tool: kodex, dp-gt"
    assert _not_finished({"door": ["dp-gt"]}) == "door: dp-gt"


def test_multi_task_variants_are_rows_of_the_tasks_they_ran_on(tmp_path: Path) -> None:
    """A profile's multi-task variant (base.multi_task on base.multi_tasks) is read from each
    task's ``<variant>.json`` like a single-task one, on the tasks its run names only; a run whose
    own params did not train it leaves its seed out, and one that did but lacks the file fails."""
    import yaml

    for seed in (0, 1):
        folder = tmp_path / str(seed) / "metrics"
        for task in ("door", "tool"):
            _metrics(folder, task, "korol", {"paper": 0.5})
        _metrics(folder, "door", "korol-multi", {"paper": 0.25 + 0.5 * seed})
        base = {"methods": ["korol"], "tasks": ["door", "tool"], "multi_task": ["korol-multi"] if seed else [],
                "multi_tasks": ["door"]}
        (tmp_path / str(seed) / "params.yaml").write_text(yaml.safe_dump({"base": base}))
    runs = {s: tmp_path / str(s) / "metrics" for s in (0, 1)}
    multi = {"door": ["korol-multi"]}
    rows = {(r.task, r.method): r.rates for r in aggregate(runs, ["door", "tool"], ["korol"], multi=multi)}
    assert rows == {("door", "korol"): {0: 0.5, 1: 0.5}, ("tool", "korol"): {0: 0.5, 1: 0.5},
                    ("door", "korol-multi"): {1: 0.75}}
    assert ("door", "korol-multi") not in {(r.task, r.method) for r in aggregate(runs, ["door"], ["korol"])}
    (tmp_path / "1" / "metrics" / "door" / "korol-multi.json").unlink()
    with pytest.raises(KorolError, match="seed 1: missing metrics files .*korol-multi.json"):
        aggregate(runs, ["door", "tool"], ["korol"], multi=multi)


def test_the_multi_profiles_report_holds_its_multi_task_variants(repo: Path, tmp_path: Path) -> None:
    """``report --profile profiles/multi.yaml --run 0=FOLDER``: K_multi and KODex's multi-task
    variant are rows of each of the four tasks beside the single-task ones, in the profile's order."""
    import yaml

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    shutil.copytree(repo / "profiles", tmp_path / "profiles")
    shutil.copy(repo / "params.yaml", tmp_path / "params.yaml")
    run = tmp_path / "seed0"
    run.mkdir()
    tasks, single, multi = ["door", "tool", "relocation", "reorientation"], ["kodex", "korol"], ["korol-multi",
                                                                                              "kodex-multi"]
    (run / "params.yaml").write_text(yaml.safe_dump({"base": {"seed": 0, "tasks": tasks, "methods": single,
                                                              "multi_task": multi, "multi_tasks": tasks}}))
    files = []
    for i, task in enumerate(tasks):
        for j, m in enumerate(single + multi):
            _metrics(run / "metrics", task, m, {"paper": 0.1 * i + 0.01 * j})
            files.append(f"metrics/{task}/{m}.json")
    _lock_for(run, files, seed=0)
    result = _report(tmp_path, "--run", f"0={run / 'metrics'}", profile="multi")
    assert result.exit_code == 0, result.output
    rows = read_csv(tmp_path / "reports" / "multi.csv")
    assert {(r.task, r.method): r.rates for r in rows}[("relocation", "korol-multi")] == {0: pytest.approx(0.22)}
    assert [r.method for r in rows if r.task == "door"] == ["kodex", "korol", "korol-multi", "kodex-multi"]
    assert "variants no experiment ran yet: mean-plan" in (tmp_path / "reports" / "multi.md").read_text()
