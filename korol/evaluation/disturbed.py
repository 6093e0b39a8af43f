"""A planner under disturbance: open loop, re-planning every k steps and event-triggered
re-planning, each on the same cases with and without the case's disturbance, beside the task
expert under the same disturbance (``korol-stage evaluate-disturbed``).

The disturbance (``korol.tasks.disturbance``) moves the task's object or goal once, at a step
and by an offset drawn from the case seed, so every row and the expert meet the same move. The
event trigger (``korol.rollout.trigger``) is calibrated on the model's training store. Each row
records success, re-plans per episode (the agent's calls after the first) and the decision's
milliseconds per control step (encode, plan or re-plan, the controller; not the simulator).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from korol.atomic import write_json
from korol.errors import KorolError
from korol.evaluation.evaluate import EvalConfig, calibrate_trigger, evaluate
from korol.evaluation.variant import expert_options, run_settings
from korol.provenance import stamp
from korol.tasks import get_task
from korol.tracking import make_tracker

__all__ = ["ROWS", "evaluate_disturbed"]

ROWS = ("open", "every_k", "event")  # open loop, re-planning every k steps, event-triggered
SUMMARY = ("success_rate", "cases", "replans_mean", "ms_per_step", "ms_per_step_max", "control_hz")


def _summary(results: dict[str, Any]) -> dict[str, Any]:
    out = {k: results[k] for k in SUMMARY}
    triggered = [c["triggered"] for c in results["per_case"] if c.get("triggered") is not None]
    if triggered:
        out["triggered_mean"] = sum(map(len, triggered)) / len(triggered)
    return out


def evaluate_disturbed(p: Any, task: str, method: str, model: Path, controller: Path, dataset: Path,
                       out: Path, video_dir: Path, seeds: list[int], workers: int,
                       expert_runs: Path | None = None, backend: str | None = None,
                       track: bool = True) -> dict[str, Any]:
    """Run the rows of the module docstring for variant ``method`` on ``seeds`` of the first of
    ``evaluate.distributions``, with and without the disturbance; write and return the results."""
    started = time.perf_counter()
    cfg, spec = p.evaluate, get_task(task)
    if not model.is_file():
        raise KorolError(f"{model}: model checkpoint not found (run korol-stage train --task {task} --method {method})")
    if spec.actuation == "inverse_dynamics" and not controller.is_file():
        raise KorolError(f"{controller}: controller not found (run korol-stage train-controller --task {task})")
    _, controller_state, agent = run_settings(p, method, task, closed_loop=False)
    k, _, _ = run_settings(p, method, task, closed_loop=True)
    distribution = cfg.distributions[0]
    base = EvalConfig(task=task, method=method, model=str(model), controller=str(controller),
                      controller_state=controller_state, agent=agent, image_size=p.generate_demos.image_size,
                      horizon=cfg.horizon, distribution=distribution, expert_options=expert_options(p),
                      trigger_quantile=cfg.trigger_quantile, trigger_calibration=cfg.trigger_calibration,
                      dataset=str(dataset), video_every=cfg.video_frame_every)
    trigger = calibrate_trigger(base)  # raises for a planner that predicts nothing it could watch
    configs = {"open": replace(base, trigger=None, trigger_quantile=0.0),
               "every_k": replace(base, trigger=None, trigger_quantile=0.0, replan_every=k),
               "event": replace(base, trigger=trigger)}
    moved = spec.adapter_class().disturbance
    if moved is None:
        raise KorolError(f"{task}: this task defines no disturbance (korol/tasks/disturbance.py)")
    results: dict[str, Any] = {
        "task": task, "method": method, "distribution": distribution, "replan_every": k,
        "disturbance": {"moves": moved.moves, "window": list(moved.window), "magnitude": [list(m) for m in moved.magnitude]},
        "trigger": trigger.describe(), "rows": {}, "per_case": {}}
    with make_tracker(task, f"evaluate-disturbed-{method}", enabled=track, stage="evaluate_disturbed",
                      method=method) as tracker:
        tracker.log_params({"task": task, "method": method, "distribution": distribution, "cases": len(seeds),
                            "replan_every": k, **{f"trigger_{key}": v for key, v in trigger.describe().items()}})
        for row in ROWS:
            for disturbed in (True, False):
                # the expert's own run of each case, disturbed alike, once (with the open-loop row)
                expert = row == "open"
                run = replace(configs[row], perturb=disturbed, expert_reference=expert,
                              expert_runs=str(expert_runs) if expert and expert_runs and not disturbed else None)
                res = evaluate(run, seeds, workers=workers, videos=cfg.videos if disturbed else 0,
                               video_dir=video_dir / row if disturbed else None, progress=False, backend=backend)
                key = "disturbed" if disturbed else "undisturbed"
                results["rows"].setdefault(row, {})[key] = _summary(res)
                results["per_case"].setdefault(row, {})[key] = res["per_case"]
                if expert:
                    results.setdefault("expert", {})[key] = res["expert_success_rate"]
                tracker.log_metrics({f"{row}.{key}.{m}": v for m, v in results["rows"][row][key].items()
                                     if v is not None})
                print(f"{task}: {method} {row.replace('_', ' ')} {key}: {res['successes']}/{res['cases']} "
                      f"({res['success_rate']:.1%}), {res['replans_mean']:.2f} re-plans, "
                      f"{res['ms_per_step']:.2f} ms per step", flush=True)
        results["provenance"] = stamp(started)
        write_json(out, results, kind="evaluate-disturbed")
        tracker.log_artifact(out)
    return results
