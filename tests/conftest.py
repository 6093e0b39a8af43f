"""Shared test set-up: small thread pools (2-core CI), offscreen rendering, repo paths."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]


def _find_dapg_dir() -> Path | None:
    """The DAPG policies: $KOROL_DAPG_DIR (the Makefile sets it), else ../shared beside the checkout."""
    candidates = [os.environ.get("KOROL_DAPG_DIR"), REPO.parent / "shared/experts/dapg"]
    for candidate in candidates:
        if candidate and (Path(candidate) / "door-v0.pickle").is_file():
            return Path(candidate)
    return None


DAPG_DIR = _find_dapg_dir()


@pytest.fixture
def dapg_dir() -> Path:
    """The folder of the DAPG pickles (tests that need it skip, saying why, without it)."""
    if DAPG_DIR is None:
        pytest.skip("DAPG policies not found: set KOROL_DAPG_DIR to ../shared/experts/dapg")
    return DAPG_DIR


@pytest.fixture(scope="session", autouse=True)
def _small_thread_pools() -> None:
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def insertion_store(tmp_path_factory) -> Path:
    """A tiny real store: 3 insertion demos of the scripted expert at 16 px (one for validation)."""
    from korol.data.store import build_store
    from korol.experts.generate import DemoConfig, generate_demos

    root = tmp_path_factory.mktemp("insertion")
    generate_demos("insertion", root / "demos", DemoConfig(num_demos=3, first_seed=0, max_attempts=6,
                                                           image_size=16), progress=False)
    build_store("insertion", root / "demos", root / "s.zarr", depth_clip=2.0, chunk_frames=64,
                val_fraction=0.34, seed=0, progress=False)
    return root / "s.zarr"


@pytest.fixture
def repo() -> Path:
    """The repository root (where params.yaml and dvc.yaml live)."""
    return REPO


@pytest.fixture(scope="session")
def ray_cluster():
    """One loopback Ray cluster for every test marked ``ray`` (its start is about 6 s here): the
    first fan-out on Ray starts it, with the repository on the path of its workers, which import
    the tests' own functions by module name; it stops when the session ends."""
    with pytest.MonkeyPatch.context() as env:
        env.setenv("PYTHONPATH", str(REPO), prepend=os.pathsep)
        yield
        import ray

        ray.shutdown()


@pytest.fixture(autouse=True)
def _ray_tests_share_one_cluster(request) -> None:
    if request.node.get_closest_marker("ray") is not None:
        request.getfixturevalue("ray_cluster")
