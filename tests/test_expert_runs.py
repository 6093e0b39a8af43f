"""The expert-runs file: what evaluate reads back equals what was written; anything else is a
one-line error that says which command makes the right file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from korol.errors import KorolError
from korol.evaluation.expert_runs import ExpertRun, read_expert_runs, write_expert_runs


def _runs(seeds: list[int], rng: np.random.Generator) -> list[ExpertRun]:
    return [ExpertRun(rng.normal(size=(6, 3)), bool(i % 2), float(rng.normal())) for i, _ in enumerate(seeds)]


@pytest.fixture
def stored(tmp_path: Path) -> tuple[Path, list[ExpertRun]]:
    seeds, runs = [10, 11, 12], _runs([10, 11, 12], np.random.default_rng(0))
    path = tmp_path / "door.npz"
    write_expert_runs(path, "door", 5, (("expert_dir", "/x"),), {"env": (seeds, runs)})
    return path, runs


def test_a_written_file_reads_back_exactly(stored) -> None:
    path, runs = stored
    back = read_expert_runs(path, "door", "env", [12, 10], horizon=5)
    assert list(back) == [12, 10]
    for seed, run in ((10, runs[0]), (12, runs[2])):
        assert back[seed].states.tobytes() == run.states.tobytes()
        assert (back[seed].success, back[seed].margin) == (run.success, run.margin)


@pytest.mark.parametrize(("task", "distribution", "seeds", "horizon", "message"), [
    ("tool", "env", [10], 5, r"holds task 'door' at horizon 5, not 'tool' at 5; run korol-stage expert-runs --task tool"),
    ("door", "env", [10], 7, r"holds task 'door' at horizon 5, not 'door' at 7"),
    ("door", "paper", [10], 5, r"has no runs of the paper distribution \(it has env\)"),
    ("door", "env", [10, 13, 14], 5, r"lacks 2 of the 3 cases \(first seed 13\)"),
])
def test_a_file_for_other_cases_is_refused(stored, task, distribution, seeds, horizon, message) -> None:
    with pytest.raises(KorolError, match=message):
        read_expert_runs(stored[0], task, distribution, seeds, horizon)


def test_missing_truncated_and_foreign_files_are_refused(stored, tmp_path: Path) -> None:
    path = stored[0]
    with pytest.raises(KorolError, match=r"none.npz: expert runs not found \(run korol-stage expert-runs --task door"):
        read_expert_runs(tmp_path / "none.npz", "door", "env", [10], 5)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[:200])
    with pytest.raises(KorolError, match=r"cut.npz: not a readable expert-runs file \(BadZipFile\)"):
        read_expert_runs(cut, "door", "env", [10], 5)
    other = tmp_path / "other.npz"
    np.savez(other, meta=np.array('{"format": "something-else"}'))
    with pytest.raises(KorolError, match=r"format 'something-else', expected 'korol-expert-runs/1'"):
        read_expert_runs(other, "door", "env", [10], 5)
