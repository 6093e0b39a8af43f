"""The reference's KOROL schedule (korol.methods.korol.schedule): steps, learning rates and refits of
every task preset against the formulas of ../shared/notes/baselines.md, its window draws, its
loss against a loop written as the reference's script is, and the trainer following it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from korol.config import load_params
from korol.data.store import open_store
from korol.methods import make_run, resolve_variant
from korol.methods.korol.train import KorolTrainer, train_korol
from korol.methods.korol.schedule import Schedule
from tests.synthetic import make_blob_store

REPO = Path(__file__).resolve().parents[1]

# hychen-naza/KOROL Korol/<Task>_optimal_feature_training.py at 200 demos: (epochs, passes,
# demo length, decay period in epochs, refit period M); an epoch is ceil(200 / 8) = 25 batches
# per pass, K is refitted after the 0-based epochs e > 0 with e % M == 0, lr = 1e-4 * 0.9 ** (e // period)
REFERENCE = {"door": (201, 1, 70, 10, 50), "tool": (251, 1, 100, 10, 50), "relocation": (501, 1, 100, 10, 50),
             "reorientation": (16, 10, 100, 1, 5)}
STEPS = {"door": 5025, "tool": 6275, "relocation": 12525, "reorientation": 4000}  # the notes' table


@pytest.mark.parametrize("task", sorted(REFERENCE))
def test_reference_presets_follow_the_reference_scripts(task: str) -> None:
    epochs, passes, length, period, every = REFERENCE[task]
    cfg = resolve_variant(load_params(REPO / "params.yaml"), "korol-reference", task).settings
    schedule = Schedule(cfg, np.arange(1, 201) * length, np.arange(200), 40)
    assert (cfg.epochs, cfg.passes) == (epochs, passes)
    assert schedule.total_steps() == epochs * passes * 25 == STEPS[task]
    assert schedule.refits() == [e + 1 for e in range(epochs) if e > 0 and e % every == 0]
    for e in (0, 1, period - 1, period, 3 * period + 1, epochs - 1):
        assert schedule.lr(e) == pytest.approx(1e-4 * 0.9 ** (e // period), rel=1e-12)
    assert cfg.optimiser_per_epoch and cfg.sampling == "demos" and cfg.ridge == 0
    assert cfg.first_frame_fraction == 0 and cfg.loss == "reference" and cfg.loss_weights == "none"
    # the inputs: door RGB-D + DCT with the object-feature term every 10 steps, the others RGB-D
    assert cfg.encoder.channels == ("rgbd+dct" if task == "door" else "rgbd")
    assert cfg.feature_loss_every == (10 if task == "door" else 0)


def test_a_pass_draws_one_window_per_demo_as_randint_does() -> None:
    cfg = resolve_variant(load_params(REPO / "params.yaml"), "korol-reference", "door").settings
    lengths = np.array([70, 60, 45, 70, 52, 70, 70, 66, 70, 58])
    schedule = Schedule(cfg, np.cumsum(lengths), np.arange(10), 40)
    rng = np.random.default_rng(0)
    seen = {e: set() for e in range(10)}
    for _ in range(300):
        batches = list(schedule.epoch_batches(rng))
        assert [len(b) for b in batches] == [8, 2]  # ceil(10 / 8) steps, the last one smaller
        rows = np.concatenate(batches)
        assert sorted(rows[:, 0]) == list(range(10))  # every demo once a pass
        for e, t0 in rows:
            seen[e].add(int(t0))
    for e, length in enumerate(lengths):  # random.randint(0, len - N - 2): both ends, nothing past
        assert seen[e] == set(range(length - 40 - 1)), e


@pytest.fixture(scope="module")
def blob_store(tmp_path_factory):
    return open_store(make_blob_store(tmp_path_factory.mktemp("blob"), episodes=12, steps=16, size=16))


def _reference(*extra: str):
    return load_params(REPO / "params.yaml", [
        "methods.korol-reference.horizon=8", "methods.korol-reference.encoder.channels=rgbd+dct", *extra])


@pytest.mark.parametrize("train_mode", [False, True])
def test_the_reference_loss_is_the_scripts_loop(blob_store, train_mode: bool) -> None:
    """Door's script: per window, encode frames t0, t0 + k, ... in one forward pass, roll out,
    L1 (mean over dims) of the hand at every step plus of K's object part at steps k, 2k, ...
    against those features, summed over steps and windows, times 0.05."""
    from korol.koopman import lift, object_slice

    cfg = resolve_variant(_reference("methods.korol-reference.feature_loss_every=4"), "korol-reference").settings
    trainer = KorolTrainer(blob_store, cfg, seed=0)
    trainer.refit_operator()
    trainer.K = 0.9 * trainer.K  # errors well above float32 rounding (the fit is nearly exact here)
    windows = next(trainer.schedule.epoch_batches(np.random.default_rng(1)))
    trainer.encoder.train(train_mode)
    state = {k: v.clone() for k, v in trainer.encoder.state_dict().items()}
    got = trainer.window_loss(windows)
    trainer.encoder.load_state_dict(state)  # the same BatchNorm running stats for the loop
    l1 = torch.nn.L1Loss()
    K, n = trainer.K, trainer.n
    expected = 0.0
    for e, t in windows:
        t0 = int(trainer.frames.starts[e] + t)
        frames = np.array([t0, t0 + 4, t0 + 8])
        feats = trainer.encoder(trainer.frames.images(frames), None)
        z = lift(torch.from_numpy(trainer.frames.robot[t0]), feats[0])
        m = feats.shape[1]
        for i in range(8):
            z = K @ z
            expected = expected + l1(z[:n], torch.from_numpy(trainer.frames.robot[t0 + i + 1]))
            if (i + 1) % 4 == 0:
                expected = expected + l1(z[object_slice(n, m)], feats[(i + 1) // 4])
    assert got.item() == pytest.approx(0.05 * expected.item(), rel=1e-5)


def test_the_trainer_follows_the_schedule(blob_store, tmp_path: Path) -> None:
    from torch.optim.optimizer import register_optimizer_step_post_hook

    params = _reference("methods.korol-reference.epochs=5", "methods.korol-reference.refit_every=2",
                        "methods.korol-reference.lr_decay_every=2", "methods.korol-reference.lr_decay=0.5",
                        "methods.korol-reference.passes=2", "methods.korol-reference.batch_size=3")
    steps = []
    handle = register_optimizer_step_post_hook(lambda opt, *_: steps.append(opt))  # keeps each alive
    try:
        _, run = make_run(params, "korol-reference", tmp_path / "k.pt", curves=tmp_path / "h.csv")
        metrics = train_korol(blob_store, run)
    finally:
        handle.remove()
    schedule = Schedule(run.settings, blob_store.episode_ends, blob_store.train_episodes, 8)
    train = len(blob_store.train_episodes)
    assert len(steps) == schedule.total_steps() == 5 * 2 * -(-train // 3)
    assert len({id(opt) for opt in steps}) == 5  # one Adam per epoch
    import csv

    rows = list(csv.DictReader(open(tmp_path / "h.csv")))
    assert [float(r["lr"]) for r in rows[1:]] == pytest.approx([1e-4 * 0.5 ** (e // 2) for e in range(5)])
    assert [int(r["epoch"]) for r in rows if float(r["refit"])] == [0, 3, 5]  # before, after e = 2 and 4
    assert metrics["refits"] == 3 and metrics["epochs"] == 5


def test_per_task_settings_name_known_tasks_and_valid_keys() -> None:
    from korol.config import ConfigError
    from korol.tasks import list_tasks

    params = load_params(REPO / "params.yaml", ["methods.korol-reference.per_task.dor.epochs=3"])
    with pytest.raises(ConfigError, match=r"methods\.korol-reference\.per_task\.dor: unknown task"):
        resolve_variant(params, "korol-reference", known_tasks=list_tasks())
    params = load_params(REPO / "params.yaml", ["methods.korol-reference.per_task.tool.epoks=3"])
    with pytest.raises(ConfigError, match=r"per_task\.tool\.epoks: unknown key \(did you mean epochs\?\)"):
        resolve_variant(params, "korol-reference", "door")
