"""The one fit loop (korol.training.loop) under BC, NDP and Diffusion Policy: a run killed after
some epochs resumes from its resume checkpoint and writes the model the uninterrupted run writes,
tensor for tensor; a resume file of other settings is set aside; a finished run removes it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from korol.config import load_params
from korol.data.store import open_store
from korol.methods import make_run
from tests.synthetic import make_blob_store

REPO = Path(__file__).resolve().parents[1]
SMALL_DP = ["down_dims=[16,32]", "step_dim=16", "groups=4", "train_steps=20", "warmup_steps=5", "batch_size=16"]
SETS = ["methods.bc-gt.epochs=6", "methods.bc-gt.validate_every=2", "methods.bc-image.epochs=4",
        "methods.bc-image.validate_every=2", "methods.ndp-gt.epochs=6", "methods.ndp-gt.validate_every=2",
        "methods.ndp-gt.lr_decay_every=2", *[f"methods.dp-gt.{s}" for s in SMALL_DP], "methods.dp-gt.epochs=4",
        "methods.dp-gt.validate_every=2", *[f"methods.dp-image.{s}" for s in SMALL_DP], "methods.dp-image.epochs=3",
        "methods.dp-image.validate_every=1", "methods.dp-image.encoder.feature_size=8",
        "methods.dp-image.encoder.shift=2"]  # the random shift draws from torch's generator too


@pytest.fixture(scope="module")
def blob(tmp_path_factory) -> Path:
    return make_blob_store(tmp_path_factory.mktemp("blob"), episodes=8, steps=20, size=16)


def _tensors(path: Path) -> dict[str, torch.Tensor]:
    found: dict[str, torch.Tensor] = {}

    def walk(prefix: str, obj) -> None:
        if isinstance(obj, torch.Tensor):
            found[prefix] = obj
        elif isinstance(obj, dict):
            for k, v in obj.items():
                walk(f"{prefix}.{k}", v)

    walk("", torch.load(path, weights_only=False))
    return found


def _fit(params, variant: str, store, out: Path, stop_after: int | None = None) -> dict:
    method_variant, run = make_run(params, variant, out, curves=out.with_suffix(".csv"), task=store.task)
    run.stop_after = stop_after
    return method_variant.method.fit(store, run)


@pytest.mark.parametrize(("variant", "stop"), [("bc-gt", 3), ("bc-image", 3), ("ndp-gt", 3), ("dp-gt", 1),
                                               ("dp-image", 2)])
def test_a_killed_run_resumes_to_the_uninterrupted_runs_model(variant: str, stop: int, blob: Path,
                                                              tmp_path: Path, capsys) -> None:
    params = load_params(REPO / "params.yaml", SETS)
    store = open_store(blob)
    whole = _fit(params, variant, store, tmp_path / "whole.pt")
    assert not (tmp_path / "whole.ckpt").exists()  # a finished run removes its resume state
    assert _fit(params, variant, store, tmp_path / "cut.pt", stop_after=stop) == {}
    assert (tmp_path / "cut.ckpt" / "latest.pt").is_file() and not (tmp_path / "cut.pt").exists()
    capsys.readouterr()
    resumed = _fit(params, variant, store, tmp_path / "cut.pt")
    assert f"resuming {variant} training from" in capsys.readouterr().out
    assert resumed == whole
    a, b = _tensors(tmp_path / "whole.pt"), _tensors(tmp_path / "cut.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), \
        [k for k in a if not torch.equal(a[k], b[k])][:5]
    assert (tmp_path / "whole.csv").read_text() == (tmp_path / "cut.csv").read_text()


def test_a_resume_file_of_other_settings_is_set_aside_in_one_line(blob: Path, tmp_path: Path, capsys) -> None:
    params = load_params(REPO / "params.yaml", SETS)
    store = open_store(blob)
    _fit(params, "bc-gt", store, tmp_path / "m.pt", stop_after=2)
    other = load_params(REPO / "params.yaml", [*SETS, "methods.bc-gt.lr=3.0e-4"])
    capsys.readouterr()
    _fit(other, "bc-gt", store, tmp_path / "m.pt")
    out = capsys.readouterr().out
    assert "not resumed, the variant's settings changed since it was written; training from the start" in out
    assert "resuming" not in out
    fresh = _fit(other, "bc-gt", store, tmp_path / "fresh.pt")
    a, b = _tensors(tmp_path / "m.pt"), _tensors(tmp_path / "fresh.pt")
    assert all(torch.equal(a[k], b[k]) for k in a) and fresh["epochs"] == 6
