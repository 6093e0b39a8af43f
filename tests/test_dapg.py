"""The DAPG loader: allowlisted unpickling, sha256 checks, fetching, and the experts themselves."""

from __future__ import annotations

import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from korol.errors import KorolError
from korol.experts.dapg import POLICY_FILES, fetch_policy, load_policy, resolve_policy_path

from tests.conftest import DAPG_DIR

DAPG = DAPG_DIR or Path("missing-dapg-dir")
pytestmark = pytest.mark.skipif(DAPG_DIR is None, reason="DAPG policies not found: set KOROL_DAPG_DIR")
SIZES = {"door": (39, 28), "tool": (46, 26), "relocation": (39, 30), "reorientation": (45, 24)}


@pytest.mark.parametrize("task", sorted(POLICY_FILES))
def test_all_four_policies_load_with_their_published_sizes(task: str) -> None:
    policy = load_policy(DAPG / f"{POLICY_FILES[task]}.pickle")
    assert (policy.obs_dim, policy.act_dim) == SIZES[task]
    assert policy.activation == "tanh"
    action = policy(np.zeros(policy.obs_dim))
    assert action.shape == (policy.act_dim,) and np.all(np.isfinite(action))


class _Exploit:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_calling_os_system_is_refused_and_nothing_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    bad = tmp_path / "door-v0.pickle"
    bad.write_bytes(pickle.dumps(_Exploit(marker)))
    with pytest.raises(KorolError, match=r"refused global (posix|os)\.system"):
        load_policy(bad, check_sha256=False)
    assert not marker.exists()


def test_a_changed_file_fails_the_sha256_check(tmp_path: Path) -> None:
    copy = tmp_path / "door-v0.pickle"
    copy.write_bytes((DAPG / "door-v0.pickle").read_bytes() + b"\0")
    with pytest.raises(KorolError, match="sha256 .* differs from the published"):
        load_policy(copy)
    unknown = tmp_path / "mine.pickle"
    shutil.copy(DAPG / "door-v0.pickle", unknown)
    with pytest.raises(KorolError, match="not a known DAPG file name"):
        load_policy(unknown)
    assert load_policy(unknown, check_sha256=False).act_dim == 28


def test_fetch_from_a_file_url_checks_sha256_and_caches(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    path = fetch_policy("door-v0.pickle", cache, url=(DAPG / "door-v0.pickle").as_uri())
    assert path == cache / "door-v0.pickle" and load_policy(path).act_dim == 28
    assert fetch_policy("door-v0.pickle", cache, url="file:///nonexistent") == path  # cached
    with pytest.raises(KorolError, match="sha256"):
        fetch_policy("pen-v0.pickle", cache, url=(DAPG / "door-v0.pickle").as_uri())
    assert not (cache / "pen-v0.pickle").exists()
    with pytest.raises(KorolError, match="cannot fetch"):
        fetch_policy("hammer-v0.pickle", cache, url="file:///nonexistent/hammer-v0.pickle")


def test_policy_folder_from_params_or_environment(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("KOROL_DAPG_DIR", str(DAPG))
    assert resolve_policy_path("tool") == DAPG / "hammer-v0.pickle"
    with pytest.raises(KorolError, match="not found"):
        resolve_policy_path("tool", expert_dir=tmp_path)
    with pytest.raises(KorolError, match="no DAPG expert for task 'pickup'"):
        resolve_policy_path("pickup")


def _expert_successes(task: str, seeds: range) -> int:
    from korol.experts import make_expert
    from korol.tasks import get_task

    spec = get_task(task)
    expert = make_expert(spec, expert_dir=DAPG)
    wins = 0
    with spec.make_env() as env:
        for seed in seeds:
            history = [env.reset(seed)]
            expert.reset(env, seed)
            history += [env.step(expert.act(env)) for _ in range(spec.horizon)]
            wins += env.success(history[1:])
    return wins


@pytest.mark.sim
def test_door_expert_opens_the_door_through_our_adapter() -> None:
    assert _expert_successes("door", range(2)) == 2


@pytest.mark.sim
@pytest.mark.slow
def test_door_expert_succeeds_in_9_of_10_seeds() -> None:
    assert _expert_successes("door", range(10)) >= 9
