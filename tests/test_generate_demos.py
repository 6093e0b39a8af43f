"""generate-demos end to end on short door runs: files, no-op rerun, kill and resume, workers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from korol.data.episodes import read_episode, write_episode
from korol.errors import KorolError
from korol.experts.generate import DemoConfig, generate_demos
from stages.cli import app

pytestmark = pytest.mark.sim
ARRAYS = ("robot_state", "action", "object_state", "goal", "rgb", "depth_mm")


def _cfg(dapg_dir: Path, **kw) -> DemoConfig:
    base = dict(num_demos=2, first_seed=0, max_attempts=10, image_size=32,
                expert_options={"expert_dir": str(dapg_dir)})
    return DemoConfig(**{**base, **kw})


def test_cli_writes_readable_episodes_and_a_rerun_is_a_no_op(tmp_path: Path, repo: Path, dapg_dir: Path) -> None:
    out = tmp_path / "door"
    args = ["generate-demos", "--task", "door", "--out", str(out), "--params", str(repo / "params.yaml"),
            "--set", "generate_demos.num_demos=2", "--set", "generate_demos.image_size=32",
            "--set", "generate_demos.workers=1", "--set", f"generate_demos.expert_dir={dapg_dir}",
            "--set", "generate_demos.distribution=env",
            "--no-track"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    files = sorted(out.glob("episode_*.npz"))
    assert [f.name for f in files] == ["episode_000000.npz", "episode_000001.npz"]
    ep = read_episode(files[0])
    assert ep.success and ep.seed == 0 and ep.horizon == 70
    assert ep.robot_state.shape == (71, 28) and ep.action.shape == (70, 28)
    assert ep.object_state.shape == (71, 7) and ep.goal.shape == (71, 0)
    assert ep.rgb.shape == (71, 32, 32, 3) and ep.depth_mm.shape == (71, 32, 32)
    assert ep.measures["hinge"][-1] > 1.35 and ep.spec["name"] == "door"
    np.testing.assert_array_equal(ep.initial_state["qpos"][:28], ep.robot_state[0])
    mtimes = [f.stat().st_mtime_ns for f in files]

    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and "nothing to do" in again.output
    assert [f.stat().st_mtime_ns for f in files] == mtimes


def test_too_few_successes_is_a_clear_error(tmp_path: Path, dapg_dir: Path) -> None:
    # 5 steps cannot open the door: every seed fails the rule.
    with pytest.raises(KorolError, match="only 0 of 2 episodes met the success rule in 3 seeds"):
        generate_demos("door", tmp_path / "d", _cfg(dapg_dir, horizon=5, max_attempts=3), progress=False)


def test_a_killed_run_resumes_with_the_missing_episodes_only(tmp_path: Path, repo: Path, dapg_dir: Path) -> None:
    out = tmp_path / "door"
    cmd = [str(Path(sys.executable).parent / "korol-stage"), "generate-demos", "--task", "door",
           "--out", str(out), "--params", str(repo / "params.yaml"), "--no-track",
           "--set", "generate_demos.num_demos=3", "--set", "generate_demos.image_size=32",
           "--set", "generate_demos.workers=1", "--set", f"generate_demos.expert_dir={dapg_dir}",
           "--set", "generate_demos.distribution=env"]
    # korol-stage's own entry point, with the episode writer made to SIGKILL the process (no
    # cleanup runs) as it is about to write the third episode: the same point every run
    kill = ("import os, signal, sys; import korol.experts.generate as g; write = g.write_episode; done = []\n"
            "def killing(out, episode):\n"
            "    if len(done) == 2: os.kill(os.getpid(), signal.SIGKILL)\n"
            "    done.append(write(out, episode))\n"
            "g.write_episode = killing\n"
            "from stages.cli import main; sys.argv = ['korol-stage'] + sys.argv[1:]; main()")
    proc = subprocess.run([sys.executable, "-c", kill, *cmd[1:]], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, env={**os.environ, "MUJOCO_GL": "egl"}, cwd=repo)
    assert proc.returncode == -signal.SIGKILL
    before = {f.name for f in out.glob("episode_*.npz")}
    assert before == {"episode_000000.npz", "episode_000001.npz"}, before

    # build-dataset refuses the unfinished folder, or builds from it when told to, and says so
    build = [cmd[0], "build-dataset", "--task", "door", "--demos", str(out), "--out", str(tmp_path / "d.zarr"),
             "--params", str(repo / "params.yaml"), "--no-track"]
    refused = subprocess.run(build, capture_output=True, text=True, cwd=repo)
    assert refused.returncode == 2 and not (tmp_path / "d.zarr").exists(), refused.stderr
    assert refused.stderr.strip().splitlines() == [
        f"error: {out}: its generate-demos run did not finish (2 episodes written; killed or still running); "
        "rerun korol-stage generate-demos --task door to finish it, or pass --allow-incomplete to build from "
        "what is there"], refused.stderr
    built = subprocess.run([*build, "--allow-incomplete"], capture_output=True, text=True, cwd=repo)
    assert built.returncode == 0 and "building from it (--allow-incomplete)" in built.stderr, built.stderr
    assert "holds 2 episodes" in built.stdout
    (out / "episode_000003.npz.tmp").write_bytes(b"half")  # what a killed writer leaves

    report = generate_demos("door", out, _cfg(dapg_dir, num_demos=3), progress=False)
    assert report.kept == [0, 1, 2] and report.generated == 3 - len(before)
    assert not list(out.glob("*.tmp"))
    for seed in report.kept:
        assert read_episode(out / f"episode_{seed:06d}.npz").success
    finished = subprocess.run(build, capture_output=True, text=True, cwd=repo)  # complete now
    assert finished.returncode == 0 and "holds 3 episodes" in finished.stdout, finished.stderr


def test_changed_settings_regenerate_and_a_lower_count_trims(tmp_path: Path, dapg_dir: Path) -> None:
    out = tmp_path / "door"
    generate_demos("door", out, _cfg(dapg_dir, num_demos=2), progress=False)
    report = generate_demos("door", out, _cfg(dapg_dir, num_demos=1), progress=False)
    assert report.generated == 0 and [f.name for f in out.glob("episode_*.npz")] == ["episode_000000.npz"]
    report = generate_demos("door", out, _cfg(dapg_dir, num_demos=1, image_size=16), progress=False)
    assert report.generated == 1 and read_episode(out / "episode_000000.npz").rgb.shape[1:] == (16, 16, 3)


def test_truncated_episode_files_are_reported(tmp_path: Path, dapg_dir: Path) -> None:
    out = tmp_path / "door"
    generate_demos("door", out, _cfg(dapg_dir, num_demos=1), progress=False)
    path = out / "episode_000000.npz"
    ep = read_episode(path)
    path.write_bytes(path.read_bytes()[:5000])
    with pytest.raises(KorolError, match="not a readable episode file"):
        read_episode(path)
    ep.action = ep.action[:-1]
    with pytest.raises(KorolError, match="lengths disagree"):
        write_episode(tmp_path, ep)


@pytest.mark.slow
def test_workers_give_byte_identical_arrays(tmp_path: Path, dapg_dir: Path) -> None:
    serial = generate_demos("door", tmp_path / "a", _cfg(dapg_dir, num_demos=3), progress=False)
    parallel = generate_demos("door", tmp_path / "b", _cfg(dapg_dir, num_demos=3, workers=2), progress=False)
    assert serial.kept == parallel.kept
    for seed in serial.kept:
        a = read_episode(tmp_path / "a" / f"episode_{seed:06d}.npz")
        b = read_episode(tmp_path / "b" / f"episode_{seed:06d}.npz")
        for key in ARRAYS:
            assert getattr(a, key).tobytes() == getattr(b, key).tobytes(), key
