"""Results that mean something: case distributions, trivial references, finer metrics, report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from korol.data.store import open_store
from korol.errors import KorolError
from korol.evaluation.evaluate import CaseResult, _plan_errors, summarise
from korol.evaluation.probe import first_frame_probe, linear_probe
from korol.reporting.report import BEGIN, END, collect, curve_points, markdown, replace_block
from korol.tasks import get_task
from korol.methods import Observation, fit_variant, load_agent
from korol.methods._replay import fit_length
from stages.cli import app
from tests.synthetic import make_blob_store

# --- case distributions ----------------------------------------------------------------------


@pytest.mark.sim
def test_paper_distribution_draws_the_appendix_ranges() -> None:
    door = {d: get_task("door").make_env(image_size=16, distribution=d) for d in ("env", "paper")}
    try:
        pos = {d: np.array([(env.reset(s), env.model.body("frame").pos.copy())[1] for s in range(60)])
               for d, env in door.items()}
    finally:
        for env in door.values():
            env.close()
    lo, hi = pos["paper"].min(0), pos["paper"].max(0)
    assert np.all(lo >= [-0.3, 0.2, 0.252]) and np.all(hi <= [0.0, 0.35, 0.402])
    assert hi[0] > -0.1 and lo[1] < 0.24  # reaches where the env's range does not
    assert np.all(pos["env"][:, 0] <= -0.2)  # the env's own: x U(-0.3, -0.2)
    # the object state the methods see follows the drawn door
    env = get_task("door").make_env(image_size=16, distribution="paper")
    try:
        env.reset(7)
        assert np.allclose(env.object_state()[4:], pos["paper"][7])
        assert env.serialize()["distribution"] == "paper"
    finally:
        env.close()


@pytest.mark.sim
def test_relocation_paper_fixes_the_ball_and_widens_the_target() -> None:
    env = get_task("relocation").make_env(image_size=16, distribution="paper")
    try:
        targets = []
        for seed in range(40):
            env.reset(seed)
            assert np.allclose(env.model.body("Object").pos[:2], 0.0)
            targets.append(env.goal())
        targets = np.array(targets)
        assert np.abs(targets[:, :2]).max() > 0.2  # beyond the env's U(-0.2, 0.2)
        assert np.all(np.abs(targets[:, :2]) <= 0.25)
    finally:
        env.close()


# The reference's first three test cases (ep 0, 1, 2), computed by gym 0.13.0's own
# ``seeding.np_random`` source and each ``*_v0.reset_model``'s draws (hychen-naza/KOROL).
REFERENCE_CASES = {
    "door": [(-0.2945639944, 0.3465390937, 0.3140037127), (-0.2192609564, 0.3014500072, 0.2707295788),
             (-0.2153117130, 0.3150022470, 0.3130570535)],  # frame position
    "tool": [(0.1081540084,), (0.2211085654,), (0.2270324306,)],  # nail board height
    "relocation": [(-0.1782559775, 0.1861563749, 0.2765381891), (0.1229561743, 0.0058000288, 0.1882236302),
                   (0.1387531482, 0.0600089880, 0.2746062316)],  # target position
    "reorientation": [(0.80209, 0.46455, 0.37530), (0.02900, -0.57654, 0.81656),
                      (0.29556, -0.61087, 0.73449)],  # goal direction
}


def _reference_draw(env, task: str) -> np.ndarray:
    if task == "door":
        return env.model.body("frame").pos.copy()
    if task == "tool":
        return env.model.body("nail_board").pos[2:].copy()
    return env.goal()  # relocation: the target position; reorientation: the goal direction


@pytest.mark.sim
@pytest.mark.parametrize("task", ["door", "tool", "relocation", "reorientation"])
def test_reference_distribution_is_the_reference_codes_test_cases(task: str) -> None:
    """Case seed 100000 + ep is the reference's test case ep, value for value, and 200 cases stay
    inside the reference's ranges (relocation: the ball at x = y = 0)."""
    from korol.tasks.adroit import REFERENCE_FIRST_SEED, REFERENCE_RANGES

    env = get_task(task).make_env(image_size=16, distribution="reference")
    try:
        for ep, expected in enumerate(REFERENCE_CASES[task]):
            env.reset(REFERENCE_FIRST_SEED + ep)
            np.testing.assert_allclose(_reference_draw(env, task), expected, atol=1e-5 if task == "reorientation" else 1e-9)
        draws, balls = [], []
        for ep in range(200):
            env.reset(REFERENCE_FIRST_SEED + ep)
            draws.append(_reference_draw(env, task))
            balls.append(env.model.body("Object").pos[:2].copy() if task == "relocation" else np.zeros(2))
            if ep == 3:
                first = env.object_state()
        env.reset(REFERENCE_FIRST_SEED + 3)
        np.testing.assert_array_equal(env.object_state(), first)  # a case repeats
    finally:
        env.close()
    draws = np.array(draws)
    if task == "reorientation":  # the goal direction of Euler angles (a, b, 0), a, b U(-1, 1)
        np.testing.assert_allclose(np.linalg.norm(draws, axis=1), 1.0, atol=1e-9)
        assert draws[:, 2].min() > np.cos(np.sqrt(2.0)) - 1e-9
    else:
        lows, highs = np.array(REFERENCE_RANGES[task]).T
        assert np.all(draws >= lows) and np.all(draws <= highs)
        span = (draws.max(0) - draws.min(0)) / (highs - lows)
        assert np.all(span > 0.9)  # the whole range is drawn, not a corner of it
    assert np.all(np.array(balls) == 0.0)
    assert get_task(task).drawn("reference") == "reference"


def test_reference_cases_of_a_kinova_task_are_its_own_draw() -> None:
    assert get_task("insertion").drawn("reference") == "env"
    assert get_task("door").drawn("paper") == "paper" and get_task("tool").drawn("paper") == "env"


def test_unknown_distribution_is_a_clear_error() -> None:
    with pytest.raises(KorolError, match="unknown case distribution 'wide'; use one of env, paper, reference"):
        get_task("door").make_env(image_size=16, distribution="wide")


# --- trivial references ----------------------------------------------------------------------


def test_fit_length_truncates_and_holds_the_last_row() -> None:
    x = np.arange(6.0).reshape(3, 2)
    assert np.array_equal(fit_length(x, 1), x[:2])
    assert np.array_equal(fit_length(x, 4), np.vstack([x, x[-1:], x[-1:]]))


def test_mean_plan_and_nearest_demo_plan_from_the_training_demos(tmp_path: Path, repo: Path) -> None:
    from korol.config import load_params

    store = open_store(make_blob_store(tmp_path, episodes=8, steps=10, size=16))
    params = load_params(repo / "params.yaml")
    train = [int(e) for e in store.train_episodes]
    xs = [store.episode(e, "robot_state") for e in train]

    spec = get_task("door")
    metrics = fit_variant(params, "mean-plan", store, tmp_path / "mean.pt")
    planner = load_agent(tmp_path / "mean.pt", "mean-plan", spec)
    assert planner.needs == frozenset()  # it observes nothing
    assert np.allclose(planner.act([Observation()], 10), np.mean(xs, axis=0), atol=1e-6)
    assert metrics["val_plan_rms"] > 0

    fit_variant(params, "nearest-demo", store, tmp_path / "nearest.pt")
    planner = load_agent(tmp_path / "nearest.pt", "nearest-demo", spec)
    assert planner.needs == frozenset({"object_state"})
    for k, e in enumerate(train):  # each demo's own initial object state picks that demo
        g = store.episode(e, "object_state")[0].astype(np.float64)
        assert np.allclose(planner.act([Observation(object_state=g + 1e-4)], 10), xs[k], atol=1e-6)
    with pytest.raises(KorolError, match="'nearest-demo' model of task 'door', not 'mean-plan'"):
        load_agent(tmp_path / "nearest.pt", "mean-plan", spec)


# --- finer metrics ---------------------------------------------------------------------------


def test_plan_errors_and_summary() -> None:
    expert = np.zeros((5, 2))
    plan = np.zeros((5, 2))
    plan[-1] = [3.0, 4.0]
    rms, final = _plan_errors(plan, expert)
    assert rms == pytest.approx(np.sqrt(25 / 10)) and final == pytest.approx(np.sqrt(25 / 2))
    cases = [CaseResult(0, True, {}, 0, 0, margin=1.0, plan_rms=0.1, expert_success=True, expert_margin=2.0),
             CaseResult(1, False, {}, 0, 0, margin=3.0, plan_rms=None, expert_success=False, expert_margin=1.0)]
    s = summarise(cases)
    assert s["margin_mean"] == 2.0 and s["plan_rms_mean"] == pytest.approx(0.1)
    assert s["expert_success_rate"] == 0.5 and s["plan_final_rms_mean"] is None


def test_linear_probe_known_answers() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(400, 3))
    y[:, 2] = 5.0  # constant: no score
    mix = rng.normal(size=(3, 8))
    x = y @ mix + 0.01 * rng.normal(size=(400, 8))
    res = linear_probe(x[:300], y[:300], x[300:], y[300:], ridge=1e-6, names=["a", "b", "c"])
    assert res.r2[0] > 0.999 and res.r2[1] > 0.999 and res.r2[2] is None
    assert res.mean_r2 == pytest.approx(np.mean(res.r2[:2]))
    noise = rng.normal(size=(400, 8))
    assert linear_probe(noise[:300], y[:300], noise[300:], y[300:]).mean_r2 < 0.05
    with pytest.raises(KorolError, match="non-finite"):
        linear_probe(np.full((4, 2), np.nan), y[:4], x[:4, :2], y[:4])


def test_first_frame_probe_is_cross_validated_over_the_cases() -> None:
    """A feature linear in the state scores ~1 on every case although no probe saw its own case;
    noise scores below 0.05; a probe fitted and scored on the same cases would not show that."""
    rng = np.random.default_rng(1)
    y = rng.normal(size=(200, 3))
    y[:, 2] = 0.25  # the relocation ball of the reference cases: fixed, no score
    x = y @ rng.normal(size=(3, 8)) + 0.01 * rng.normal(size=(200, 8))
    res = first_frame_probe(x, y, ridge=1e-6, names=["a", "b", "c"])
    assert res.r2[0] > 0.999 and res.r2[1] > 0.999 and res.r2[2] is None
    noise = rng.normal(size=(200, 40))  # 40 dims for 160 cases: fitting alone would find ~0.2
    assert first_frame_probe(noise, y).mean_r2 < 0.05
    with pytest.raises(KorolError, match="at least 10 cases for 5 folds"):
        first_frame_probe(x[:9], y[:9])


def test_provenance_says_where_and_when() -> None:
    import time

    from korol.provenance import cpu_model, stamp

    started = time.perf_counter() - 2.0
    mark = stamp(started)
    assert mark["cpu"] == cpu_model() and mark["cpu"] and mark["cores"] >= 1 and mark["wall_s"] >= 2.0
    assert mark["date"].endswith("Z") and (len(mark["commit"].removesuffix("-dirty")) == 40 or mark["commit"] == "unknown")


def test_the_keypoint_probe_reads_the_keypoint_layer(tmp_path: Path) -> None:
    """``layer="keypoints"`` gives each frame's soft-argmax keypoints (x, y, depth per keypoint),
    the head's input, not the feature, frame for frame; an average-pool encoder has no keypoint
    layer and says so."""
    import torch

    from korol.evaluation.probe import encode_episodes
    from korol.models.encoder import ObjectEncoder

    store = open_store(make_blob_store(tmp_path, episodes=24, steps=4))
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 8, 32, 0, "resnet18", stages=2, pool="keypoints", keypoints=6,
                        keypoint_depth=True, norm="group")
    points, objects = encode_episodes(enc, store, store.train_episodes, with_dct=False, layer="keypoints")
    features, _ = encode_episodes(enc, store, store.train_episodes, with_dct=False)
    assert points.shape == (5 * len(store.train_episodes), 18) and features.shape[1] == 8
    from korol.data.dct import model_input

    image = torch.from_numpy(model_input(store.episode(int(store.train_episodes[0]), "rgbd")[:1], with_dct=False))
    with torch.no_grad():
        assert np.allclose(points[0], enc.pool(enc.feature_map(image), image)[0].numpy(), atol=1e-5)
    assert np.array_equal(objects[0], store.episode(int(store.train_episodes[0]), "object_state")[0])
    with pytest.raises(KorolError, match="pool: keypoints"):
        encode_episodes(ObjectEncoder(4, 8, 32, 0, "resnet18"), store, store.train_episodes, False, layer="keypoints")


def test_the_probe_reads_every_kth_frame_and_the_demos_first_frames(tmp_path: Path) -> None:
    """``probe_frame_every: k`` probes every k-th frame of each episode, its first included, and
    the frames are those of the full encoding; the keypoint layer and the feature come from one
    pass and equal their separate encodings; ``demo_first_frames`` is the probe of the episodes'
    first frames alone (fitted on the training demos', scored on the held-out ones)."""
    from types import SimpleNamespace

    import torch

    from korol.evaluation.probe import Prober, encode_episodes, encode_layers, linear_probe
    from korol.models.encoder import ObjectEncoder

    store = open_store(make_blob_store(tmp_path, episodes=24, steps=6))
    torch.manual_seed(0)
    enc = ObjectEncoder(4, 8, 32, 0, "resnet18", stages=2, pool="keypoints", keypoints=6,
                        keypoint_depth=True, norm="group")
    episodes = store.train_episodes
    every_frame, objects = encode_episodes(enc, store, episodes, with_dct=False)
    layers, sub_objects, starts = encode_layers(enc, store, episodes, False, ("feature", "keypoints"), every=4)
    lengths = [len(store.episode(int(e), "object_state")) for e in episodes]
    rows = np.concatenate([offset + np.arange(0, n, 4) for offset, n in zip(np.cumsum([0] + lengths[:-1]), lengths)])
    assert np.allclose(layers["feature"], every_frame[rows], atol=1e-5)
    assert np.array_equal(sub_objects, objects[rows])
    assert np.allclose(layers["keypoints"], encode_episodes(enc, store, episodes, False, layer="keypoints", every=4)[0])
    first_rows = np.cumsum([0] + lengths[:-1])
    assert np.allclose(layers["feature"][starts], every_frame[first_rows], atol=1e-5)
    with pytest.raises(KorolError, match="stride 0"):
        encode_layers(enc, store, episodes, False, every=0)

    spec = SimpleNamespace(object_state_names=("blob_x", "blob_y"))  # what the probe reads of a task spec
    prober = Prober(spec, store, 1e-3, every=4)
    probes = prober.probe(enc, with_dct=False)
    val, val_y, val_first = encode_layers(enc, store, store.val_episodes, False, every=4)
    expected = linear_probe(layers["feature"][starts], sub_objects[starts], val["feature"][val_first],
                            val_y[val_first], 1e-3, names=spec.object_state_names).as_dict()
    assert probes["demo_first_frames"] == expected and set(probes) == {"feature", "keypoints", "demo_first_frames"}


# --- the report ------------------------------------------------------------------------------


def _metrics(path: Path, task: str, method: str, rates: dict[str, float], replan: int = 0) -> None:
    data = {"task": task, "method": method, "distributions": list(rates),
            "reference": method in ("mean-plan", "nearest-demo")}
    for d, rate in rates.items():
        data[d] = {"cases": 10, "successes": int(10 * rate), "success_rate": rate,
                   "ci95_low": max(rate - 0.2, 0), "ci95_high": min(rate + 0.2, 1),
                   "margin_mean": 1.0 + rate, "plan_rms_mean": None if replan else 0.1,
                   "plan_final_rms_mean": None, "expert_success_rate": None if replan else 0.9,
                   "expert_margin_mean": None if replan else 1.5, "replan_every": replan}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _write_suite(metrics: Path, task: str = "door") -> None:
    _metrics(metrics / task / "kodex.json", task, "kodex", {"paper": 0.7, "env": 1.0})
    data = json.loads((metrics / task / "kodex.json").read_text())
    data["provenance"] = {"commit": "abc", "cpu": "test-cpu", "cores": 2, "threads": 1, "date": "2026-01-01T00:00:00Z",
                          "wall_s": 12.5}
    (metrics / task / "kodex.json").write_text(json.dumps(data))
    (metrics / task / "kodex_train.json").write_text(json.dumps({"provenance": {"wall_s": 3.0}}))
    _metrics(metrics / task / "kodex_closed_loop.json", task, "kodex", {"paper": 0.5, "env": 0.8}, 10)
    _metrics(metrics / task / "mean-plan.json", task, "mean-plan", {"paper": 0.3, "env": 0.9})
    (metrics / task / "probe.json").write_text(json.dumps({"variants": {
        "korol": {"trained": {"mean_r2": 0.61}, "untrained": {"mean_r2": 0.25}}}}))
    _metrics(metrics / task / "korol.json", task, "korol", {"paper": 0.4, "env": 1.0})


def test_report_rows_and_table(tmp_path: Path) -> None:
    _write_suite(tmp_path)
    rows, missing = collect(tmp_path, ["door"], ["kodex", "korol", "mean-plan", "nearest-demo"], ["kodex"])
    assert missing == [tmp_path / "door" / "nearest-demo.json"]
    assert [(r.method, r.mode) for r in rows] == [
        ("kodex", "open loop"), ("kodex", "closed loop (10)"), ("korol", "open loop"),
        ("mean-plan", "reference"), ("expert", "expert")]
    assert rows[2].probe == (0.61, 0.25)
    assert rows[-1].by_distribution["paper"]["success_rate"] == 0.9
    table = markdown(rows, {"door": "final hinge angle"})
    assert "| kodex | open loop | 70% (50%-90%) | 1.7 | 0.1 | 100% (80%-100%) | 2 | 0.1 | - |" in table
    assert "| korol | open loop | 40% (20%-60%) |" in table and "0.61 / 0.25" in table


def test_report_cli_writes_tables_chart_and_readme_block(tmp_path: Path, repo: Path) -> None:
    metrics = tmp_path / "metrics"
    _write_suite(metrics)
    _metrics(metrics / "door" / "nearest-demo.json", "door", "nearest-demo", {"paper": 0.5, "env": 1.0})
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{BEGIN}\nold\n{END}\n\nafter\n")
    args = ["report", "--metrics", str(metrics), "--out", str(tmp_path / "reports"),
            "--chart", str(tmp_path / "success.png"), "--curves", str(tmp_path / "curves"),
            "--loss-chart", str(tmp_path / "loss.png"), "--params", str(repo / "params.yaml"),
            "--set", "base.tasks=[door]", "--set", "base.methods=[kodex,korol,mean-plan,nearest-demo]",
            "--set", "base.closed_loop=[kodex]", "--set", "base.multi_task=[]"]
    result = CliRunner().invoke(app, [*args, "--readme", str(readme)])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "reports" / "results.md").read_text()
    assert "### door" in text and "nearest-demo" in text
    assert "old" not in readme.read_text() and "after" in readme.read_text() and "### door" in readme.read_text()
    lines = (tmp_path / "reports" / "results.csv").read_text().splitlines()
    assert lines[0].startswith("task,method,mode,distribution") and len(lines) == 1 + 6 * 2
    import csv

    table = list(csv.DictReader(lines))
    kodex = [r for r in table if r["method"] == "kodex" and r["mode"] == "open loop"]
    assert kodex[0]["cpu"] == "test-cpu" and kodex[0]["evaluate_wall_s"] == "12.5" and kodex[0]["train_wall_s"] == "3.0"
    assert all(r["cpu"] == "" for r in table if r["method"] == "korol")  # a file from before provenance
    assert (tmp_path / "success.png").stat().st_size > 5000

    (metrics / "door" / "korol.json").unlink()
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "missing metrics files" in result.output
    assert len([ln for ln in result.output.splitlines() if ln.strip()]) == 1


def test_replace_block_needs_both_markers() -> None:
    assert replace_block(f"a\n{BEGIN}\nx\n{END}\n", "new") == f"a\n{BEGIN}\nnew\n{END}\n"
    with pytest.raises(KorolError, match="no '<!-- report:begin -->'"):
        replace_block("no markers", "new")


def test_a_curve_leaves_out_the_epochs_without_validation() -> None:
    # as korol.atomic.write_csv writes a float('nan')
    table = [{"epoch": "0", "val_loss": "3.0"}, {"epoch": "1", "val_loss": "nan"}, {"epoch": "2", "val_loss": "nan"},
             {"epoch": "5", "val_loss": "2.5"}]
    assert curve_points(table, "val_loss") == ([0, 5], [3.0, 2.5])
