"""korol.workers.fan_out: one process, a local pool and a local Ray cluster give the same results in
the same order, and the same one-line errors; demo generation on Ray equals the serial run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from korol.errors import KorolError
from korol.workers import fan_out, resolve_backend

REPO = Path(__file__).resolve().parents[1]
BACKENDS = [("local", 1), ("local", 2),
            pytest.param("ray", 2, marks=pytest.mark.ray)]
_STATE: dict[str, int] = {}


def _setup(factor: int) -> None:
    if factor < 0:
        raise KorolError("factor -1: expected 0 or more")
    _STATE["factor"] = factor
    _STATE["calls"] = 0


def _teardown() -> None:
    _STATE.clear()


def _work(x: int) -> tuple[int, int, int]:
    """x times the set-up's factor, torch's thread count, and the worker's pid."""
    import torch

    if x == 13:
        raise KorolError("item 13: unlucky")
    _STATE["calls"] += 1
    return x * _STATE["factor"], torch.get_num_threads(), os.getpid()


def _getenv(name: str) -> str | None:
    return os.environ.get(name)


def make_a_gl_context() -> None:
    """Render once (and close): from then on this process's pools start their workers another way."""
    import mujoco

    from korol.tasks.registry import CameraSpec
    from korol.tasks.render import RgbdRenderer

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
    RgbdRenderer(model, 16, CameraSpec()).close()


@pytest.mark.parametrize(("backend", "workers"), BACKENDS)
def test_every_backend_gives_the_results_in_order_on_one_thread_and_stops_early(backend: str, workers: int) -> None:
    import torch

    threads = torch.get_num_threads()
    results = list(fan_out(_work, [(i,) for i in range(12)], setup=_setup, setup_args=(3,),
                           teardown=_teardown, workers=workers, backend=backend))
    assert [r[0] for r in results] == [3 * i for i in range(12)]
    assert {r[1] for r in results} == {1}
    pids = {r[2] for r in results}
    if workers == 1:
        assert pids == {os.getpid()} and _STATE == {}  # torn down after the last item
    else:
        assert os.getpid() not in pids and len(pids) <= workers
    assert torch.get_num_threads() == threads  # the serial run gives the caller's threads back

    # at most 2 x workers items are in flight: a consumer that stops early (demo generation once
    # it has enough) leaves the rest of a long queue unstarted and returns at once
    seen = []
    for value, _, _ in fan_out(_work, [(i,) for i in range(1000)], setup=_setup, setup_args=(1,),
                               workers=workers, backend=backend):
        seen.append(value)
        if len(seen) == 3:
            break
    assert seen == [0, 1, 2]


_FORK_CHECK = """
import os
from korol.tasks.render import made_contexts
from korol.workers import fan_out, start_method
from tests.test_fanout import _getenv, _setup, _work, make_a_gl_context

def run():
    return [r[:2] for r in fan_out(_work, [(i,) for i in range(6)], setup=_setup, setup_args=(2,), workers=2)]

before, forked = start_method(), run()
make_a_gl_context()
after = run()
os.environ["KOROL_PROBE"] = "set after the server started"
seen = set(fan_out(_getenv, [("KOROL_PROBE",)] * 4, setup=_setup, setup_args=(0,), workers=2))
print(before, made_contexts(), start_method(), forked == after == [(2 * i, 1) for i in range(6)],
      seen == {"set after the server started"})
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers fork on Linux only")
def test_workers_fork_until_this_process_has_made_a_gl_context() -> None:
    """Forked workers skip the imports (an evaluate stage 13.3 -> 8.0 s); once the process has
    made a GL context (closed or not) they fork from a forkserver, a fresh process that has
    imported torch but made no context, with the same results and the environment of the pool's
    process when the pool opens (as spawned ones). In a fresh process: this one's earlier tests
    may have rendered."""
    out = subprocess.run([sys.executable, "-c", _FORK_CHECK], cwd=REPO, capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["fork", "1", "forkserver", "True", "True"]


@pytest.mark.parametrize(("backend", "workers"), BACKENDS)
def test_errors_in_work_and_in_set_up_are_the_serial_runs(backend: str, workers: int) -> None:
    with pytest.raises(KorolError, match=r"^item 13: unlucky$"):
        list(fan_out(_work, [(i,) for i in range(10, 20)], setup=_setup, setup_args=(1,),
                     workers=workers, backend=backend))
    with pytest.raises(KorolError, match=r"^factor -1: expected 0 or more$"):
        list(fan_out(_work, [(1,), (2,)], setup=_setup, setup_args=(-1,), workers=workers, backend=backend))


def test_unknown_backends_are_one_line_errors(monkeypatch) -> None:
    with pytest.raises(KorolError, match=r"--backend 'rey': expected one of local, ray"):
        resolve_backend("rey")
    monkeypatch.setenv("KOROL_FANOUT", "threads")
    with pytest.raises(KorolError, match=r"KOROL_FANOUT 'threads': expected one of local, ray"):
        resolve_backend()
    monkeypatch.setenv("KOROL_FANOUT", "ray")
    assert resolve_backend() == "ray" and resolve_backend("local") == "local"


@pytest.mark.ray
def test_korol_fanout_picks_ray_and_too_many_workers_are_a_one_line_error(monkeypatch) -> None:
    monkeypatch.setenv("KOROL_FANOUT", "ray")
    assert len(list(fan_out(_work, [(1,)], setup=_setup, setup_args=(1,), workers=2))) == 1  # a 2-CPU cluster
    with pytest.raises(KorolError, match=r"999 workers asked of a Ray cluster with \d+ CPUs: pass --workers"):
        list(fan_out(_work, [(1,)], setup=_setup, setup_args=(1,), workers=999))


def test_the_stages_name_a_bad_backend_in_one_line(tmp_path: Path) -> None:
    for stage in (["generate-demos", "--task", "door", "--out", str(tmp_path / "d")],
                  ["evaluate", "--task", "door", "--out", str(tmp_path / "e.json")]):
        result = subprocess.run([str(Path(sys.executable).parent / "korol-stage"), *stage, "--backend", "rey",
                                 "--no-track", "--params", str(REPO / "params.yaml")],
                                capture_output=True, text=True, cwd=REPO, timeout=120)
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
        assert result.stderr.strip().splitlines()[-1] == "error: --backend 'rey': expected one of local, ray"
    assert not (tmp_path / "d").exists() and not (tmp_path / "e.json").exists()


@pytest.mark.sim
@pytest.mark.ray
def test_demo_generation_on_ray_equals_the_serial_run(tmp_path: Path, dapg_dir: Path) -> None:
    from korol.data.episodes import read_episode
    from korol.experts.generate import DemoConfig, generate_demos

    cfg = dict(num_demos=2, first_seed=0, max_attempts=10, image_size=32,
               expert_options={"expert_dir": str(dapg_dir)})
    serial = generate_demos("door", tmp_path / "a", DemoConfig(**cfg), progress=False)
    on_ray = generate_demos("door", tmp_path / "b", DemoConfig(**cfg, workers=2), progress=False, backend="ray")
    assert serial.kept == on_ray.kept and serial.rejected == on_ray.rejected
    for seed in serial.kept:
        a = read_episode(tmp_path / "a" / f"episode_{seed:06d}.npz")
        b = read_episode(tmp_path / "b" / f"episode_{seed:06d}.npz")
        for key in ("robot_state", "action", "object_state", "goal", "rgb", "depth_mm"):
            assert getattr(a, key).tobytes() == getattr(b, key).tobytes(), key
