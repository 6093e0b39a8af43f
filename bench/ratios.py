"""Benchmark: each hot path of the pipeline against its physical limit on this machine, as a ratio.

Usage: ``python bench/ratios.py [--task door] [--kinova insertion] [--demos 5] [--cases 10]``
(after ``make repro``: it reads the default profile's stores and checkpoints). One process,
workers 1, so every figure is one core's; the ratio is the limit's time over the measured time
(1.00: nothing but the limit; 0.25: the limit is a quarter of the time).

* **KOROL training step** against the encoder's own forward + backward of the same batch
  (``bench/korol_step.py``).
* **Demo generation** (``generate_demos``: expert, simulation, rendering, episode files) against
  the raw simulation and rendering of as many steps and frames: ``mj_step`` times the env's
  substeps per step, and one RGB-D render per frame.
* **Evaluation** (``evaluate``: the variant's plan, its execution through the controller or OSC,
  the expert's own rollout of the case for the plan error) against the raw ``mj_step`` of the
  case's steps. The per-case parts are printed beside it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from korol.config import load_params  # noqa: E402
from korol.evaluation.evaluate import CaseRunner, EvalConfig, evaluate  # noqa: E402
from korol.experts import make_expert  # noqa: E402
from korol.experts.generate import DemoConfig, generate_demos  # noqa: E402
from korol.tasks import get_task  # noqa: E402
from korol.evaluation.variant import expert_options, run_settings  # noqa: E402
from stages import paths  # noqa: E402


def _mujoco_handles(env):
    """The env's MuJoCo model and data (ADROIT envs: ``model``/``data``; Kinova: ``_model``/``_data``)."""
    model = getattr(env, "model", None) or getattr(env, "_model")
    data = getattr(env, "data", None) or getattr(env, "_data")
    return model, data


def raw_costs(task: str, image_size: int, seed: int = 0) -> dict[str, float]:
    """Seconds of one ``mj_step`` (the median of five passes over the same states), mj_steps per
    env step, seconds of one RGB-D render, measured on the states of an expert rollout (contacts
    and all) of case ``seed``."""
    import mujoco

    spec = get_task(task)
    expert = make_expert(spec)
    with spec.make_env(image_size=image_size) as env:
        env.reset(seed)
        expert.reset(env, seed)
        model, data = _mujoco_handles(env)
        states, substeps = [], []
        for _ in range(spec.horizon):
            before = data.time
            env.step(np.asarray(expert.act(env), np.float64))
            substeps.append(round((data.time - before) / model.opt.timestep))
            state = mujoco.MjData(model)
            mujoco.mj_copyData(state, model, data)
            states.append(state)
        env.render()  # the renderer and its GL context first
        per_step = int(np.median(substeps))
        runs = []  # the median of five passes: one pass varied 1.7x between runs of the bench
        replay = [mujoco.MjData(model) for _ in states]  # stepped from the recorded states each pass
        for _ in range(5):
            for copy, state in zip(replay, states):
                mujoco.mj_copyData(copy, model, state)
            start = time.perf_counter()
            for copy in replay:
                for _ in range(per_step):
                    mujoco.mj_step(model, copy)
            runs.append((time.perf_counter() - start) / (len(states) * per_step))
        step_s = float(np.median(runs))
        sample = states[:: max(1, len(states) // 20)]
        start = time.perf_counter()
        for _ in range(3):
            for state in sample:
                mujoco.mj_copyData(data, model, state)
                env.render()
        render_s = (time.perf_counter() - start) / (3 * len(sample))
    return {"step_s": step_s, "substeps": float(per_step), "render_s": render_s}


def bench_generation(task: str, demos: int, image_size: int, raw: dict[str, float]) -> str:
    spec = get_task(task)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        report = generate_demos(task, Path(tmp) / task, DemoConfig(
            num_demos=demos, first_seed=0, max_attempts=10 * demos, image_size=image_size), progress=False)
        wall = time.perf_counter() - start
    per_episode = wall / report.generated
    limit = spec.horizon * raw["substeps"] * raw["step_s"] + (spec.horizon + 1) * raw["render_s"]
    return (f"demo generation ({task}, {image_size}px)".ljust(34)
            + f"{per_episode:8.3f} s/episode  limit {limit:7.3f} s (sim {spec.horizon * raw['substeps'] * raw['step_s']:.3f}"
            f" + render {(spec.horizon + 1) * raw['render_s']:.3f})  ratio {limit / per_episode:5.2f}"
            f"  ({report.generated} rolled out, {len(report.kept)} kept)")


def bench_evaluation(task: str, method: str, cases: int, params, raw: dict[str, float]) -> str:
    spec = get_task(task)
    _, controller_state, agent = run_settings(params, method, task, closed_loop=False)
    # as the evaluate stage runs it: the expert's runs read from expert_runs' file where there is one
    stored = paths.expert_runs(task)
    cfg = EvalConfig(task=task, method=method, model=str(paths.model(task, method)),
                     controller=str(paths.controller(task)) if spec.actuation == "inverse_dynamics" else None,
                     controller_state=controller_state, agent=agent,
                     image_size=params.generate_demos.image_size, distribution="env", expert_reference=True,
                     expert_runs=str(stored) if stored.is_file() else None,
                     expert_options=expert_options(params))
    seeds = list(range(params.evaluate.first_seed, params.evaluate.first_seed + cases))
    start = time.perf_counter()
    res = evaluate(cfg, seeds, workers=1, progress=False)
    per_case = (time.perf_counter() - start) / cases
    expert = 0.0
    if cfg.expert_runs is None:  # rolled out in each case: its share on its own, the same cases
        runner = CaseRunner(cfg)
        try:
            start = time.perf_counter()
            for seed in seeds:
                runner.run_expert(seed, spec.horizon)
            expert = (time.perf_counter() - start) / cases
        finally:
            runner.close()
    limit = spec.horizon * raw["substeps"] * raw["step_s"]
    plan, sim = res["mean_plan_s"], res["mean_sim_s"]
    source = f"the expert's rollout {expert:.3f} s" if cfg.expert_runs is None else f"the expert's runs read from {stored}"
    return (f"evaluation ({task}, {method})".ljust(34)
            + f"{per_case:8.3f} s/case     limit {limit:7.3f} s (mj_step x {spec.horizon * raw['substeps']:.0f})"
            f"  ratio {limit / per_case:5.2f}  (plan {plan:.3f} s, execution {sim:.3f} s, {source}, "
            f"set-up and the rest {per_case - plan - sim - expert:.3f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="door")
    parser.add_argument("--kinova", default="insertion", help="a Kinova task too ('' for none)")
    parser.add_argument("--methods", default="kodex,korol")
    parser.add_argument("--demos", type=int, default=5)
    parser.add_argument("--cases", type=int, default=10)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--steps", type=int, default=10, help="training steps timed")
    args = parser.parse_args()

    import torch

    from korol_step import measure

    params = load_params(args.params)
    size = params.generate_demos.image_size
    print(f"one process, {torch.get_num_threads()} torch threads for training, 1 for simulation; "
          "ratio = the limit's time / the measured time")
    torch.set_num_threads(2)
    m = measure(str(paths.dataset(args.task)), args.params, args.steps)
    print(f"KOROL training step ({args.task})".ljust(34)
          + f"{m['step_s'] * 1e3:8.1f} ms/batch   limit {m['encoder_s'] * 1e3:7.1f} ms (encoder forward+backward)"
          f"  ratio {m['encoder_s'] / m['step_s']:5.2f}  ({m['setup']})", flush=True)
    torch.set_num_threads(1)
    for task in [args.task, *([args.kinova] if args.kinova else [])]:
        raw = raw_costs(task, size)
        print(f"  {task}: mj_step {raw['step_s'] * 1e6:.0f} us x {raw['substeps']:.0f} per env step, "
              f"RGB-D render {raw['render_s'] * 1e3:.1f} ms at {size}px", flush=True)
        print(bench_generation(task, args.demos, size, raw), flush=True)
        for method in args.methods.split(","):
            if paths.model(task, method).is_file():
                print(bench_evaluation(task, method, args.cases, params, raw), flush=True)


if __name__ == "__main__":
    main()
