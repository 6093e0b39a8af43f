"""The DVC skeleton: dvc.yaml parses with the real DVC and has every stage for every task."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

STAGES = ["generate_demos", "build_dataset", "train_controller", "train", "evaluate", "probe", "export_cam"]
# the pipeline's files: the root's and the parts in files of their own (a smaller dvc.lock each)
PIPELINES = ("dvc.yaml", "pipelines/data/dvc.yaml", "pipelines/probe/dvc.yaml")


def _stages(repo: Path) -> dict:
    """Every stage definition of the pipeline's files, by name (names are unique across them)."""
    stages: dict = {}
    for path in PIPELINES:
        part = yaml.safe_load((repo / path).read_text())["stages"]
        assert not stages.keys() & part.keys(), path
        stages.update(part)
    return stages


def test_dvc_lists_every_stage_for_every_task(repo: Path) -> None:
    dvc = Path(sys.executable).parent / "dvc"
    out = subprocess.run([str(dvc), "stage", "list", "--all"], cwd=repo, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    # a stage of another file than the root's is named with it: pipelines/data/dvc.yaml:generate_demos@door
    names = {line.split()[0].rpartition(":")[2] for line in out.stdout.splitlines() if line.strip()}
    base = yaml.safe_load((repo / "params.yaml").read_text())["base"]
    tasks = base["tasks"]
    assert "report" in names
    # evaluate_closed_loop: one stage per task and base.closed_loop variant (none in the default)
    assert sorted(n for n in names if n.startswith("evaluate_closed_loop@")) == sorted(
        f"evaluate_closed_loop@{t}-{m}" for t in tasks for m in base["closed_loop"])
    for task in tasks:
        for stage in STAGES:
            assert any(n == f"{stage}@{task}" or n.startswith(f"{stage}@{task}-") for n in names), (
                stage, task, sorted(names),
            )



def test_a_plain_dvc_repro_reaches_the_stages_of_every_pipeline_file(repo: Path) -> None:
    """The parts in pipelines/ run from the root with the root's params.yaml, and each of their
    stages is upstream of a root stage: `dvc repro` (which runs the root's stages and what they
    depend on) runs them all."""
    import networkx as nx
    from dvc.repo import Repo

    found = sorted(str(p.relative_to(repo)) for p in (repo / "pipelines").rglob("dvc.yaml"))
    assert ["dvc.yaml", *found] == list(PIPELINES)
    for path in PIPELINES[1:]:
        part = yaml.safe_load((repo / path).read_text())
        assert part["vars"] == ["../../params.yaml"], path
        for name, stage in part["stages"].items():
            assert (stage.get("do") or stage)["wdir"] == "../..", (path, name)
    with Repo(str(repo)) as dvc_repo:
        graph, stages = dvc_repo.index.graph, list(dvc_repo.index.stages)
        roots = [s for s in stages if s.dvcfile.relpath == "dvc.yaml"]
        reached = set(roots).union(*(nx.descendants(graph, s) for s in roots))  # edges point upstream
        assert {s.dvcfile.relpath for s in stages} == set(PIPELINES)
        assert [s.addressing for s in stages if s not in reached] == []

def test_metrics_and_plots_are_declared(repo: Path) -> None:
    pipeline = _stages(repo)
    assert "metrics" in pipeline["evaluate"]
    assert "plots" in pipeline["train_controller"]["do"]


def test_editing_the_viz_code_reruns_export_cam_only(repo: Path) -> None:
    """Exact deps: korol/viz is a dependency of export_cam and of no training stage."""
    pipeline = _stages(repo)
    for name, stage in pipeline.items():
        deps = (stage.get("do") or stage)["deps"]
        assert ("korol/viz" in deps) == (name == "export_cam"), name


def test_a_variants_stages_depend_on_its_own_code_and_settings_only(repo: Path) -> None:
    """The method_code file of a variant (what its train and evaluate stages depend on) changes
    with its own settings and its method's modules, and not with another variant's."""
    from korol.config import load_params
    from korol.methods._code import variant_code

    base = load_params(repo / "params.yaml")
    edited = load_params(repo / "params.yaml", ["methods.bc-gt.lr=2.0e-4"])
    assert variant_code(edited, "korol") == variant_code(base, "korol")
    assert variant_code(edited, "bc-gt") != variant_code(base, "bc-gt")
    assert variant_code(edited, "bc-image") == variant_code(base, "bc-image")
    korol, bc, kodex = (set(variant_code(base, v)["code"]) for v in ("korol", "bc-gt", "kodex"))
    assert "korol.methods.bc" in bc and "korol.methods.bc" not in korol | kodex
    assert {"korol.methods.korol.train", "korol.models.encoder", "korol.koopman"} <= korol
    assert "korol.models.encoder" not in kodex and "korol.tasks" not in korol | bc | kodex
    assert "korol.tracking" not in korol | bc | kodex  # how runs are logged retrains nothing
    multi = set(variant_code(base, "korol-multi")["code"]) | set(variant_code(base, "kodex-multi")["code"])
    assert not {m for m in multi if m.startswith("korol.tasks")}  # the tasks' code retrains no multi-task model
    pipeline = _stages(repo)
    for name in ("train", "evaluate", "evaluate_closed_loop"):
        assert "build/methods/${item.method}.json" in pipeline[name]["deps"], name


def test_a_variants_evaluate_time_settings_re_evaluate_without_retraining(repo: Path) -> None:
    """Diffusion Policy's sampler and the controller's state change the evaluate-time file, which
    only the evaluate stages depend on, and leave the file the train stage depends on alone."""
    from korol.config import load_params
    from korol.methods._code import evaluate_settings, variant_code

    base = load_params(repo / "params.yaml")
    for change in ("methods.dp-gt.agent.inference_steps=20", "methods.dp-gt.controller_state=predicted",
                   "methods.dp-gt.closed_loop_replan_every=4"):
        edited = load_params(repo / "params.yaml", [change])
        assert variant_code(edited, "dp-gt") == variant_code(base, "dp-gt"), change
        assert evaluate_settings(edited, "dp-gt") != evaluate_settings(base, "dp-gt"), change
    assert evaluate_settings(base, "dp-gt")["agent"] == {"sampler": "ddpm", "inference_steps": 10}
    settings = evaluate_settings(base, "korol")
    code = settings.pop("code")
    assert settings == {"variant": "korol", "closed_loop_replan_every": None, "controller_state": None,
                        "agent": None}
    # the evaluation harness's hashes: every task and expert module, the stage, the fan-out
    for path in ("stages/evaluate.py", "korol/workers.py", "korol/rollout/execute.py",
                 "korol/tasks/kinova/envs.py", "korol/tasks/adroit.py", "korol/experts/dapg.py"):
        assert len(code[path]) == 64, path
    assert code == evaluate_settings(base, "dp-gt")["code"]
    pipeline = _stages(repo)
    evaluated = "build/methods/${item.method}.evaluate.json"
    for name in ("evaluate", "evaluate_closed_loop", "evaluate_multi"):
        assert evaluated in pipeline[name]["deps"], name
    assert evaluated not in pipeline["train"]["deps"] and "build/methods/${item}.evaluate.json" not in \
        pipeline["train_multi"]["do"]["deps"]
    assert "stages/evaluate.py" in pipeline["method_code"]["deps"]  # hashed into the file above


def test_method_code_writes_every_variant_and_leaves_unchanged_files_alone(repo: Path, tmp_path: Path) -> None:
    """dvc.yaml's one method_code stage: two files per variant of params.yaml methods; a rerun
    keeps the files whose content did not change (their mtime too)."""
    import os

    from typer.testing import CliRunner

    from stages.cli import app

    args = ["method-code", "--all", "--out-dir", str(tmp_path), "--params", str(repo / "params.yaml")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    variants = yaml.safe_load((repo / "params.yaml").read_text())["methods"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{v}{suffix}" for v in variants for suffix in (".json", ".evaluate.json"))
    os.utime(tmp_path / "kodex.json", (1, 1))
    result = CliRunner().invoke(app, [*args, "--set", "methods.bc-gt.lr=2.0e-4"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "kodex.json").stat().st_mtime == 1 and (tmp_path / "bc-gt.json").stat().st_mtime > 1
    both = CliRunner().invoke(app, [*args, "--method", "kodex"])
    assert both.exit_code == 2 and "name one variant with --method, or pass --all" in both.output


def test_editing_a_variants_own_module_reruns_its_stages_only(repo: Path, tmp_path: Path, monkeypatch) -> None:
    """A variant's ``module:`` file lies outside what dvc.yaml can list, so method_code runs on
    every repro; editing that file rewrites the variant's method_code file and leaves the others'
    alone (their mtime too), so only its stages rerun."""
    import os

    from typer.testing import CliRunner

    from stages.cli import app

    assert _stages(repo)["method_code"].get("always_changed") is True
    module = tmp_path / "code" / "my_bc_variant.py"
    module.parent.mkdir()
    module.write_text("SCALE = 1\n")
    monkeypatch.syspath_prepend(str(module.parent))
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["methods"]["mine"] = {**params["methods"]["bc-gt"], "module": "my_bc_variant"}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    out = tmp_path / "methods"
    args = ["method-code", "--all", "--out-dir", str(out), "--params", str(tmp_path / "params.yaml")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    before = {p.name: p.read_text() for p in out.iterdir()}
    for p in out.iterdir():
        os.utime(p, (1, 1))
    module.write_text("SCALE = 2\n")
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    changed = sorted(p.name for p in out.iterdir() if p.stat().st_mtime > 1)
    assert changed == ["mine.json"], changed
    assert (out / "mine.json").read_text() != before["mine.json"]



def test_every_path_dvc_yaml_passes_is_the_stages_default(repo: Path) -> None:
    """dvc.yaml's commands name their inputs and outputs; each is the path the stage takes by
    default (stages/paths.py), so a stage run by hand reads and writes where the pipeline does."""
    from stages import paths

    task, method = "door", "korol"
    expected = {
        "generate-demos": {"--out": paths.demos(task)},
        "build-dataset": {"--demos": paths.demos(task), "--out": paths.dataset(task)},
        "train-controller": {"--dataset": paths.dataset(task), "--out": paths.controller(task),
                             "--metrics": paths.controller_metrics(task)},
        "expert-runs": {"--out": paths.expert_runs(task)},
        "train": {"--dataset": paths.dataset(task), "--out": paths.model(task, method),
                  "--metrics": paths.train_metrics(task, method), "--plots": paths.train_plots(task)},
        "evaluate": {"--model": paths.model(task, method), "--controller": paths.controller(task),
                     "--expert-runs": paths.expert_runs(task), "--out": paths.evaluation(task, method),
                     "--videos": paths.rollouts(task, method)},
        "train-multi": {"--out": paths.multi_model(method), "--metrics": paths.multi_train_metrics(method),
                        "--plots": paths.multi_train_plots(), "--datasets": paths.DATA / "datasets"},
        "probe": {"--models": paths.models(task), "--dataset": paths.dataset(task), "--out": paths.probe(task)},
        "export-cam": {"--models": paths.models(task), "--dataset": paths.dataset(task), "--demos": paths.demos(task),
                       "--out": paths.cams(task)},
        "report": {"--metrics": paths.METRICS, "--out": paths.REPORTS, "--chart": paths.SUCCESS_CHART,
                   "--curves": paths.PLOTS / "train", "--loss-chart": paths.LOSS_CHART},
    }
    checked = set()
    for name, stage in _stages(repo).items():
        cmd = (stage.get("do") or stage)["cmd"]
        if "--closed-loop" in cmd or "--multi" in cmd or "models/multi/${item.method}" in cmd:
            continue  # outputs of their own (a closed-loop run, a multi-task model's evaluations)
        item = method if name == "train_multi" else task
        cmd = (cmd.replace("${item.task}", task).replace("${item.method}", method).replace("${item}", item))
        words = cmd.split()
        command = words[1]
        for flag, want in expected.get(command, {}).items():
            if flag in words:
                assert Path(words[words.index(flag) + 1]) == want, (name, flag)
                checked.add((command, flag))
    assert len(checked) >= 20, checked
