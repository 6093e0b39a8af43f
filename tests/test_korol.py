"""KOROL: the harmonic embedding, encoder input paths, learning on a synthetic task, and resume."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from korol.config import load_params
from korol.data.store import open_store
from korol.models.encoder import HarmonicEmbedding, ObjectEncoder
from korol.methods import Observation, load_agent, make_run, resolve_variant
from korol.errors import KorolError
from korol.methods.korol.train import KorolTrainee, KorolTrainer, train_korol
from tests.synthetic import blob_image, make_blob_store


def test_harmonic_embedding_matches_its_formula() -> None:
    x = torch.tensor([[0.3, -1.2, 2.0]])
    out = HarmonicEmbedding(2)(x)[0]
    assert out.shape == (15,)
    expected = [math.sin(v * f) for v in (0.3, -1.2, 2.0) for f in (1, 2)]
    expected += [math.cos(v * f) for v in (0.3, -1.2, 2.0) for f in (1, 2)]
    expected += [0.3, -1.2, 2.0]
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-6)


@pytest.mark.parametrize(("channels", "goal_dim"), [(4, 0), (8, 0), (8, 3)])
def test_encoder_input_paths(channels: int, goal_dim: int) -> None:
    enc = ObjectEncoder(channels, feature_size=8, image_size=32, goal_dim=goal_dim).eval()
    image = torch.rand(2, channels, 32, 32)
    goal = torch.rand(2, goal_dim) if goal_dim else None
    assert enc(image, goal).shape == (2, 8)
    assert enc.feature_map(image).shape == (2, 512, 1, 1)
    assert enc.head[0].in_features == 512 + (15 if goal_dim else 0)
    if goal_dim:  # the goal changes the feature
        assert not torch.allclose(enc(image, goal), enc(image, goal + 1))


def _params(tmp: Path, *extra: str):
    repo = Path(__file__).resolve().parents[1]
    return load_params(repo / "params.yaml", [
        "methods.korol.horizon=8", "methods.korol.encoder.channels=rgbd+dct", "methods.korol.lr=1.0e-3", "methods.korol.batch_size=8",
        "methods.korol.iterations_per_epoch=4", *extra])


@pytest.fixture(scope="module")
def blob_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("blob")
    return open_store(make_blob_store(root, episodes=12, steps=16, size=16))


@pytest.mark.slow
def test_training_beats_k_fitted_on_the_frozen_random_encoder(blob_store, tmp_path: Path) -> None:
    params = _params(tmp_path, "methods.korol.epochs=12", "methods.korol.refit_every=4")
    metrics = train_korol(blob_store, make_run(params, "korol", tmp_path / "k.pt")[1])
    # epoch 0 is the frozen random encoder with K fitted on its features
    assert metrics["final_val_loss"] < 0.5 * metrics["initial_val_loss"], metrics


def test_resume_after_a_kill_ends_with_the_same_weights(blob_store, tmp_path: Path) -> None:
    params = _params(tmp_path, "methods.korol.epochs=2", "methods.korol.refit_every=1")
    train_korol(blob_store, make_run(params, "korol", tmp_path / "a.pt")[1], checkpoint_dir=tmp_path / "a")
    # "killed" after epoch 1: latest.pt holds epoch 1; the rerun resumes from it
    assert train_korol(blob_store, make_run(params, "korol", tmp_path / "b.pt")[1], checkpoint_dir=tmp_path / "b",
                       stop_after=1) == {}
    assert torch.load(tmp_path / "b" / "latest.pt", weights_only=True)["state"]["epoch"] == 1
    train_korol(blob_store, make_run(params, "korol", tmp_path / "b.pt")[1], checkpoint_dir=tmp_path / "b")
    a = torch.load(tmp_path / "a.pt", weights_only=True)
    b = torch.load(tmp_path / "b.pt", weights_only=True)
    assert torch.equal(a["K"], b["K"])
    for key, value in a["encoder"].items():
        assert torch.equal(value, b["encoder"][key]), key


@pytest.mark.parametrize(("every_s", "written"), [(0.0, [1, 2, 3]), (1e9, [3])])
def test_latest_is_written_every_interval_and_after_the_last_epoch(blob_store, tmp_path: Path, monkeypatch,
                                                                    every_s: float, written: list[int]) -> None:
    import korol.training.loop as training

    epochs: list[int] = []
    save = training.save_checkpoint

    def spy(path, payload):
        if Path(path).name == "latest.pt":
            epochs.append(payload["state"]["epoch"])
        save(path, payload)

    monkeypatch.setattr(training, "CHECKPOINT_EVERY_S", every_s)
    monkeypatch.setattr(training, "save_checkpoint", spy)
    params = _params(tmp_path, "methods.korol.epochs=3", "methods.korol.refit_every=0",
                     "methods.korol.iterations_per_epoch=1")
    train_korol(blob_store, make_run(params, "korol", tmp_path / "k.pt")[1], checkpoint_dir=tmp_path / "c")
    assert epochs == written


def test_planner_reads_a_live_frame_like_a_stored_one(blob_store, tmp_path: Path) -> None:
    from korol.data.dct import model_input
    from korol.tasks import get_task

    params = _params(tmp_path, "methods.korol.epochs=1", "methods.korol.refit_every=0")
    train_korol(blob_store, make_run(params, "korol", tmp_path / "k.pt")[1])
    from korol.data.store import rgbd_from_render

    planner = load_agent(tmp_path / "k.pt", "korol", get_task("door"))
    g = blob_store.episode(0, "object_state")[0].astype(np.float64)
    # episode 0's scene, rendered live (depth in metres, not yet rounded), as the runner observes it
    rgb, depth_mm = blob_image(g, 16)
    live = rgbd_from_render(rgb, depth_mm.astype(np.float64) / 1000.0 + 1e-5, planner.image.depth_clip)
    now = Observation(robot_state=blob_store.episode(0, "robot_state")[0].astype(np.float64), rgbd=live,
                      goal=np.zeros(0))

    stored = model_input(blob_store.episode(0, "rgbd")[:1], blob_store.episode(0, "dct")[:1])
    with torch.no_grad():
        expected = planner.encoder(torch.from_numpy(stored))[0].double().numpy()
    np.testing.assert_array_equal(planner.feature(now), expected)
    plan = planner.act([now], 5)
    assert plan.shape == (6, 2) and np.all(np.isfinite(plan))


@pytest.mark.parametrize("fraction", [0.0, 0.5])
def test_first_frame_fraction_sets_how_many_windows_start_at_t0(blob_store, tmp_path: Path,
                                                                fraction: float) -> None:
    from korol.methods.korol.train import KorolTrainer

    cfg = resolve_variant(_params(tmp_path, f"methods.korol.first_frame_fraction={fraction}"), "korol").settings
    trainer = KorolTrainer(blob_store, cfg, seed=0)
    trainer.refit_operator()
    seen = []
    loss = trainer.window_loss
    trainer.window_loss = lambda windows: seen.append(windows.copy()) or loss(windows)  # record, then run
    trainer.train_epoch()
    assert len(seen) == cfg.iterations_per_epoch
    starts = np.stack([w[:, 1] for w in seen])  # (iterations, batch) t0 of every window
    n_first = int(round(fraction * cfg.batch_size))
    assert np.all(starts[:, :n_first] == 0)
    assert np.any(starts[:, n_first:] > 0)  # the rest are drawn from all windows


@pytest.mark.parametrize("select", ["best", "last"])
def test_the_saved_model_is_the_selected_epochs(blob_store, tmp_path: Path, select: str) -> None:
    from korol.methods.korol.train import KorolTrainer

    params = _params(tmp_path, "methods.korol.epochs=3", "methods.korol.refit_every=1", f"methods.korol.select={select}",
                     "methods.korol.validate_every=1")
    metrics = train_korol(blob_store, make_run(params, "korol", tmp_path / "k.pt", curves=tmp_path / "h.csv")[1])
    history = np.genfromtxt(tmp_path / "h.csv", delimiter=",", names=True)
    want = int(np.argmin(history["val_plan_rms"])) if select == "best" else 3
    assert metrics["selected_epoch"] == want
    saved = torch.load(tmp_path / "k.pt", weights_only=True)
    assert saved["selected_epoch"] == want and saved["epochs"] == 3
    # the saved (f_theta, K) reproduce the selected epoch's val_plan_rms
    trainer = KorolTrainer(blob_store, resolve_variant(params, "korol").settings, seed=1)
    trainer.encoder.load_state_dict(saved["encoder"])
    trainer.K = saved["K"].float()
    assert trainer.plan_rms(blob_store.val_episodes) == pytest.approx(history["val_plan_rms"][want], rel=1e-6)


def test_the_best_snapshot_is_a_copy_kept_until_beaten(blob_store, tmp_path: Path) -> None:
    from korol.methods.korol.train import KorolTrainer

    trainer = KorolTrainer(blob_store, resolve_variant(_params(tmp_path, "methods.korol.select=best"), "korol").settings, seed=0)
    trainer.refit_operator()
    trainer.consider_best(0.5)
    kept = {k: v.clone() for k, v in trainer.encoder.state_dict().items()}
    with torch.no_grad():  # the encoder trains on; a worse epoch must not replace the snapshot
        for p in trainer.encoder.parameters():
            p.add_(1.0)
    trainer.epoch = 1
    trainer.consider_best(0.7)
    assert trainer.best["epoch"] == 0
    for key, value in kept.items():
        assert torch.equal(trainer.best["encoder"][key], value), key
    trainer.epoch = 2
    trainer.consider_best(0.4)
    assert trainer.best["epoch"] == 2 and trainer.best["val_plan_rms"] == 0.4
    assert not torch.equal(trainer.best["encoder"]["head.0.weight"], kept["head.0.weight"])


def test_loss_weights_equalise_the_state_dimensions() -> None:
    from korol.methods.korol.train import loss_weights

    std = np.array([0.1, 1.0, 1e-4])  # metres, radians, ~constant
    np.testing.assert_array_equal(loss_weights(std, "none"), np.ones(3))
    w = loss_weights(std, "std")
    assert w.mean() == pytest.approx(1.0)
    assert w[0] * std[0] == pytest.approx(w[1] * std[1])  # each weighted dim varies alike
    assert w[2] == pytest.approx(w[1] / 0.05)  # the near-constant one floored at 5% of the largest std


@pytest.mark.parametrize("kind", ["none", "std"])
def test_the_rollout_loss_is_the_weighted_l1(blob_store, tmp_path: Path, kind: str) -> None:
    from korol.koopman import lift, rollout, unlift
    from korol.methods.korol.train import KorolTrainer

    trainer = KorolTrainer(blob_store, resolve_variant(_params(tmp_path, f"methods.korol.loss_weights={kind}"), "korol").settings, seed=0)
    trainer.refit_operator()
    windows = trainer.schedule.windows[:4]
    with torch.no_grad():
        got = trainer.window_loss(windows).item()
        t0 = trainer.frames.starts[windows[:, 0]] + windows[:, 1]
        x = trainer.frames.robot[t0[:, None] + np.arange(trainer.horizon + 1)]
        o = trainer.encoder(trainer.frames.images(t0), None).double().numpy()
    z = rollout(trainer.K.double().numpy(), lift(x[:, 0].astype(np.float64), o), trainer.horizon)
    err = np.abs(unlift(z, trainer.n)[:, 1:] - x[:, 1:]) * trainer.loss_weights.numpy()
    assert got == pytest.approx(err.sum(axis=(1, 2)).mean(), rel=1e-4)
    if kind == "std":  # the weights are the training frames' stds, as the store keeps them
        from korol.methods.korol.train import loss_weights

        robot = np.concatenate([blob_store.episode(e, "robot_state") for e in blob_store.train_episodes])
        np.testing.assert_allclose(trainer.loss_weights.numpy(), loss_weights(robot.std(axis=0), "std"), rtol=1e-4)
        assert not np.allclose(trainer.loss_weights.numpy(), 1.0)


@pytest.mark.parametrize(("size", "stages", "shape"), [(64, 4, (512, 1, 1)), (64, 3, (256, 4, 4)), (128, 3, (256, 8, 8))])
def test_the_reference_backbone_shrinks_each_later_stage_4x(size: int, stages: int, shape: tuple) -> None:
    """KOROL's own network: stride-1 stem and pool (H - 2), then each stride-2 stage /4 per side."""
    enc = ObjectEncoder(4, 8, size, 0, "reference", stages=stages, head="linear").eval()
    image = torch.rand(2, 4, size, size)
    assert enc.feature_map(image).shape == (2, *shape)
    assert enc(image).shape == (2, 8) and len(enc.head) == 1  # one linear layer: the CAM is exact
    stem_out = enc.stem(image)
    assert stem_out.shape[-1] == size - 2
    block = enc.stages[1][0]  # the first downsampling block: both convs stride 2
    assert block.conv1.stride == block.conv2.stride == (2, 2)


def test_group_norm_computes_the_same_function_in_train_and_eval_mode() -> None:
    image = torch.rand(3, 4, 32, 32)
    for norm, same in (("group", True), ("batch", False)):
        torch.manual_seed(0)
        enc = ObjectEncoder(4, 8, 32, 0, "resnet18", norm=norm)
        with torch.no_grad():
            train_out = enc.train()(image)
            eval_out = enc.eval()(image)
        assert torch.allclose(train_out, eval_out, atol=1e-5) == same, norm


def test_a_bfloat16_encoder_computes_the_float32_function_to_bf16_precision(tmp_path: Path) -> None:
    """The same weights under bf16 autocast give float32 features within bf16's rounding; the
    precision is part of the checkpoint's encoder config, so a loaded model runs as it trained."""
    image = torch.rand(4, 4, 32, 32)
    torch.manual_seed(0)
    full = ObjectEncoder(4, 8, 32, 0, "resnet18").eval()
    half = ObjectEncoder(4, 8, 32, 0, "resnet18", precision="bfloat16").eval()
    half.load_state_dict(full.state_dict())
    with torch.no_grad():
        a, b = full(image), half(image)
        maps = full.feature_map(image), half.feature_map(image)
    assert b.dtype == torch.float32 and maps[1].dtype == torch.float32 and maps[1].is_contiguous()
    assert not torch.equal(a, b)  # it did run in bf16
    assert torch.allclose(a, b, rtol=0.05, atol=0.05 * a.abs().max().item())
    rebuilt = ObjectEncoder(**half.config)
    assert rebuilt.bf16 and half.config["precision"] == "bfloat16"
    older = {k: v for k, v in full.config.items() if k != "precision"}  # a checkpoint from before the key
    assert not ObjectEncoder(**older).bf16
    with pytest.raises(Exception, match="precision float32 or bfloat16"):
        ObjectEncoder(4, 8, 32, precision="float16")


def test_spatial_soft_argmax_returns_the_position_of_a_peak() -> None:
    """Known answer: a map that peaks at one cell puts its keypoint at that cell's centre, and the
    depth under it; a flat map puts it at the centre of the image."""
    from korol.models.encoder import SpatialSoftArgmax

    head = SpatialSoftArgmax(1, 1, 8, 8)
    with torch.no_grad():
        head.proj.weight.fill_(1.0)
        head.proj.bias.zero_()
        head.log_temperature.fill_(-5.0)  # T = e^-5: the softmax is all but an argmax
    for row, col in ((0, 0), (2, 5), (7, 3)):
        fmap = torch.zeros(1, 1, 8, 8)
        fmap[0, 0, row, col] = 1.0
        depth = torch.arange(64, dtype=torch.float32).reshape(1, 1, 8, 8)
        x, y, d = head(fmap, depth)[0, 0].tolist()
        assert (x, y) == pytest.approx(((col + 0.5) / 4 - 1, (row + 0.5) / 4 - 1), abs=1e-4)
        assert d == pytest.approx(row * 8 + col, abs=1e-2)
    assert head(torch.zeros(1, 1, 8, 8))[0, 0].tolist() == pytest.approx([0.0, 0.0], abs=1e-6)


def test_a_keypoint_encoder_keeps_an_8x8_map_at_64_px_and_reads_points() -> None:
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 8, 64, 3, "resnet18", stages=2, pool="keypoints", keypoints=16,
                        keypoint_depth=True, norm="group").eval()
    image = torch.rand(2, 4, 64, 64)
    fmap = enc.feature_map(image)
    assert fmap.shape == (2, 128, 8, 8)
    points = enc.pool(fmap, image)
    assert points.shape == (2, 16 * 3) and points.reshape(2, 16, 3)[..., :2].abs().max() <= 1
    assert enc(image, torch.zeros(2, 3)).shape == (2, 8)
    assert enc.config["pool"] == "keypoints" and ObjectEncoder(**enc.config).keypoints is not None
    assert "pool" not in ObjectEncoder(4, 8, 64).config  # average pooling's config is as it was


def test_keypoints_follow_an_object_that_moves() -> None:
    """A bright square moved across black frames moves the soft-argmax of an untrained keypoint
    encoder's soft-argmax with it in x, nearly linearly (what the Koopman lift needs of a feature)."""
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 8, 64, 0, "resnet18", stages=2, pool="keypoints", keypoints=4, norm="group").eval()
    with torch.no_grad():
        enc.keypoints.log_temperature.fill_(-3.0)
    xs, lefts = [], list(range(4, 48, 4))
    for left in lefts:
        image = torch.zeros(1, 4, 64, 64)
        image[:, :3, 24:40, left:left + 12] = 1.0
        with torch.no_grad():
            xs.append(enc.pool(enc.feature_map(image), image).reshape(4, 2)[:, 0].mean().item())
    assert np.corrcoef(lefts, xs)[0, 1] > 0.95 and xs[-1] - xs[0] > 0.5, xs


def test_random_shift_is_a_crop_of_the_edge_padded_frame_within_the_pad() -> None:
    """Known answer: every shifted image is the H x W window at some offset in [0, 2 pad] of its
    edge-padded original, the offsets vary over a batch, and pad 0 is the identity."""
    from korol.models.encoder import random_shift

    gen = torch.Generator().manual_seed(0)
    image = torch.rand(32, 4, 16, 16, generator=gen)
    assert torch.equal(random_shift(image, 0), image)
    out = random_shift(image, 3, generator=gen)
    padded = torch.nn.functional.pad(image, (3, 3, 3, 3), mode="replicate")
    offsets = set()
    for b in range(32):
        found = [(dy, dx) for dy in range(7) for dx in range(7)
                 if torch.equal(out[b], padded[b, :, dy:dy + 16, dx:dx + 16])]
        assert found, b
        offsets.add(found[0])
    assert len(offsets) > 10


def test_a_shifting_encoder_shifts_in_training_only_and_coords_reach_the_stem() -> None:
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 8, 32, 0, "resnet18", stages=2, norm="group", coords=True, shift=4)
    assert enc.stem[0].in_channels == 6  # RGB-D and the two coordinate channels
    assert enc.config["coords"] is True and enc.config["shift"] == 4
    rebuilt = ObjectEncoder(**enc.config)
    rebuilt.load_state_dict(enc.state_dict())
    image = torch.rand(4, 4, 32, 32)
    enc.eval()
    with torch.no_grad():
        assert torch.equal(enc(image), enc(image)) and torch.allclose(rebuilt.eval()(image), enc(image))
        enc.train()
        assert not torch.allclose(enc(image), enc(image))  # two draws of the shift
    # the defaults record nothing new: checkpoints of the other encoders keep their config
    assert "coords" not in ObjectEncoder(4, 8, 32).config and "shift" not in ObjectEncoder(4, 8, 32).config


def test_epoch_snapshots_are_the_model_as_it_was_after_that_epoch(blob_store, tmp_path: Path) -> None:
    """train --snapshot N: the snapshot of the last epoch is the saved model itself (select last),
    an earlier one is the same model as a run that stopped there, and each loads as an agent."""
    from typer.testing import CliRunner

    from korol.methods.korol.train import snapshot_path
    from stages.cli import app

    params = _params(tmp_path, "methods.korol.epochs=2", "methods.korol.refit_every=1")
    _, run = make_run(params, "korol", tmp_path / "k.pt")
    run.snapshots = {n: snapshot_path(run.out, n) for n in (1, 2)}
    train_korol(blob_store, run)
    final, first, last = (torch.load(p, weights_only=True) for p in (tmp_path / "k.pt", *run.snapshots.values()))
    assert run.snapshots[1].name == "k.epoch-1.pt" and first["epochs"] == 1 and last["epochs"] == 2
    assert torch.equal(final["K"], last["K"]) and not torch.equal(final["K"], first["K"])
    short = _params(tmp_path, "methods.korol.epochs=1", "methods.korol.refit_every=1")
    train_korol(blob_store, make_run(short, "korol", tmp_path / "one.pt")[1])
    one = torch.load(tmp_path / "one.pt", weights_only=True)
    assert torch.equal(one["K"], first["K"])  # a 2-epoch run's snapshot after epoch 1 = the 1-epoch run
    from korol.tasks import get_task

    load_agent(run.snapshots[1], "korol", get_task("door"))
    repo = Path(__file__).resolve().parents[1]
    result = CliRunner().invoke(app, ["train", "--task", "door", "--method", "kodex", "--snapshot", "50",
                                      "--params", str(repo / "params.yaml"), "--no-track"])
    assert result.exit_code == 2 and "only KOROL variants save epoch snapshots" in result.output


def test_k_learned_end_to_end_moves_k_from_its_fit_and_from_the_identity(blob_store, tmp_path: Path) -> None:
    """k_update gradient: K is trained by the rollout loss (here without refits), from the
    least-squares fit or from the identity; with k_update refit and no refit K stays the fit."""
    from korol.koopman import lifted_dim

    def trained(*extra: str) -> tuple[torch.Tensor, KorolTrainer]:
        params = _params(tmp_path, "methods.korol.epochs=2", "methods.korol.refit_every=0", *extra)
        trainer = KorolTrainer(blob_store, resolve_variant(params, "korol").settings, seed=0)
        trainee = KorolTrainee(trainer, make_run(params, "korol", tmp_path / "k.pt")[1], blob_store, "korol", None)
        trainee.begin()
        start = trainer.K.detach().clone()
        for epoch in (1, 2):
            trainee.train_epoch(epoch)
        return start, trainer

    start, fixed = trained()
    assert torch.equal(start, fixed.K)
    start, learned = trained("+methods.korol.k_update=gradient", "+methods.korol.k_lr=1.0e-3")
    assert torch.allclose(start, fixed.K)  # the same first fit ...
    change = (learned.K.detach() - start).abs().max().item()
    assert 0 < change and torch.isfinite(learned.K).all()  # ... then moved by the loss
    start, identity = trained("+methods.korol.k_update=gradient", "+methods.korol.k_init=identity")
    p = lifted_dim(identity.n, identity.encoder.config["feature_size"])
    assert torch.equal(start, torch.eye(p)) and not torch.equal(identity.K.detach(), torch.eye(p))


def test_k_init_identity_needs_a_learned_k(tmp_path: Path) -> None:
    from korol.config import ConfigError

    with pytest.raises((ConfigError, KorolError), match="k_update: gradient"):
        resolve_variant(_params(tmp_path, "+methods.korol.k_init=identity"), "korol").settings
