"""Typed params: the repo's params.yaml loads; typos, wrong types and gaps are one-line errors."""

from __future__ import annotations

from pathlib import Path

import pydantic
import pytest
import yaml

from korol.config import ConfigError, load_params
from korol.methods import resolve_variant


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
    korol = resolve_variant(params, "korol").settings
    assert korol.encoder.feature_size == 8
    assert isinstance(korol.lr, float)
    assert params.base.tasks[0] == "door"
    with pytest.raises(pydantic.ValidationError):
        korol.epochs = 1  # type: ignore[misc]
    for name in params.methods:  # every variant of the repo's params is valid
        resolve_variant(params, name)


def _one_line_error(path: Path, overrides=()) -> str:
    with pytest.raises(ConfigError) as info:
        load_params(path, overrides)
    message = str(info.value)
    assert "\n" not in message
    return message


def _variant_error(path: Path, overrides=(), variant: str = "korol") -> str:
    with pytest.raises(ConfigError) as info:
        resolve_variant(load_params(path, overrides), variant)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_typo_key_names_the_key_the_file_and_the_known_keys(params_file) -> None:
    korol = lambda t: t["methods"]["korol"]  # noqa: E731
    path = params_file(lambda t: korol(t).update(epoks=40))
    message = _variant_error(path)
    assert message.startswith(str(path))
    assert "methods.korol.epoks: unknown key" in message
    assert "did you mean epochs?" in message
    assert "methods.korol-multi.tasks: missing key" in _variant_error(  # a setting without a default
        params_file(lambda t: t["methods"]["korol-multi"].pop("tasks")), variant="korol-multi")
    message = _one_line_error(params_file(lambda t: t.update(trian={"epochs": 3})))
    assert "trian: unknown key" in message


def test_wrong_type_names_the_key_and_the_value(params_file) -> None:
    korol = lambda t: t["methods"]["korol"]  # noqa: E731
    message = _variant_error(params_file(lambda t: korol(t).update(epochs="many")))
    assert "methods.korol.epochs" in message and "'many'" in message
    message = _variant_error(params_file(lambda t: korol(t)["encoder"].update(channels="rgb")))
    assert "methods.korol.encoder.channels" in message and "'rgb'" in message


def test_variants_name_known_methods_and_entries(params_file) -> None:
    message = _one_line_error(params_file(lambda t: t["base"].update(methods=["korol", "kodx"])))
    assert "base.methods: 'kodx' is not a variant of methods" in message
    message = _one_line_error(params_file(lambda t: t["methods"]["korol"].pop("method")))
    assert "methods.korol.method: missing key" in message
    message = _variant_error(params_file(lambda t: t["methods"]["korol"].update(method="korl")))
    assert "unknown method 'korl'" in message or "korl" in message
    message = _one_line_error(params_file(lambda t: t["base"].update(closed_loop=["nearest-demo", "x"])))
    assert "'x' is not a variant" in message


def test_a_variants_evaluate_time_settings_are_typed_and_checked(repo: Path) -> None:
    params = load_params(repo / "params.yaml")
    dp = resolve_variant(params, "dp-gt", "door")
    assert dp.controller_state == "measured" and dp.agent.inference_steps == 10 and dp.agent.sampler == "ddpm"
    assert resolve_variant(params, "korol").controller_state is None and resolve_variant(params, "korol").agent is None
    file = repo / "params.yaml"
    assert "methods.dp-gt.agent.inference_step: unknown key (did you mean inference_steps?)" in \
        _variant_error(file, ["methods.dp-gt.agent.inference_step=10"], "dp-gt")
    assert "evaluate-time settings are inference_steps, sampler" in \
        _variant_error(file, ["methods.dp-gt.agent.sampler=ddim2"], "dp-gt")
    assert "methods.kodex.agent: the kodex method has no evaluate-time settings" in \
        _variant_error(file, ["methods.kodex.agent={inference_steps: 3}"], "kodex")
    assert "methods.dp-gt.controller_state: expected one of predicted, measured" in \
        _variant_error(file, ["methods.dp-gt.controller_state=measure"], "dp-gt")


def test_set_overrides_are_typed_and_checked(repo: Path) -> None:
    params = load_params(repo / "params.yaml", ["methods.korol.epochs=7", "base.tasks=[tool]", "base.multi_task=[]"])
    assert resolve_variant(params, "korol").settings.epochs == 7 and params.base.tasks == ("tool",)
    assert "methods.korol.epochz: unknown key" in _variant_error(repo / "params.yaml", ["methods.korol.epochz=7"])
    assert "--set methods.korol.epochs=-1" in _variant_error(repo / "params.yaml", ["methods.korol.epochs=-1"])
    assert "expected section.key=value" in _one_line_error(repo / "params.yaml", ["train.epochs"])


def test_demo_and_test_seeds_must_not_overlap(repo: Path) -> None:
    message = _one_line_error(repo / "params.yaml", ["evaluate.first_seed=10"])
    assert "overlap the demo seeds" in message and "evaluate.first_seed >= 200" in message


def test_missing_file_and_broken_yaml(tmp_path: Path) -> None:
    assert "params file not found" in _one_line_error(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: [unclosed\n")
    assert "not valid YAML" in _one_line_error(bad)


def test_the_paper_profile_is_the_papers_scale_on_the_reference_schedule(repo: Path) -> None:
    """``make repro-paper`` runs profiles/paper.yaml (korol.profiles): the paper's images, demos and
    cases, and KOROL on the reference's schedule, where the CPU profile departs from it."""
    from korol.profiles import load_profile

    assert "profiles/$(PROFILE).yaml" in (repo / "Makefile").read_text()
    profile = load_profile(repo / "profiles" / "paper.yaml", repo / "params.yaml")
    p = load_params(repo / "params.yaml", [*profile.overrides, "base.seed=4"])
    train = p.generate_demos.num_demos - round(p.build_dataset.val_fraction * p.generate_demos.num_demos)
    assert p.generate_demos.image_size == 256 and train == 200 and p.evaluate.cases == 200
    assert profile.seeds == (0, 1, 2, 3, 4) and "korol-reference" in p.base.methods
    k = resolve_variant(p, "korol-reference", "door").settings
    assert (k.lr, k.ridge, k.first_frame_fraction, k.sampling, k.epochs) == (1e-4, 0, 0, "demos", 201)
    assert (k.loss_weights, k.select, k.encoder.channels) == ("none", "last", "rgbd+dct")


@pytest.mark.parametrize("overrides", [(), ("base.seed=1",)])
def test_a_params_file_that_is_not_utf8_yaml_of_a_mapping_is_one_line(tmp_path: Path, overrides) -> None:
    junk = tmp_path / "junk.yaml"
    junk.write_bytes(bytes(range(128, 256)) * 4)
    assert "not a UTF-8 text file" in _one_line_error(junk, overrides)
    for text, kind in (("just a string\n", "str"), ("[1, 2]\n", "list"), ("3\n", "int")):
        other = tmp_path / f"{kind}.yaml"
        other.write_text(text)
        assert f"expected a mapping of sections (base:, methods:, ...), got a YAML {kind}" in \
            _one_line_error(other, overrides)
    assert "is a folder, not a params file" in _one_line_error(tmp_path, overrides)


def test_a_variant_lists_only_what_differs_from_its_methods_defaults() -> None:
    """params.yaml's methods: no entry repeats a default of its method's settings (or of the
    encoder's), so each entry reads as what makes that variant."""
    import yaml

    from korol.methods import get_method
    from korol.models.settings import EncoderSettings

    repo = Path(__file__).resolve().parents[1]
    encoder_defaults = EncoderSettings().model_dump()
    repeated = []
    for name, entry in yaml.safe_load((repo / "params.yaml").read_text())["methods"].items():
        fields = get_method(entry["method"]).Settings.model_fields
        for key, value in entry.items():
            field = fields.get(key)
            if key == "encoder" and isinstance(value, dict):
                repeated += [f"{name}.encoder.{k}" for k, v in value.items() if encoder_defaults.get(k) == v]
            elif field is not None and not field.is_required() and field.default_factory is None:
                default = list(field.default) if isinstance(field.default, tuple) else field.default
                if value == default:
                    repeated.append(f"{name}.{key}")
    assert not repeated, repeated
