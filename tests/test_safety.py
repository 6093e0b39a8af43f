"""Nothing lost, nothing stale, nothing corrupt used (issue 22): one test per class of failure.

Deletion refused, atomic replacement and leftovers, stale resume refused, corrupt checkpoints and
store metadata refused, NaN and out-of-range input refused, worker errors surfaced as one line,
workers killed with their parent, evaluation seeds that overlap the demos refused, derived outputs
following --out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from korol.atomic import check_writable, clean_leftovers, write_csv, write_json
from korol.checkpoint import read_checkpoint, save_checkpoint
from korol.config import load_params
from korol.data.episodes import Episode, episode_path, write_episode
from korol.data.store import build_store, open_store
from korol.errors import KorolError
from korol.evaluation.evaluate import EvalConfig, evaluate
from korol.experts.generate import DemoConfig, generate_demos
from korol.methods.korol.train import train_korol
from korol.methods import fit_variant, load_agent, make_run, read_model, resolve_variant
from korol.methods._code import variant_code
from stages.cli import app
from tests.synthetic import make_blob_store

REPO = Path(__file__).resolve().parents[1]


def _episode(seed: int, task: str = "door", steps: int = 6) -> Episode:
    x = np.linspace(0, 1, steps + 1)[:, None] * np.ones((1, 2)) + seed
    return Episode(seed=seed, robot_state=x, action=np.diff(x, axis=0), object_state=np.zeros((steps + 1, 1)),
                   goal=np.zeros((steps + 1, 0)), rgb=np.zeros((steps + 1, 8, 8, 3), np.uint8),
                   depth_mm=np.full((steps + 1, 8, 8), 900, np.uint16), measures={}, initial_state={},
                   success=True, spec={"name": task, "goal_dim": 0})


def _demos(folder: Path, n: int = 6, task: str = "door") -> Path:
    for seed in range(n):
        write_episode(folder, _episode(seed, task))
    return folder


def _build(demos: Path, out: Path, **kw) -> None:
    args = {"depth_clip": 2.0, "chunk_frames": 8, "val_fraction": 0.34, "seed": 0, **kw}
    build_store("door", demos, out, progress=False, **args)


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_line_error(result) -> str:
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


@pytest.fixture(scope="module")
def blob(tmp_path_factory):
    root = tmp_path_factory.mktemp("blob")
    return open_store(make_blob_store(root, episodes=8, steps=10, size=16))


def _params(*extra: str):
    return load_params(REPO / "params.yaml", [
        "methods.korol.horizon=6", "methods.korol.batch_size=4", "methods.korol.iterations_per_epoch=2", "methods.korol.refit_every=1",
        "methods.korol.epochs=2", *extra])


# --- outputs: a stage replaces only what it made ---------------------------------------------------
def test_build_dataset_refuses_a_folder_that_is_not_a_store(tmp_path: Path) -> None:
    demos = _demos(tmp_path / "demos")
    before = _tree(demos)
    for target in (demos, tmp_path):  # the demos folder, and a folder above everything (as "..")
        with pytest.raises(KorolError, match="is not a korol Zarr store; refusing to replace it"):
            _build(demos, target)
    assert _tree(demos) == before
    result = CliRunner().invoke(app, ["build-dataset", "--task", "door", "--demos", str(demos),
                                      "--out", str(demos), "--no-track", "--params", str(REPO / "params.yaml")])
    assert "refusing to replace it" in _one_line_error(result)
    assert _tree(demos) == before


def test_a_rebuild_replaces_the_store_and_a_failed_one_keeps_it(tmp_path: Path) -> None:
    demos = _demos(tmp_path / "demos")
    out = tmp_path / "s.zarr"
    _build(demos, out)
    first = open_store(out).fingerprint
    _build(demos, out, depth_clip=3.0)  # replaced: a new fingerprint, nothing left beside it
    assert open_store(out).fingerprint != first and open_store(out).depth_clip == 3.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos", "s.zarr"]
    bad = _episode(99)
    bad.robot_state[3, 1] = np.nan
    np.savez(episode_path(demos, 99), robot_state=bad.robot_state)  # not even an episode file
    with pytest.raises(KorolError, match="episode_000099.npz"):
        _build(demos, out)
    assert open_store(out).depth_clip == 3.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos", "s.zarr"]


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_leftovers_of_killed_writers_are_cleaned_and_a_set_aside_store_restored(tmp_path: Path, capsys) -> None:
    demos = _demos(tmp_path / "demos")
    out = tmp_path / "s.zarr"
    _build(demos, out)
    fingerprint = open_store(out).fingerprint
    pid = _dead_pid()
    # killed between "old aside" and "new in": the path is empty, the old store beside it
    os.replace(out, tmp_path / f".s.zarr.old-{pid}")
    (tmp_path / f".s.zarr.tmp-{pid}").mkdir()  # a half-built temporary of the same kill
    _build(demos, out, depth_clip=3.0)  # restores the old store first, then replaces it
    assert "restored the previous output" in capsys.readouterr().out
    assert open_store(out).depth_clip == 3.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos", "s.zarr"]
    os.replace(out, tmp_path / f".s.zarr.old-{pid}")
    clean_leftovers(out)
    assert open_store(out).fingerprint != fingerprint  # the newer one, restored as it was


def test_generate_demos_refuses_another_tasks_demos_and_foreign_folders(tmp_path: Path) -> None:
    cfg = DemoConfig(num_demos=2, first_seed=0, max_attempts=4, image_size=16)
    tool = _demos(tmp_path / "tool", n=3, task="tool")
    before = _tree(tool)
    with pytest.raises(KorolError, match="holds demos of task 'tool', not 'door'"):
        generate_demos("door", tool, cfg, progress=False)
    assert _tree(tool) == before
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(KorolError, match="holds files that generate-demos did not write"):
        generate_demos("door", mine, cfg, progress=False)
    assert (mine / "notes.txt").read_text() == "keep me"


def test_outputs_are_checked_writable_before_any_work(tmp_path: Path, blob) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(KorolError, match="cannot be written"):
        check_writable(json_files={tmp_path / "file" / "m.json": "train"})
    with pytest.raises(KorolError, match="is a folder, expected a file path"):
        check_writable(checkpoints=(tmp_path,))
    with pytest.raises(KorolError, match="file: exists and is not a checkpoint that korol wrote; refusing to replace"):
        check_writable(checkpoints=(tmp_path / "file",))  # e.g. train --out README.md
    with pytest.raises(KorolError, match="exists and is not a korol train JSON"):
        check_writable(json_files={tmp_path / "file": "train"})
    write_json(tmp_path / "ok.json", {"task": "door"}, kind="train")
    write_csv(tmp_path / "ok.csv", [], ["epoch", "train_loss", "val_loss"])
    check_writable(json_files={tmp_path / "ok.json": "train"}, csv_files=(tmp_path / "ok.csv",), folders=(tmp_path,))
    result = CliRunner().invoke(app, [
        "train", "--task", "door", "--method", "mean-plan", "--dataset", str(blob.path),
        "--out", str(tmp_path / "m.pt"), "--metrics", str(tmp_path / "file" / "m.json"),
        "--no-track", "--params", str(REPO / "params.yaml")])
    assert "cannot be written" in _one_line_error(result)
    assert not (tmp_path / "m.pt").exists()


def _users_files(folder: Path) -> dict[str, Path]:
    """Files a user may keep where an output path points: each looks like a korol output to a
    guess by format (a zip, an npz, a JSON object, a CSV), none is korol's."""
    folder.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(folder / "backup.zip", "w") as z:
        z.writestr("notes.txt", "my notes")
    np.savez(folder / "episode_000001.npz", x=np.arange(3))
    torch.save({"state_dict": {"w": torch.zeros(2)}}, folder / "theirs.pt")  # another program's checkpoint
    (folder / "config.json").write_text('{"lr": 0.001, "task": "door"}\n')
    (folder / "log.csv").write_text("epoch,loss\n0,1.0\n")
    return {p.name: p for p in folder.iterdir()}


def test_only_korols_own_outputs_are_replaced(tmp_path: Path) -> None:
    files = _users_files(tmp_path / "user")
    for name, kind in (("backup.zip", "checkpoint"), ("episode_000001.npz", "checkpoint"),
                       ("theirs.pt", "checkpoint"), ("backup.zip", "npz"), ("episode_000001.npz", "npz")):
        with pytest.raises(KorolError, match="refusing to replace it"):
            check_writable(**{"checkpoints" if kind == "checkpoint" else "npz_files": (files[name],)})
    for kind in ("train", "evaluate", "probe", "method-code"):
        with pytest.raises(KorolError, match=f"config.json: exists and is not a korol {kind} JSON"):
            check_writable(json_files={files["config.json"]: kind})
    with pytest.raises(KorolError, match="log.csv: exists and is not a CSV file that korol wrote"):
        check_writable(csv_files=(files["log.csv"],))
    # an output of ours is not replaced by another kind of output either
    ours = tmp_path / "ours"
    save_checkpoint(ours / "m.pt", {"K": torch.eye(2)})
    write_json(ours / "eval.json", {"task": "door"}, kind="evaluate")
    check_writable(checkpoints=(ours / "m.pt",), json_files={ours / "eval.json": "evaluate"})
    with pytest.raises(KorolError, match="is korol's evaluate JSON, not a train JSON"):
        check_writable(json_files={ours / "eval.json": "train"})
    with pytest.raises(KorolError, match="not a korol train JSON"):
        check_writable(json_files={ours / "m.pt": "train"})
    with pytest.raises(KorolError, match="not a checkpoint that korol wrote"):
        check_writable(checkpoints=(ours / "eval.json",))


@pytest.mark.parametrize("args", [
    ["train", "--method", "mean-plan", "--out", "{user}/backup.zip"],
    ["train", "--method", "mean-plan", "--out", "{user}/episode_000001.npz"],
    ["train", "--method", "mean-plan", "--out", "{tmp}/m.pt", "--metrics", "{user}/config.json"],
    ["evaluate", "--method", "mean-plan", "--out", "{user}/config.json"],
    ["train-controller", "--out", "{tmp}/c.pt", "--metrics", "{user}/config.json"],
    ["probe", "--out", "{user}/config.json"],
])
def test_a_stage_exits_2_and_leaves_a_users_file_byte_identical(tmp_path: Path, blob, args: list[str]) -> None:
    files = _users_files(tmp_path / "user")
    before = {name: p.read_bytes() for name, p in files.items()}
    argv = [a.format(user=tmp_path / "user", tmp=tmp_path) for a in args]
    dataset = [] if argv[0] == "evaluate" else ["--dataset", str(blob.path)]
    result = CliRunner().invoke(app, [*argv, "--task", "door", *dataset, "--no-track",
                                      "--params", str(REPO / "params.yaml")])
    assert result.exit_code == 2, result.output
    assert "refusing to replace it" in _one_line_error(result)
    assert {name: p.read_bytes() for name, p in files.items()} == before


def test_derived_outputs_follow_out(tmp_path: Path, blob, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # the pipeline's default paths are relative: they must stay empty
    result = CliRunner().invoke(app, [
        "train", "--task", "door", "--method", "mean-plan", "--dataset", str(blob.path),
        "--out", str(tmp_path / "ablation" / "m.pt"), "--no-track", "--params", str(REPO / "params.yaml")])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "ablation").iterdir()) == ["m.pt", "m_curves", "m_train.json"]
    assert (tmp_path / "ablation" / "m_curves" / "mean-plan.csv").is_file()
    assert not (tmp_path / "metrics").exists() and not (tmp_path / "plots").exists()


# --- resume: only from the very same run -------------------------------------------------------------
def test_resume_is_refused_after_the_store_or_the_code_changed(tmp_path: Path, capsys) -> None:
    make_blob_store(tmp_path / "a", episodes=8, steps=10, size=16)
    store = open_store(tmp_path / "a" / "blob.zarr")
    params = _params()
    ckpt = tmp_path / "ckpt"
    assert train_korol(store, make_run(params, "korol", tmp_path / "k.pt")[1], checkpoint_dir=ckpt, stop_after=1) == {}
    latest = ckpt / "latest.pt"

    # the same episodes, rebuilt with another depth clip: the old latest.pt must not be resumed
    build_store("door", tmp_path / "a" / "demos", tmp_path / "b.zarr", depth_clip=3.0, chunk_frames=64,
                val_fraction=0.25, seed=0, progress=False)
    rebuilt = open_store(tmp_path / "b.zarr")
    assert rebuilt.attrs["sources"] == store.attrs["sources"] and rebuilt.fingerprint != store.fingerprint
    capsys.readouterr()
    metrics = train_korol(rebuilt, make_run(params, "korol", tmp_path / "k.pt")[1], checkpoint_dir=ckpt, stop_after=1)
    assert metrics == {}
    assert "not resumed, the store's content changed since it was written" in capsys.readouterr().out
    saved = read_checkpoint(latest, "resume checkpoint", "")
    assert saved["state"]["epoch"] == 1 and saved["fingerprint"]["store"] == rebuilt.fingerprint

    # the training code changed since latest.pt was written: the fingerprint is the method's code
    # hash, the one DVC reruns the stage on, so the store's standardisation counts too
    assert saved["fingerprint"]["code"] == variant_code(params, "korol")["code"]
    assert "korol.data.store" in saved["fingerprint"]["code"]
    saved["fingerprint"]["code"]["korol.data.store"] = "0" * 64
    save_checkpoint(latest, saved)
    train_korol(rebuilt, make_run(params, "korol", tmp_path / "k.pt", keep_resume=True)[1], checkpoint_dir=ckpt)
    assert "not resumed, the training code (korol.data.store) changed" in capsys.readouterr().out
    assert len(read_checkpoint(latest, "", "")["state"]["history"]) == 3  # epochs 0, 1, 2 of one run

    # the same run again resumes (nothing left to train) and, finished, removes latest.pt; a
    # corrupt latest.pt says what to delete
    train_korol(rebuilt, make_run(params, "korol", tmp_path / "k.pt")[1], checkpoint_dir=ckpt)
    assert "resuming korol training" in capsys.readouterr().out
    assert not ckpt.exists() and (tmp_path / "k.pt").is_file()
    train_korol(rebuilt, make_run(params, "korol", tmp_path / "k.pt")[1], checkpoint_dir=ckpt, stop_after=1)
    data = bytearray(latest.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    latest.write_bytes(bytes(data))
    with pytest.raises(KorolError, match=f"delete {latest} to train from the start"):
        train_korol(rebuilt, make_run(params, "korol", tmp_path / "k.pt")[1], checkpoint_dir=ckpt)


# --- integrity: checkpoints and store metadata ----------------------------------------------------
def _flip_in_largest_member(path: Path, count: int = 64) -> None:
    """Flip ``count`` bytes inside the largest tensor's data, leaving the zip readable."""
    with zipfile.ZipFile(path) as archive:
        info = max(archive.infolist(), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_len, extra_len = (int.from_bytes(data[info.header_offset + k: info.header_offset + k + 2], "little")
                           for k in (26, 28))
    start = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
    for i in range(start, start + count):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_checkpoint_with_flipped_bytes_is_refused(tmp_path: Path, blob) -> None:
    from korol.tasks import get_task

    out = tmp_path / "kodex.pt"
    fit_variant(_params(), "kodex", blob, out)
    assert load_agent(out, "kodex", get_task("door")) is not None
    _flip_in_largest_member(out)
    torch.load(out, weights_only=True)  # torch itself reads it without complaint
    with pytest.raises(KorolError, match="kodex.pt: model checkpoint is corrupt .*run korol-stage train"):
        read_model(out, "kodex", "door")
    torch.save({"method": "kodex", "task": "door"}, tmp_path / "plain.pt")
    with pytest.raises(KorolError, match="without a checksum"):
        read_model(tmp_path / "plain.pt", "kodex", "door")


@pytest.mark.sim
def test_a_checksum_valid_checkpoint_without_a_key_its_method_reads_is_one_line(tmp_path: Path, blob) -> None:
    from korol.tasks import get_task

    out = tmp_path / "kodex.pt"
    fit_variant(_params(), "kodex", blob, out)
    payload = read_checkpoint(out, "", "")
    del payload["K"]
    save_checkpoint(out, payload)  # its checksum is valid: only the key is missing
    message = "a kodex checkpoint without the key 'K', which its method reads; remake it with korol-stage train --task door --method kodex"
    with pytest.raises(KorolError, match=message):
        load_agent(out, "kodex", get_task("door"))
    cfg = EvalConfig(task="door", method="kodex", model=str(out), controller=None,
                     controller_state="predicted", image_size=16)
    for workers in (1, 2):  # from workers the same line, not a remote traceback
        with pytest.raises(KorolError, match=message):
            evaluate(cfg, [100_000, 100_001], workers=workers, progress=False)


@pytest.mark.parametrize(("what", "message"), [
    ("std", "meta/stats/robot_state/std does not match its checksum"),
    ("episode end", "meta/episode_ends does not match its checksum"),
    ("attribute", "attributes do not match their checksum"),
])
def test_changed_store_metadata_is_refused(tmp_path: Path, what: str, message: str) -> None:
    import zarr

    demos = _demos(tmp_path / "demos")
    out = tmp_path / "s.zarr"
    _build(demos, out)
    if what == "attribute":
        meta = json.loads((out / "zarr.json").read_text())
        meta["attributes"]["build"]["depth_clip"] = 7.0
        (out / "zarr.json").write_text(json.dumps(meta))
    else:
        root = zarr.open_group(out, mode="r+")
        name = "meta/stats/robot_state/std" if what == "std" else "meta/episode_ends"
        values = root[name][:]
        values[0] = 1e38 if what == "std" else values[0] + 1
        root[name][:] = values
    with pytest.raises(KorolError, match=message):
        open_store(out)


def test_a_corrupt_data_chunk_is_named_when_read(tmp_path: Path) -> None:
    demos = _demos(tmp_path / "demos")
    out = tmp_path / "s.zarr"
    _build(demos, out)
    chunk = sorted(p for p in (out / "data" / "robot_state").rglob("*") if p.name != "zarr.json" and p.is_file())[0]
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: only the crc32c can tell
    chunk.write_bytes(bytes(data))
    with pytest.raises(KorolError, match="a chunk of data/robot_state is corrupt"):
        open_store(out).read("robot_state")


# --- NaN, infinity and out-of-range values are refused where they enter -----------------------------
def test_nan_in_an_episode_is_refused_at_write_and_at_build(tmp_path: Path) -> None:
    bad = _episode(0)
    bad.action[2, 0] = np.inf
    with pytest.raises(KorolError, match="action holds NaN or infinity \\(first at frame 2\\)"):
        write_episode(tmp_path / "x", bad)
    demos = _demos(tmp_path / "demos")
    path = episode_path(demos, 3)
    with np.load(path) as z:  # a file written elsewhere, with NaN in it
        arrays = {k: z[k] for k in z.files}
    arrays["robot_state"][4, 0] = np.nan
    np.savez_compressed(path, **arrays)
    with pytest.raises(KorolError, match="episode_000003.npz: episode 3: robot_state holds NaN"):
        _build(demos, tmp_path / "s.zarr")
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize(("override", "message"), [
    ("methods.korol.lr=.inf", "methods.korol.lr: Input should be a finite number"),
    ("build_dataset.depth_clip=.inf", "build_dataset.depth_clip: Input should be a finite number"),
    ("methods.korol.ridge=.nan", "methods.korol.ridge: Input should be a finite number"),
    ("methods.korol.epochs=true", "methods.korol.epochs: expected a number or a name, not a boolean"),
    ("build_dataset.chunk_frames=true", "build_dataset.chunk_frames: expected a number or a name, not a boolean"),
])
def test_infinite_and_boolean_params_are_refused(override: str, message: str) -> None:
    with pytest.raises(KorolError, match=message):
        p = load_params(REPO / "params.yaml", [override])
        resolve_variant(p, "korol")


@pytest.mark.parametrize("flags", [["--cases", "0"], ["--workers", "0"], ["--workers", "-1"]])
def test_out_of_range_flags_are_refused(flags: list[str]) -> None:
    result = CliRunner().invoke(app, ["evaluate", "--task", "door", "--method", "kodex", *flags, "--no-track",
                                      "--params", str(REPO / "params.yaml")])
    assert "expected 1 or more" in _one_line_error(result)


# --- workers ---------------------------------------------------------------------------------------------
@pytest.mark.sim
def test_an_error_in_a_worker_is_the_serial_runs_one_line(tmp_path: Path) -> None:
    lines = {}
    for workers in (1, 2):
        result = subprocess.run(
            [str(Path(sys.executable).parent / "korol-stage"), "generate-demos", "--task", "door", "--out",
             str(tmp_path / f"w{workers}"), "--no-track", "--params", str(REPO / "params.yaml"),
             "--set", f"generate_demos.workers={workers}", "--set", "generate_demos.num_demos=2",
             "--set", f"generate_demos.expert_dir={tmp_path / 'no-policies'}"],
            capture_output=True, text=True, cwd=REPO, env={**os.environ, "KOROL_TRACKING": "off"}, timeout=300)
        lines[workers] = [line for line in result.stderr.strip().splitlines() if line.startswith("error")]
        assert result.returncode == 2, result.stderr
        assert "Traceback" not in result.stderr and "BrokenProcessPool" not in result.stderr, result.stderr
    assert len(lines[2]) == 1 and lines[2] == lines[1]


_ORPHAN_SCRIPT = """
import os, sys, time
from korol.workers import WorkerPool, start_method

def nothing():
    pass

if __name__ == "__main__":
    if sys.argv[1] == "forkserver":  # a process that has rendered: its workers fork from a server
        from tests.test_fanout import make_a_gl_context
        make_a_gl_context()
    assert start_method() == sys.argv[1], start_method()
    with WorkerPool(2, nothing, ()) as pool:
        pids = {pool.submit(os.getpid).result() for _ in range(8)}
        pool.submit(time.sleep, 120)
        pool.submit(time.sleep, 120)
        print(" ".join(map(str, sorted(pids))), flush=True)
        time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("method", ["fork", pytest.param("forkserver", marks=pytest.mark.sim)])
def test_killing_the_parent_ends_its_workers(tmp_path: Path, method: str) -> None:
    """Workers forked by the parent get the kernel's death signal; a forkserver's workers (whose
    parent is the server) poll the parent's pid."""
    script = tmp_path / "parent.py"
    script.write_text(_ORPHAN_SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script), method], stdout=subprocess.PIPE, text=True, cwd=REPO,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    pids = [int(p) for p in parent.stdout.readline().split()]
    assert pids and all(_alive(p) for p in pids)
    parent.kill()  # SIGKILL: no cleanup code of the parent runs
    parent.wait()
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids)


# --- seeds -----------------------------------------------------------------------------------------------
def test_evaluation_refuses_the_models_demo_seeds_whatever_the_flags(tmp_path: Path, blob) -> None:
    out = tmp_path / "mean.pt"
    fit_variant(_params(), "mean-plan", blob, out)
    assert sorted(read_checkpoint(out, "", "")["demo_seeds"]) == list(range(8))
    cfg = EvalConfig(task="door", method="mean-plan", model=str(out), controller=None,
                     controller_state="predicted", image_size=16)
    with pytest.raises(KorolError, match="include 3 seeds of the demos .* set evaluate.first_seed >= 8"):
        evaluate(cfg, [5, 6, 7, 8, 9], progress=False)


def _forge_nan(src: Path, dst: Path, episode_of: str) -> tuple[int, int]:
    """Copy the store ``src`` to ``dst`` with a NaN in frame 3 of its first training or validation
    episode (a store a user brings, not one build-dataset wrote); return (episode, seed)."""
    import shutil

    import zarr

    shutil.copytree(src, dst)
    store = open_store(dst)
    episode = int((store.train_episodes if episode_of == "train" else store.val_episodes)[0])
    from korol.data.store import _seal

    root = zarr.open_group(str(dst), mode="r+")
    root["data/robot_state"][int(store.episode_starts[episode]) + 3, 0] = np.nan
    _seal(root, dst, {f"meta/{n}": root[f"meta/{n}"][:] for n in root["meta"].array_keys()})  # sealed anew
    return episode, int(store.episode_seeds[episode])


@pytest.mark.parametrize("episode_of", ["train", "val"])
@pytest.mark.parametrize("stage", [["train", "--method", "kodex", "--out", "{tmp}/m.pt"],
                                   ["train", "--method", "korol", "--out", "{tmp}/m.pt"],
                                   ["train-controller", "--out", "{tmp}/c.pt"]])
def test_a_store_with_nan_in_any_episode_is_one_line_naming_it(tmp_path: Path, blob, stage, episode_of) -> None:
    episode, seed = _forge_nan(blob.path, tmp_path / "nan.zarr", episode_of)
    result = CliRunner().invoke(app, [*(a.format(tmp=tmp_path) for a in stage), "--task", "door",
                                      "--dataset", str(tmp_path / "nan.zarr"), "--no-track",
                                      "--params", str(REPO / "params.yaml")])
    line = _one_line_error(result)
    assert f"data/robot_state holds a non-finite value at episode {episode} (seed {seed}), frame 3" in line
    assert not list(tmp_path.glob("*.pt"))


def test_an_array_the_store_lacks_is_named_not_called_corrupt(blob) -> None:
    with pytest.raises(KorolError, match=r"no array 'robot_sate' in this store \(it holds action, "):
        blob.read("robot_sate")


# --- failures of the machine: a read-only filesystem and a full disk, real ones ---------------------
@pytest.fixture
def small_fs(tmp_path: Path):
    """Mount a tmpfs under ``tmp_path`` (root only; skipped where the kernel refuses): return a
    function (name, size, read_only) -> its folder, unmounted after the test."""
    mounted: list[Path] = []

    def mount(name: str, size: str = "256k", read_only: bool = False) -> Path:
        folder = tmp_path / name
        folder.mkdir()
        options = f"size={size}" + (",ro" if read_only else "")
        result = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                                capture_output=True, text=True)
        if result.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({result.stderr.strip() or 'mount failed'})")
        mounted.append(folder)
        return folder

    yield mount
    for folder in reversed(mounted):
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def _stage(args: list[str]) -> str:
    """Run a stage that must fail; return its one error line (progress bars aside)."""
    track = [] if args[0] == "report" else ["--no-track"]
    result = CliRunner().invoke(app, [*args, *track, "--params", str(REPO / "params.yaml")])
    errors = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert result.exit_code == 2 and len(errors) == 1 and "Traceback" not in result.output, result.output
    return errors[0]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mounts a tmpfs")
def test_a_read_only_filesystem_is_one_line_before_any_work(tmp_path: Path, blob, small_fs) -> None:
    ro = small_fs("ro", read_only=True)
    demos = blob.path.parent / "demos"
    for args in (["train", "--task", "door", "--method", "mean-plan", "--dataset", str(blob.path), "--out", str(ro / "m.pt")],
                 ["build-dataset", "--task", "door", "--demos", str(demos), "--out", str(ro / "s.zarr")],
                 ["generate-demos", "--task", "door", "--out", str(ro / "demos")],
                 ["train-controller", "--task", "door", "--dataset", str(blob.path), "--out", str(ro / "c.pt")],
                 ["export-cam", "--task", "door", "--models", str(tmp_path / "models"), "--dataset", str(blob.path),
                  "--demos", str(demos), "--out", str(ro / "cam")],
                 ["report", "--metrics", str(REPO / "metrics"), "--out", str(ro / "reports"),
                  "--chart", str(ro / "success.png"), "--curves", str(tmp_path / "none"),
                  "--loss-chart", str(ro / "loss.png")]):
        line = _stage(args)
        assert "read-only file system" in line and "pass a path on a writable one" in line, (args[0], line)
    assert not any(ro.iterdir())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mounts a tmpfs")
def test_a_full_disk_is_one_line_and_leaves_nothing_behind(tmp_path: Path, blob, small_fs) -> None:
    full = small_fs("full", size="192k")
    demos = blob.path.parent / "demos"
    line = _stage(["build-dataset", "--task", "door", "--demos", str(demos), "--out", str(full / "s.zarr")])
    assert f"{full / 's.zarr'}: no space left on device; free space on that filesystem" in line, line
    assert not any(full.iterdir())
    line = _stage(["train", "--task", "door", "--method", "korol", "--dataset", str(blob.path), "--out", str(full / "m.pt"),
                   "--set", "methods.korol.epochs=1", "--set", "methods.korol.iterations_per_epoch=1",
                   "--set", "methods.korol.horizon=6", "--set", "methods.korol.batch_size=2"])
    assert "no space left on device" in line, line
    assert not any(full.iterdir()), sorted(p.name for p in full.iterdir())  # no model, no curves, no latest.pt


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mounts a tmpfs")
def test_generate_demos_on_a_full_disk_is_one_line_and_keeps_no_partial_episode(small_fs, dapg_dir: Path) -> None:
    full = small_fs("full", size="16k")  # the manifest fits, a 16-px door episode does not
    line = _stage(["generate-demos", "--task", "door", "--out", str(full / "demos"),
                   "--set", "generate_demos.num_demos=1", "--set", "generate_demos.image_size=16",
                   "--set", "generate_demos.workers=1", "--set", "generate_demos.distribution=env",
                   "--set", f"generate_demos.expert_dir={dapg_dir}"])
    assert f"{full / 'demos'}" in line and "no space left on device" in line, line
    left = sorted(p.name for p in (full / "demos").iterdir()) if (full / "demos").exists() else []
    assert not [name for name in left if name.startswith("episode_")], left  # no half-written episode


def test_a_second_writer_of_the_same_model_is_refused_and_temporaries_are_per_process(tmp_path: Path, blob) -> None:
    from korol.atomic import atomic_file, output_lock

    out = tmp_path / "m.pt"
    holder = subprocess.Popen(  # another process training into m.pt: it holds the lock
        [sys.executable, "-c", "import sys, time; from korol.atomic import output_lock\n"
         f"with output_lock({str(out)!r}):\n    print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert holder.stdout.readline().strip() == "held"
        line = _stage(["train", "--task", "door", "--method", "mean-plan", "--dataset", str(blob.path), "--out", str(out)])
        assert f"another korol process (pid {holder.pid}) is writing it; wait for it" in line
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()
    with output_lock(out):  # the killed holder's lock is stale: taken over
        with atomic_file(out) as tmp:
            assert tmp.name == f"m.pt.tmp-{os.getpid()}"
            tmp.write_bytes(b"x")
    assert out.read_bytes() == b"x" and not (tmp_path / ".m.pt.lock").exists()


# --- tracking never costs the outputs --------------------------------------------------------------
def _tracked_stage(args: list[str], env: dict[str, str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``korol-stage`` with tracking on (a process of its own: the env and working folder are
    the user's), params from the repo."""
    return subprocess.run([str(Path(sys.executable).parent / "korol-stage"), *args, "--params", str(REPO / "params.yaml")],
                          capture_output=True, text=True, cwd=cwd or REPO, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(REPO), **env})


def _one_error(result: subprocess.CompletedProcess) -> str:
    errors = [line for line in result.stderr.splitlines() + result.stdout.splitlines() if line.startswith("error: ")]
    assert result.returncode == 2 and len(errors) == 1 and "Traceback" not in result.stderr, result.stderr
    return errors[0]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mounts a tmpfs")
def test_a_broken_tracking_store_is_one_line_before_any_work(tmp_path: Path, blob, small_fs) -> None:
    train = ["train", "--task", "door", "--method", "mean-plan", "--dataset", str(blob.path),
             "--out", str(tmp_path / "m.pt"), "--metrics", str(tmp_path / "m.json")]
    notes = tmp_path / "notes.db"
    notes.write_text("my notes, not a database\n")
    before = notes.read_bytes()
    line = _one_error(_tracked_stage(train, {"KOROL_TRACKING": "on", "MLFLOW_TRACKING_URI": f"sqlite:///{notes}"}))
    assert f"MLFLOW_TRACKING_URI=sqlite:///{notes}: {notes} is not an SQLite database" in line, line
    assert "KOROL_TRACKING=off" in line and notes.read_bytes() == before

    ro = small_fs("ro", read_only=True)
    line = _one_error(_tracked_stage(train, {"KOROL_TRACKING": "on", "MLFLOW_TRACKING_URI": f"sqlite:///{ro}/mlflow.db"}))
    assert "not writable (cannot create files in" in line and "Read-only file system" in line, line

    line = _one_error(_tracked_stage(train, {"KOROL_TRACKING": "on", "MLFLOW_TRACKING_URI": f"file://{tmp_path}/mlruns",
                                             "MLFLOW_ALLOW_FILE_STORE": ""}))
    assert "MLflow refuses file stores" in line and "MLFLOW_ALLOW_FILE_STORE=true" in line, line

    # a tracking server that is not there: MLflow's retries bounded (2 of 15 s at most, not 7 of 120)
    line = _one_error(_tracked_stage(train, {"KOROL_TRACKING": "on", "MLFLOW_TRACKING_URI": "http://127.0.0.1:9"}))
    assert line.startswith("error: MLFLOW_TRACKING_URI=http://127.0.0.1:9: cannot start a run") and "KOROL_TRACKING=off" in line

    # spooling from a folder that cannot be written fails before the work, not after it
    line = _one_error(_tracked_stage(train, {"KOROL_TRACKING": "spool"}, cwd=ro))
    assert "cannot spool to mlruns/.spool" in line and "Read-only file system" in line, line
    assert not (tmp_path / "m.pt").exists() and not (tmp_path / "m.json").exists() and not any(ro.iterdir())

    # and a store that works takes the run
    result = _tracked_stage(train, {"KOROL_TRACKING": "on", "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path}/ok.db"})
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "m.pt").is_file() and (tmp_path / "m.json").is_file()
