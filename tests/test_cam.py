"""CAMs of the object features: the linearisation against brute force and classic CAM, where the
peak lands when only one region can drive a feature, and the export-cam command end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image, ImageSequence
from torch import nn
from typer.testing import CliRunner

from korol.checkpoint import save_checkpoint
from korol.config import load_params
from korol.data.store import open_store
from korol.models.encoder import ObjectEncoder
from korol.methods import fit_variant, make_run
from korol.methods.korol.train import train_korol
from korol.viz.cam import (
    centroid, combine_cams, draw_keypoints, episode_keypoints, export_episode_cam, head_jacobian, linearised_cam,
    render_episode, upsample,
)
from stages.cli import app
from stages.common import EXIT_BAD_INPUT
from tests.synthetic import make_blob_store

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


def _encoder(goal_dim: int = 0, feature_size: int = 3, seed: int = 0) -> ObjectEncoder:
    torch.manual_seed(seed)
    enc = ObjectEncoder(4, feature_size, image_size=64, goal_dim=goal_dim).double().eval()
    enc.set_normalisation(torch.full((4, 1, 1), 0.4), torch.full((4, 1, 1), 0.3))
    return enc


def _head(enc: ObjectEncoder, pooled: torch.Tensor, goal: torch.Tensor | None) -> torch.Tensor:
    """The head as ObjectEncoder.forward applies it to a pooled vector."""
    x = torch.cat([pooled, enc.harmonic(goal)], -1) if enc.harmonic is not None else pooled
    return enc.head(x)


@pytest.mark.parametrize("goal_dim", [0, 3])
def test_linearised_cam_matches_finite_differences_and_grad_cam(goal_dim: int) -> None:
    enc = _encoder(goal_dim)
    torch.manual_seed(1)
    image = torch.rand(2, 4, 64, 64, dtype=torch.float64)
    goal = torch.randn(2, goal_dim, dtype=torch.float64) if goal_dim else None
    cams, feature = linearised_cam(enc, image, goal)
    with torch.no_grad():
        fmap = enc.feature_map(image)  # (2, 512, 2, 2)
        pooled = fmap.mean(dim=(-2, -1))
        torch.testing.assert_close(feature, enc(image, goal))
        # J by central differences of the head in every pooled coordinate
        eps = 1e-6
        eye = torch.eye(pooled.shape[1], dtype=torch.float64)
        J_fd = torch.stack([(_head(enc, pooled + eps * e, goal) - _head(enc, pooled - eps * e, goal)) / (2 * eps)
                            for e in eye], dim=-1)  # (2, m, 512)
    J, _ = head_jacobian(enc, pooled, goal)
    torch.testing.assert_close(J, J_fd, rtol=1e-6, atol=1e-8)
    # Grad-CAM with the feature map as the leaf: h w * sum_k (d o_j / d A_k) A_k
    leaf = fmap.clone().requires_grad_(True)
    out = _head(enc, leaf.mean(dim=(-2, -1)), goal)
    for j in range(out.shape[1]):
        (grad,) = torch.autograd.grad(out[:, j].sum(), leaf, retain_graph=True)
        torch.testing.assert_close(cams[:, j], 4 * (grad * fmap).sum(1), rtol=1e-10, atol=1e-12)
    # the map's spatial mean is the linear part of the feature: J pooled
    torch.testing.assert_close(cams.mean(dim=(-2, -1)), torch.einsum("bjc,bc->bj", J, pooled))


def test_a_linear_head_gives_the_classic_cam() -> None:
    enc = _encoder()
    image = torch.rand(1, 4, 64, 64, dtype=torch.float64)
    with torch.no_grad():
        fmap = enc.feature_map(image)[0]  # (512, 2, 2)
        enc.head[0].bias.fill_(1e3)  # every hidden unit active: the head is W2 W1 p + c
    W = enc.head[2].weight @ enc.head[0].weight  # (m, 512)
    classic = torch.einsum("jc,chw->jhw", W, fmap)
    torch.testing.assert_close(linearised_cam(enc, image)[0][0], classic.detach())
    enc.head = nn.Linear(512, 3).double()  # a single linear layer, as in Zhou et al.
    classic = torch.einsum("jc,chw->jhw", enc.head.weight, fmap)
    torch.testing.assert_close(linearised_cam(enc, image)[0][0], classic.detach())


@pytest.mark.parametrize(("rows", "cols"), [(slice(40, 56), slice(8, 24)), (slice(8, 24), slice(40, 56))])
def test_cam_peaks_on_the_only_region_that_drives_the_feature(rows: slice, cols: slice) -> None:
    enc = ObjectEncoder(4, 2, image_size=64).double().eval()
    conv = nn.Conv2d(4, 512, kernel_size=1, bias=False).double()
    with torch.no_grad():  # the map sees red only: a black image is 0 everywhere but the blob
        conv.weight.zero_()
        conv.weight[:, 0] = torch.linspace(0.5, 1.5, 512).view(512, 1, 1)
        enc.head[0].weight.fill_(1.0 / 512)
        enc.head[0].bias.zero_()
        enc.head[2].weight.copy_(torch.tensor([[1.0] * 128, [-1.0] * 128]) / 128)  # o_1 = -o_0
        enc.head[2].bias.zero_()
    enc.stem = nn.Sequential(conv, nn.ReLU(), nn.AvgPool2d(8))  # (512, 8, 8)
    enc.stages = nn.Identity()
    image = torch.zeros(1, 4, 64, 64, dtype=torch.float64)
    image[0, 0, rows, cols] = 1.0  # a red square off the diagonal (a transposed map would miss it)
    cams, _ = linearised_cam(enc, image)
    assert cams[0, 0].max() > 0 and cams[0, 1].min() < 0  # the signed sum would cancel to 0
    torch.testing.assert_close(combine_cams(cams), cams[:, 0])  # relu drops the negated twin
    heat = upsample(combine_cams(cams).numpy(), 64)[0]
    y, x = np.unravel_index(heat.argmax(), heat.shape)
    assert rows.start <= y < rows.stop and cols.start <= x < cols.stop
    cx, cy = centroid(heat)
    assert rows.start <= cy < rows.stop and cols.start <= cx < cols.stop
    outside = np.ones_like(heat, bool)
    outside[rows.start - 8:rows.stop + 8, cols.start - 8:cols.stop + 8] = False
    assert np.abs(heat[outside]).max() < 1e-12


def test_render_uses_one_scale_per_strip() -> None:
    rgb = np.zeros((3, 8, 8, 3), np.uint8)
    cams = np.stack([np.full((2, 2), 2.0), np.full((2, 2), 1.0), np.zeros((2, 2))])
    strip, frames, stats = render_episode(rgb, cams, np.array([0, 2]), display_scale=4)
    assert strip.shape == (64, 64, 3) and len(frames) == 3 and frames[0].shape == (32, 32, 3)
    assert stats["scale"] == 2.0
    assert [f["max"] for f in stats["per_frame"]] == [2.0, 1.0, 0.0]
    assert stats["per_frame"][2]["centroid_px"] is None
    assert not np.array_equal(frames[0], frames[1])  # half the activation shows as less


@pytest.fixture(scope="module")
def tiny_korol(tmp_path_factory):
    """A blob store of 64 px frames and a KOROL model (the default's keypoint encoder, an 8x8 map)
    trained one epoch on it."""
    root = tmp_path_factory.mktemp("cam")
    store = open_store(make_blob_store(root, episodes=8, steps=8, size=64))
    params = load_params(REPO / "params.yaml", [
        "methods.korol.epochs=1", "methods.korol.refit_every=0", "methods.korol.horizon=4", "methods.korol.batch_size=4",
        "methods.korol.iterations_per_epoch=1", "methods.korol.encoder.channels=rgbd+dct"])
    train_korol(store, make_run(params, "korol", root / "korol.pt")[1])
    return store, root / "korol.pt"


def _cli(repo: Path, store, model: Path, out: Path, *sets: str):
    args = ["export-cam", "--task", "door", "--models", str(model.parent), "--method", model.stem,
            "--dataset", str(store.path),
            "--out", str(out), "--params", str(repo / "params.yaml"), "--no-track"]
    for s in sets:
        args += ["--set", s]
    return runner.invoke(app, args)


def _one_error_line(result) -> str:
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def test_export_cam_end_to_end(tiny_korol, repo: Path, tmp_path: Path) -> None:
    import imageio.v2 as imageio

    store, model = tiny_korol
    out = tmp_path / "cam"
    result = _cli(repo, store, model, out, "export_cam.frames=3", "export_cam.episode=1")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["korol"]  # one folder per variant
    out = out / "korol"
    assert imageio.imread(out / "strip.png").shape == (2 * 256, 3 * 256, 3)
    with Image.open(out / "episode.gif") as gif:  # pillow merges identical frames, adding durations
        assert gif.size == (256, 256)
        assert sum(frame.info["duration"] for frame in ImageSequence.Iterator(gif)) == 9 * 50
    summary = json.loads((out / "cam.json").read_text())
    assert summary["strip_frames"] == [0, 4, 8] and summary["cam_size"] == [8, 8]  # korol: the keypoints' 8x8 map
    keypoints = summary["keypoints"]  # each strip frame's 16 keypoints, in pixels, with their weights
    assert [k["frame"] for k in keypoints] == [0, 4, 8]
    assert all(len(k["x_px"]) == len(k["y_px"]) == len(k["weight"]) == 16 for k in keypoints)
    assert all(-0.5 <= v <= 63.5 for k in keypoints for v in k["x_px"] + k["y_px"])
    assert summary["episode"] == int(store.val_episodes[1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam"]  # no temporary folder left

    line = _one_error_line(_cli(repo, store, model, tmp_path / "bad", "export_cam.episode=99"))
    assert "export_cam.episode=99 is out of range" in line and not (tmp_path / "bad").exists()
    line = _one_error_line(_cli(repo, store, tmp_path / "none.pt", tmp_path / "bad"))
    assert "model checkpoint not found" in line
    save_checkpoint(tmp_path / "kodex.pt", {"method": "kodex", "variant": "korol", "task": "door"})
    line = _one_error_line(_cli(repo, store, tmp_path / "kodex.pt", tmp_path / "bad"))
    assert "a 'korol' model of task 'door', not 'kodex'" in line
    fit_variant(load_params(REPO / "params.yaml"), "kodex", store, tmp_path / "kodex.pt")
    line = _one_error_line(_cli(repo, store, tmp_path / "kodex.pt", tmp_path / "bad"))
    assert "kodex: its model has no learned image encoder" in line


def test_a_failed_write_leaves_the_old_output(tiny_korol, tmp_path: Path, monkeypatch) -> None:
    import imageio.v2 as imageio

    from korol.tasks import get_task
    from korol.methods import load_agent

    store, model = tiny_korol
    encoder = load_agent(model, "korol", get_task("door")).encoder
    out = tmp_path / "cam"
    out.mkdir()
    (out / "cam.json").write_text("kept")  # an earlier export

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(imageio, "mimsave", broken)
    with pytest.raises(OSError):
        export_episode_cam(store, encoder, True, 0, 2, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam"]
    assert [p.name for p in out.iterdir()] == ["cam.json"]
    assert (out / "cam.json").read_text() == "kept"


def test_export_cam_refuses_a_folder_that_is_not_its_output(tiny_korol, repo: Path, tmp_path: Path) -> None:
    store, model = tiny_korol
    demos = tmp_path / "demos"
    demos.mkdir()
    (demos / "episode_000000.npz").write_bytes(b"a demo")
    for target in (demos, tmp_path):  # a demos folder, and a folder above it (as "..")
        line = _one_error_line(_cli(repo, store, model, target))
        assert "is not a CAM export folder; refusing to replace it" in line
    assert (demos / "episode_000000.npz").read_bytes() == b"a demo"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos"]


def test_a_keypoint_encoders_cam_is_its_attention_weighted_by_the_head() -> None:
    """CAM_j = sum_k |d feature_j / d keypoint_k| S_k: each map's mass is sum_k |J_jk| (the softmax
    maps sum to one), and it lies where the keypoints attend."""
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 3, 64, 0, "resnet18", stages=2, pool="keypoints", keypoints=5,
                        keypoint_depth=True).double().eval()
    image = torch.rand(2, 4, 64, 64, dtype=torch.float64)
    cams, feature = linearised_cam(enc, image)
    assert cams.shape == (2, 3, 8, 8) and torch.allclose(feature, enc(image))
    with torch.no_grad():
        fmap = enc.feature_map(image)
        J, _ = head_jacobian(enc, enc.pool(fmap, image))  # (2, 3, 15)
        attention = enc.keypoints.attention(fmap)
    weight = J.reshape(2, 3, 5, 3).abs().sum(-1)
    torch.testing.assert_close(cams.sum(dim=(-2, -1)), weight.sum(-1))
    torch.testing.assert_close(cams, torch.einsum("bjk,bkhw->bjhw", weight, attention))


def test_keypoints_are_drawn_where_the_encoder_puts_them() -> None:
    """episode_keypoints gives the soft-argmax positions and the head's weight of each keypoint;
    draw_keypoints marks each at its pixel: a keypoint at (-1, -1) + half a cell lands top left."""
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 3, 64, 0, "resnet18", stages=2, pool="keypoints", keypoints=5).eval()
    images = np.random.default_rng(0).random((3, 4, 64, 64)).astype(np.float32)
    points, weights = episode_keypoints(enc, images)
    with torch.no_grad():
        x = torch.from_numpy(images)
        expected = enc.pool(enc.feature_map(x), x).reshape(3, 5, 2).double().numpy()
    np.testing.assert_allclose(points, expected, rtol=1e-6)
    assert weights.shape == (3, 5) and np.all(weights > 0)
    assert episode_keypoints(ObjectEncoder(4, 3, 64, 0, "resnet18").eval(), images) is None
    canvas = np.zeros((256, 256, 3), np.uint8)
    drawn = draw_keypoints(canvas, np.array([[-1 + 1 / 8, -1 + 1 / 8], [0.5, 0.0]]), np.array([1.0, 0.0]))
    assert drawn[16, 16].tolist() == [255, 255, 255] and drawn[128, 192].tolist() == [255, 255, 255]
    assert drawn[128, 128].tolist() == [0, 0, 0] and not canvas.any()  # elsewhere untouched, a copy
