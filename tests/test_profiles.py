"""Profiles (korol.profiles): the files in profiles/ are valid, DVC's ``-S`` reads their
overrides as korol's ``--set`` does, and bad profiles get one-line errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from korol.config import ConfigError, load_params
from korol.methods import resolve_variant
from korol.profiles import flatten, load_profile

REPO = Path(__file__).resolve().parents[1]
PROFILES = sorted((REPO / "profiles").glob("*.yaml"))


def test_every_row_of_the_readme_table_comes_from_a_profile_that_runs_its_variant() -> None:
    """Each measured row of the README's table (``korol.reporting.reproduced.PARTS``) names a
    profile of profiles/ (or the default's results) whose params run that variant on the row's
    tasks, and each swept row's points are the profile's sweep."""
    from korol.reporting.reproduced import PARTS

    assert {p.stem for p in PROFILES} >= {"paper", "paper-10"}
    sources = [part for part in PARTS if part.source is not None]
    assert sources
    for part in sources:
        stem, variant = part.source
        path = REPO / "params.yaml" if stem == "results" else REPO / "profiles" / f"{stem}.yaml"
        assert path.is_file(), f"{part.label}: no {path.name}"
        overrides = list(load_profile(path, REPO / "params.yaml").overrides) if stem != "results" else []
        p = load_params(REPO / "params.yaml", overrides)
        runs = set(p.base.methods) | set(p.base.multi_task)
        tasks = set(p.base.tasks) | (set(p.base.multi_tasks) if variant in p.base.multi_task else set())
        assert variant in runs and set(part.tasks) <= tasks, (part.label, stem)
        if part.points:
            profile = load_profile(path, REPO / "params.yaml")
            assert tuple(label for label, _ in profile.points()) == part.points, part.label


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_dvc_exp_run_set_param_gives_the_params_korol_reads(path: Path, tmp_path: Path) -> None:
    """What ``dvc exp run -S ...`` writes into params.yaml (DVC's own Hydra override code) is
    what ``load_params(params.yaml, overrides)`` gives, for every seed's command line."""
    from dvc.utils.hydra import apply_overrides

    profile = load_profile(path, REPO / "params.yaml")
    for command in profile.commands(queue=True)[:2]:
        flags = [command[i + 1] for i, arg in enumerate(command) if arg == "-S"]
        copy = tmp_path / "params.yaml"
        shutil.copy(REPO / "params.yaml", copy)
        apply_overrides(copy, flags)
        by_dvc, by_korol = load_params(copy), load_params(REPO / "params.yaml", flags)
        assert by_dvc.model_dump() == by_korol.model_dump()
        for variant in by_korol.base.methods:  # the YAML anchors' sharing survives DVC's rewrite
            for task in by_korol.base.tasks:
                ours, theirs = resolve_variant(by_dvc, variant, task), resolve_variant(by_korol, variant, task)
                assert ours.settings == theirs.settings


def test_paper_10_is_table_1s_ten_demo_column() -> None:
    profile = load_profile(REPO / "profiles" / "paper-10.yaml", REPO / "params.yaml")
    p = load_params(REPO / "params.yaml", profile.overrides)
    assert profile.seeds == (0, 1, 2, 3, 4)
    assert p.base.tasks == ("door", "tool", "relocation", "reorientation")
    assert set(p.base.methods) >= {"kodex", "korol-reference", "mean-plan", "nearest-demo"}
    n = p.generate_demos.num_demos
    assert n - round(p.build_dataset.val_fraction * n) == 10  # training demos
    assert p.evaluate.cases == 200 and p.generate_demos.image_size == 64


def test_flatten_writes_one_override_per_leaf() -> None:
    tree = {"base": {"tasks": ["door", "tool"], "seed": 3}, "methods": {"korol": {"encoder": {"channels": "rgbd+dct"}}}}
    assert flatten(tree) == ["base.tasks=[door,tool]", "base.seed=3", "methods.korol.encoder.channels=rgbd+dct"]


@pytest.mark.parametrize(("text", "message"), [
    ("params: {base: {taskz: [door]}}", "base.taskz"),
    ("params: {methods: {korol-reference: {epoks: 3}}}\n", "methods.korol-reference.epoks: unknown key"),
    ("seeds: [0, -1]\nparams: {}", "seeds"),
    ("seeds: [0]\n", "the keys description, seeds, params, sweep and paper"),
    ("params: {}\npaper: {1: 80}", "paper: expected the paper's success % of swept values of a sweep"),
    ("params: {}\nsweep: {methods.korol-reference.refit_every: [1, 10]}\npaper: {2: 80}",
     "paper: expected the paper's success % of swept values of methods.korol-reference.refit_every"),
    ("params: {}\nsweep: {a.b: [1], c.d: [2]}", "sweep: expected one params key"),
])
def test_a_bad_profile_is_one_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")) as info:
        load_profile(path, REPO / "params.yaml")
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_a_key_params_yaml_leaves_at_its_default_is_added_by_dvc(tmp_path: Path) -> None:
    """A variant lists only what differs from its method's defaults, so a profile may set a key
    params.yaml does not hold: its dvc exp run command adds it (+key=value, DVC's spelling), and
    what DVC writes is what korol reads."""
    from dvc.utils.hydra import apply_overrides

    path = tmp_path / "p.yaml"
    path.write_text("params: {methods: {bc-gt: {epochs: 5, per_task: {tool: {epochs: 7}}}, kodex: {ridge: 0}}}")
    profile = load_profile(path, REPO / "params.yaml")
    flags = [c[i + 1] for c in profile.commands(queue=True)[:1] for i, arg in enumerate(c) if arg == "-S"]
    assert "+methods.bc-gt.epochs=5" in flags and "+methods.bc-gt.per_task.tool.epochs=7" in flags
    assert "+methods.kodex.ridge=0" in flags and "base.seed=0" in flags
    copy = tmp_path / "params.yaml"
    shutil.copy(REPO / "params.yaml", copy)
    apply_overrides(copy, flags)
    p = load_params(copy)
    assert p.methods["bc-gt"]["epochs"] == 5 and resolve_variant(p, "bc-gt", "tool").settings.epochs == 7
    assert load_params(REPO / "params.yaml", flags).model_dump() == p.model_dump()


def test_a_sweep_is_one_experiment_per_value_and_seed() -> None:
    profile = load_profile(REPO / "profiles" / "m-ablation.yaml", REPO / "params.yaml")
    commands = profile.commands(queue=False)
    assert len(commands) == 6 * len(profile.seeds)
    names = [c[c.index("-n") + 1] for c in commands]
    assert names[0] == "m-ablation-refit_every1-seed0" and len(set(names)) == len(names)
    for command, m in zip(commands, (1, 10, 20, 50, 100, 0)):
        flags = [command[i + 1] for i, arg in enumerate(command) if arg == "-S"]
        p = load_params(REPO / "params.yaml", flags)
        cfg = resolve_variant(p, "korol-reference", "door").settings
        assert (cfg.refit_every, cfg.epochs, cfg.refit_offset) == (m, 100, 0)
    assert profile.paper_rows("korol-reference", "door") == {
        "korol-reference (refit_every=1)": {"door": 80.4}, "korol-reference (refit_every=10)": {"door": 87.2},
        "korol-reference (refit_every=20)": {"door": 96.2}, "korol-reference (refit_every=50)": {"door": 99.9},
        "korol-reference (refit_every=100)": {"door": 99.9}, "korol-reference (refit_every=0)": {"door": 0.0}}
