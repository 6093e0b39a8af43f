"""Results across seeds (korol.evaluation.seeds): the aggregation's arithmetic, the paper's
column, and reading a profile's metrics out of real DVC experiments."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from korol.errors import KorolError
from korol.evaluation.seeds import aggregate, experiment_metrics, markdown

WRITER = """import json, sys, yaml
from pathlib import Path
seed = yaml.safe_load(open("params.yaml"))["base"]["seed"]
out = Path("metrics/door/korol.json"); out.parent.mkdir(parents=True, exist_ok=True)
rate = {"cases": 200, "successes": 20 * (seed + 1), "success_rate": 0.1 * (seed + 1), "replan_every": 0}
out.write_text(json.dumps({"task": "door", "method": "korol", "reference": False,
                           "distributions": ["paper"], "paper": rate}))
"""


def _metrics(folder: Path, task: str, method: str, rates: dict[str, float]) -> None:
    path = folder / task / f"{method}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"task": task, "method": method, "reference": False, "distributions": list(rates),
                                **{d: {"cases": 200, "success_rate": r, "replan_every": 0} for d, r in rates.items()}}))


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


def test_metrics_come_out_of_real_dvc_experiments(tmp_path: Path) -> None:
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "DVC_NO_ANALYTICS": "1"}
    dvc = [sys.executable, "-m", "dvc"]

    def run(*cmd: str) -> None:
        subprocess.run(cmd, cwd=tmp_path, env=env, check=True, capture_output=True)

    run("git", "init", "-q")
    run(*dvc, "init", "-q")
    (tmp_path / "params.yaml").write_text("base:\n  seed: 0\n")
    (tmp_path / "write.py").write_text(WRITER)
    (tmp_path / "dvc.yaml").write_text("stages:\n  evaluate:\n    cmd: python write.py\n    deps: [write.py]\n"
                                       "    params: [base.seed]\n    metrics:\n      - metrics/door/korol.json:\n"
                                       "          cache: false\n")
    run("git", "add", "-A")
    run("git", "commit", "-qm", "init")
    for seed in (0, 1):
        run(*dvc, "exp", "run", "-n", f"p-seed{seed}", "-S", f"base.seed={seed}")
    runs = experiment_metrics(tmp_path, {0: "p-seed0", 1: "p-seed1"}, tmp_path / "out")
    rows = aggregate(runs, ["door"], ["korol"])
    assert rows[0].rates == {0: pytest.approx(0.1), 1: pytest.approx(0.2)}
    with pytest.raises(KorolError, match="no DVC experiment named p-seed7"):
        experiment_metrics(tmp_path, {7: "p-seed7"}, tmp_path / "out2")
    assert list(experiment_metrics(tmp_path, {0: "p-seed0", 7: "p-seed7"}, tmp_path / "out3", missing_ok=True)) == [0]
