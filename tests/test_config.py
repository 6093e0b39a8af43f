"""Typed params: the repo's params.yaml loads; typos, wrong types and gaps are one-line errors."""

from __future__ import annotations

from pathlib import Path

import pydantic
import pytest
import yaml

from korol.config import ConfigError, load_params


@pytest.fixture
def params_file(tmp_path: Path, repo: Path):
    """Write a copy of the repo's params.yaml with one edit applied; return its path."""

    def write(edit=lambda tree: None) -> Path:
        tree = yaml.safe_load((repo / "params.yaml").read_text())
        edit(tree)
        path = tmp_path / "params.yaml"
        path.write_text(yaml.safe_dump(tree))
        return path

    return write


def test_repo_params_load_into_frozen_typed_models(repo: Path) -> None:
    params = load_params(repo / "params.yaml")
    assert params.train.feature_size == 8
    assert isinstance(params.train.lr, float)
    assert params.base.tasks[0] == "door"
    with pytest.raises(pydantic.ValidationError):
        params.train.epochs = 1  # type: ignore[misc]


def _one_line_error(path: Path, overrides=()) -> str:
    with pytest.raises(ConfigError) as info:
        load_params(path, overrides)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_typo_key_names_the_key_the_file_and_the_known_keys(params_file) -> None:
    path = params_file(lambda t: t["train"].update(epoks=t["train"].pop("epochs")))
    message = _one_line_error(path)
    assert message.startswith(str(path))
    assert "train.epoks: unknown key" in message
    assert "did you mean epochs?" in message
    assert "train.epochs: missing key" in _one_line_error(
        params_file(lambda t: t["train"].pop("epochs"))
    )


def test_wrong_type_names_the_key_and_the_value(params_file) -> None:
    message = _one_line_error(params_file(lambda t: t["train"].update(epochs="many")))
    assert "train.epochs" in message and "'many'" in message
    message = _one_line_error(params_file(lambda t: t["train"].update(channels="rgb")))
    assert "train.channels" in message and "'rgbd+dct'" in message


def test_unknown_section_is_rejected(params_file) -> None:
    message = _one_line_error(params_file(lambda t: t.update(trian={"epochs": 3})))
    assert "trian: unknown key" in message and "train" in message


def test_set_overrides_are_typed_and_checked(repo: Path) -> None:
    params = load_params(repo / "params.yaml", ["train.epochs=7", "base.tasks=[tool]"])
    assert params.train.epochs == 7 and params.base.tasks == ("tool",)
    assert "train.epochz: unknown key" in _one_line_error(repo / "params.yaml", ["train.epochz=7"])
    assert "--set train.epochs=-1" in _one_line_error(repo / "params.yaml", ["train.epochs=-1"])
    assert "expected section.key=value" in _one_line_error(repo / "params.yaml", ["train.epochs"])


def test_demo_and_test_seeds_must_not_overlap(repo: Path) -> None:
    message = _one_line_error(repo / "params.yaml", ["evaluate.first_seed=10"])
    assert "overlap the demo seeds" in message and "evaluate.first_seed >= 200" in message


def test_missing_file_and_broken_yaml(tmp_path: Path) -> None:
    assert "params file not found" in _one_line_error(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: [unclosed\n")
    assert "not valid YAML" in _one_line_error(bad)


def test_the_paper_profile_of_the_makefile_is_valid_params(repo: Path) -> None:
    """``make repro-paper`` passes its ``-S`` overrides to dvc: they must name real keys."""
    import re

    text = (repo / "Makefile").read_text().replace("\\\n", " ")
    line = next(ln for ln in text.splitlines() if ln.startswith("PAPER_PARAMS"))
    overrides = re.findall(r"-S (\S+)", line)
    assert len(overrides) >= 10
    p = load_params(repo / "params.yaml", [*overrides, "base.seed=4"])
    assert p.generate_demos.image_size == 256 and p.generate_demos.num_demos == 200
    assert p.train.epochs == 300 and p.evaluate.cases == 200
    # the reference's training, where the CPU profile departs from it (params.yaml, train)
    assert (p.train.lr, p.train.ridge, p.train.first_frame_fraction) == (1e-4, 0, 0)
    assert (p.train.loss_weights, p.train.select, p.train.channels) == ("none", "last", "rgbd+dct")
