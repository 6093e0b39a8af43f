"""The comparison report: one table per task from the metrics files of ``evaluate`` and ``probe``.

Rows are the methods (open loop, and closed loop where it ran), the trivial references and the
task's expert on the same cases; columns, per case distribution, the success rate with its
Wilson 95% interval, the mean task margin and the mean plan error against the expert; the
linear probe's R^2 (trained / untrained encoder) for methods with a learned feature. Written as
Markdown and CSV, with a bar chart of the success rates.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from korol.errors import KorolError
from korol.reporting.paper import PAPER_MULTI
from korol.reporting.table import markdown_table

__all__ = ["Row", "bar_chart", "collect", "has_block", "loss_curves", "markdown", "multi_task_markdown", "replace_block",
           "write_csv"]

BEGIN, END = "<!-- report:begin -->", "<!-- report:end -->"


@dataclass
class Row:
    """One method (or reference, or the expert) on one task, per distribution."""

    task: str
    method: str
    mode: str  # "open loop" | "closed loop (k)" | "reference" | "expert"
    by_distribution: dict[str, dict[str, Any]] = field(default_factory=dict)
    probe: tuple[float | None, float | None] | None = None  # (trained, untrained) mean R^2
    # where and when its evaluation (and training) ran: korol.provenance.stamp of the metrics files
    provenance: dict[str, Any] = field(default_factory=dict)


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except json.JSONDecodeError as exc:
        raise KorolError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}); rerun its stage") from None


PROVENANCE = ("commit", "cpu", "cores", "threads", "date")


def _provenance(evaluated: dict[str, Any], trained: dict[str, Any] | None) -> dict[str, Any]:
    """The CSV's provenance columns of a row: its evaluation's commit, CPU, cores, threads, date
    and wall time, and its training's wall time (empty for files written before they were recorded)."""
    ran = evaluated.get("provenance") or {}
    return {**{k: ran.get(k) for k in PROVENANCE}, "evaluate_wall_s": ran.get("wall_s"),
            "train_wall_s": ((trained or {}).get("provenance") or {}).get("wall_s")}


def _summary(res: dict[str, Any]) -> dict[str, Any]:
    keys = ("cases", "successes", "success_rate", "ci95_low", "ci95_high", "margin_mean",
            "plan_rms_mean", "plan_final_rms_mean", "expert_success_rate", "expert_margin_mean",
            "ms_per_step", "control_hz")
    return {k: res.get(k) for k in keys}


def collect(metrics: Path, tasks: Sequence[str], methods: Sequence[str],
            closed_loop: Sequence[str], per_task: Mapping[str, Sequence[str]] | None = None
            ) -> tuple[list[Row], list[Path]]:
    """Return the report rows and the metrics files that were expected but missing.

    ``methods`` are the variants evaluated open loop, ``closed_loop`` those also evaluated
    re-planning, ``per_task`` variants evaluated on some tasks only (the multi-task ones); a
    variant whose method declares itself a reference (``Method.reference``, as its results
    record) is shown as one; the probe R^2 comes from ``<task>/probe.json``.
    """
    rows: list[Row] = []
    missing: list[Path] = []
    for task in tasks:
        expert: Row | None = None
        probe = _read(metrics / task / "probe.json") or {}
        variants = dict(probe.get("variants", {}))
        for method in (per_task or {}).get(task, ()):  # a multi-task variant's own probe file
            variants.update((_read(metrics / task / f"probe_{method}.json") or {}).get("variants", {}))
        probe = {"variants": variants}
        for method in [*methods, *(per_task or {}).get(task, ())]:
            for suffix in ("", "_closed_loop"):
                if suffix and method not in closed_loop:
                    continue
                path = metrics / task / f"{method}{suffix}.json"
                data = _read(path)
                if data is None:
                    missing.append(path)
                    continue
                dists = data.get("distributions")
                if not dists:
                    raise KorolError(f"{path}: no 'distributions' key (written by an older "
                                     "korol-stage evaluate); rerun evaluate")
                replan = data[dists[0]].get("replan_every", 0)
                mode = ("reference" if _reference_method(data) else
                        f"closed loop ({replan})" if replan else "open loop")
                row = Row(task, method, mode, {d: _summary(data[d]) for d in dists},
                          provenance=_provenance(data, _read(metrics / task / f"{method}_train.json")))
                found = probe.get("variants", {}).get(method)
                if found is not None and not suffix:
                    row.probe = (found["trained"]["mean_r2"], found["untrained"]["mean_r2"])
                rows.append(row)
                if expert is None and not suffix and all(
                        data[d].get("expert_success_rate") is not None for d in dists):
                    expert = Row(task, "expert", "expert", {d: {
                        "cases": data[d]["cases"], "success_rate": data[d]["expert_success_rate"],
                        "margin_mean": data[d]["expert_margin_mean"], "plan_rms_mean": 0.0,
                    } for d in dists}, provenance=row.provenance)
        if expert is not None:
            rows.append(expert)
    return rows, missing


def _reference_method(data: dict) -> bool:
    """Whether a metrics file is a reference method's (mean-plan, nearest-demo). The flag is
    ``reference_method``; files written before the ``reference`` case distribution existed call it
    ``reference``, a key that now names that distribution's results."""
    if "reference_method" in data:
        return bool(data["reference_method"])
    return data.get("reference") is True


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


def _num(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def _distributions(rows: Sequence[Row]) -> list[str]:
    seen: list[str] = []
    for row in rows:
        seen += [d for d in row.by_distribution if d not in seen]
    return seen


def markdown(rows: Sequence[Row], margin_rules: dict[str, str] | None = None) -> str:
    """Return one Markdown table per task."""
    out = io.StringIO()
    for task in dict.fromkeys(r.task for r in rows):
        task_rows = [r for r in rows if r.task == task]
        dists = _distributions(task_rows)
        cases = {d: next((r.by_distribution[d].get("cases") for r in task_rows
                          if d in r.by_distribution), None) for d in dists}
        out.write(f"### {task}\n\n")
        if margin_rules and task in margin_rules:
            out.write(f"Margin: {margin_rules[task]}. Plan error: RMS of the planned robot states "
                      "against the expert's own trajectory from the same case. Ms per step: the "
                      "decision's mean wall time per control step (encode, plan, the controller). Cases per "
                      "distribution: " + ", ".join(f"{d} {cases[d]}" for d in dists) + ".\n\n")
        header = ["method", "mode"]
        for d in dists:
            header += [f"{d}: success (95% CI)", f"{d}: margin", f"{d}: plan error"]
        header += ["probe R^2 (trained / untrained)", "ms per step"]
        table = []
        for r in task_rows:
            cells = [r.method, r.mode]
            for d in dists:
                s = r.by_distribution.get(d)
                if s is None:
                    cells += ["-", "-", "-"]
                    continue
                ci = (f" ({_pct(s['ci95_low'])}-{_pct(s['ci95_high'])})"
                      if s.get("ci95_low") is not None else "")
                cells += [_pct(s.get("success_rate")) + ci, _num(s.get("margin_mean")),
                          _num(s.get("plan_rms_mean"))]
            cells.append("-" if r.probe is None else f"{_num(r.probe[0], 2)} / {_num(r.probe[1], 2)}")
            speed = next((s["ms_per_step"] for s in r.by_distribution.values() if s.get("ms_per_step") is not None), None)
            cells.append("-" if speed is None else f"{speed:.2f}")
            table.append(cells)
        out.write(markdown_table(header, table) + "\n")
    return out.getvalue()


def multi_task_markdown(rows: Sequence[Row], tasks: Sequence[str],
                        pairs: Sequence[tuple[str, str | None]]) -> str:
    """Return the multi-task table: each multi-task variant's success per task (open loop),
    beside its single-task counterpart (``pairs``: (multi variant, single variant or None)) on the
    same cases and the paper's multi-tasking table (ResNet-18, 800 demos)."""
    found = {(r.task, r.method): r.by_distribution for r in rows if r.mode == "open loop"}
    dists = _distributions([r for r in rows if r.task in tasks])

    def rate(task: str, name: str, dist: str) -> float | None:
        return found.get((task, name), {}).get(dist, {}).get("success_rate")

    out = io.StringIO()
    out.write(f"### Multi-task: one model on {', '.join(tasks)}\n\n")
    out.write("Success over the same unseen cases as the single-task rows; the single-task variant "
              "trains one model per task on that task's demos only.\n\n")
    table = [[label, d, *(_pct(rate(t, name, d)) for t in tasks)]
             for multi, single in pairs
             for name, label in ((multi, multi), (single, f"{single} (one model per task)")) if name is not None
             for d in dists]
    paper = PAPER_MULTI["resnet18"]
    table.append(["paper: KOROL multi-task, ResNet-18, 800 demos", "paper",
                  *(f"{paper[t]:.1f}%" if t in paper else "-" for t in tasks)])
    out.write(markdown_table(["variant", "distribution", *tasks], table) + "\n")
    return out.getvalue()


def write_csv(rows: Sequence[Row], path: Path) -> None:
    """Write the rows in long form: one line per task, method, mode and distribution, with where
    and when each was measured (commit, CPU, cores, threads, date, the evaluate and train wall
    times); atomically."""
    from korol.atomic import write_csv as write

    fields = ["task", "method", "mode", "distribution", "cases", "successes", "success_rate",
              "ci95_low", "ci95_high", "margin_mean", "plan_rms_mean", "plan_final_rms_mean",
              "probe_r2_trained", "probe_r2_untrained", "ms_per_step", "control_hz", *PROVENANCE,
              "evaluate_wall_s", "train_wall_s"]
    write(path, [{k: v for k, v in {"task": r.task, "method": r.method, "mode": r.mode, "distribution": d, **s,
                                    **r.provenance, "probe_r2_trained": r.probe[0] if r.probe else None,
                                    "probe_r2_untrained": r.probe[1] if r.probe else None}.items() if k in fields}
                 for r in rows for d, s in r.by_distribution.items()], fields)


def _panels(n: int, height: float, columns: int = 4):
    """Return a figure and its first ``n`` axes on a grid of at most ``columns`` per row."""
    import matplotlib.pyplot as plt

    cols = min(n, columns)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, height * rows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def bar_chart(rows: Sequence[Row], path: Path) -> None:
    """Write a PNG of the success rates: one panel per task, bars per method and distribution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(dict.fromkeys(r.task for r in rows))
    dists = _distributions(rows)
    fig, axes = _panels(len(tasks), 3.8)
    width = 0.8 / max(len(dists), 1)
    for ax, task in zip(axes, tasks):
        task_rows = [r for r in rows if r.task == task]
        labels = [r.method if r.mode in ("open loop", "reference", "expert")
                  else f"{r.method}\n{r.mode}" for r in task_rows]
        x = np.arange(len(task_rows))
        for k, d in enumerate(dists):
            rates = [r.by_distribution.get(d, {}).get("success_rate") for r in task_rows]
            values = np.array([np.nan if v is None else 100 * v for v in rates])
            lo = [r.by_distribution.get(d, {}).get("ci95_low") for r in task_rows]
            hi = [r.by_distribution.get(d, {}).get("ci95_high") for r in task_rows]
            err = np.array([[0 if a is None else v - 100 * a for a, v in zip(lo, values)],
                            [0 if b is None else 100 * b - v for b, v in zip(hi, values)]])
            ax.bar(x + (k - (len(dists) - 1) / 2) * width, values, width, yerr=np.nan_to_num(err),
                   capsize=2, label=d)
        ax.set_title(task)
        ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success (%)")
    axes[0].legend(title="cases", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curve_points(table: Sequence[Mapping[str, str]], key: str) -> tuple[list[int], list[float]]:
    """Return the epochs and values of ``key`` in a training-curve table, the empty (NaN) rows
    left out: validation runs every ``validate_every`` epochs, and a line through NaN is not drawn."""
    points = [(int(float(r["epoch"])), float(r[key])) for r in table if math.isfinite(float(r[key]))]
    return [e for e, _ in points], [v for _, v in points]


def loss_curves(curves: dict[str, Path], path: Path) -> None:
    """Write a PNG of KOROL's training curves (``plots/train/<task>/korol.csv``): train and
    validation rollout loss per epoch, one panel per task, a dashed line at every refit of K (as
    the paper's figure "Training and Validation Loss Curves")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = _panels(len(curves), 3.2)
    for ax, (task, csv_path) in zip(axes, curves.items()):
        with csv_path.open() as f:
            table = list(csv.DictReader(f))
        epoch = [int(float(r["epoch"])) for r in table]
        for key in ("train_loss", "val_loss"):
            ax.plot(*curve_points(table, key), "-", label=key.replace("_", " "))
        for e, r in zip(epoch, table):
            if float(r["refit"]):
                ax.axvline(e, color="grey", ls="--", lw=0.8)
        ax.set_title(f"{task} (dashed: refit of K)", fontsize=9)
        ax.set_xlabel("epoch")
        ax.set_ylabel("rollout L1 loss")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def has_block(text: str, begin: str = BEGIN, end: str = END) -> bool:
    """Return whether ``text`` holds a ``begin`` ... ``end`` block."""
    start = text.find(begin)
    return start >= 0 and text.find(end, start) > start


def replace_block(text: str, block: str, begin: str = BEGIN, end: str = END) -> str:
    """Return ``text`` with the part between the markers (the report's by default) replaced by
    ``block``."""
    start = text.find(begin)
    stop = text.find(end, start) if start >= 0 else -1
    if start < 0 or stop < 0:
        raise KorolError(f"no '{begin}' ... '{end}' block to replace: add both markers on lines of their own")
    return text[: start + len(begin)] + "\n" + block.rstrip() + "\n" + text[stop:]


def disturbance_markdown(metrics: Path, tasks: Sequence[str], methods: Sequence[str]) -> str:
    """The disturbance table (``korol-stage evaluate-disturbed``): per task and variant, open loop,
    re-planning every k steps, event-triggered re-planning and the expert, each disturbed and
    undisturbed, with re-plans per episode and the decision's ms per step; empty without results."""
    from korol.reporting.table import markdown_table

    body = []
    for task in tasks:
        for method in methods:
            data = _read(metrics / task / f"{method}_disturbed.json")
            if data is None:
                continue
            rows = data["rows"]
            for row, label in (("open", "open loop"), ("every_k", f"every {data['replan_every']} steps"),
                               ("event", f"event-triggered (q {data['trigger']['quantile']})")):
                d, u = rows[row]["disturbed"], rows[row]["undisturbed"]
                body.append([task, method, label, _pct(d["success_rate"]), _pct(u["success_rate"]),
                             f"{d['replans_mean']:.2f} / {u['replans_mean']:.2f}",
                             f"{d['ms_per_step']:.2f} ({d['ms_per_step_max']:.0f} max)",
                             f"{d['control_hz']:.0f}" if d.get("control_hz") else "-"])
            body.append([task, method, "the expert, same cases", _pct(data["expert"]["disturbed"]),
                         _pct(data["expert"]["undisturbed"]), "-", "-", "-"])
    if not body:
        return ""
    head = ["task", "variant", "execution", "success, disturbed", "undisturbed",
            "re-plans per episode (disturbed / undisturbed)", "ms per step, disturbed", "control rate (Hz)"]
    return ("\n## Under disturbance\n\nEach case's object or goal is moved once, at a step and by an offset drawn "
            "from the case seed (korol/tasks/disturbance.py); the same cases undisturbed beside them. "
            "Milliseconds per step are the decision's (encode, plan or re-plan, the controller), not the "
            "simulator's.\n\n" + markdown_table(head, body) + "\n")


def write_report(p: Any, metrics: Path, out: Path, chart: Path, curves: Path, loss_chart: Path) -> tuple[str, int, bool]:
    """The default report of params ``p``'s tasks and variants from ``metrics``: ``out/results.md``
    and ``results.csv``, the success chart and, where KOROL's curves exist under ``curves``, the
    loss chart. Return the Markdown, the row count and whether the loss chart was drawn."""
    from korol.tasks import get_task

    tasks = list(p.base.tasks)
    rows, missing = collect(metrics, tasks, p.base.methods, p.base.closed_loop, p.base.multi_per_task)
    if missing:
        raise KorolError("missing metrics files (run their evaluate stage first): "
                         + ", ".join(str(m) for m in missing))
    text = markdown(rows, {t: get_task(t).margin_rule for t in tasks})
    if p.base.multi_task:
        pairs = []
        for name in p.base.multi_task:
            single = str(p.methods[name]["method"]).removesuffix("-multi")
            pairs.append((name, single if single in p.base.methods else None))
        text += multi_task_markdown(rows, p.base.multi_tasks, pairs)
    text += disturbance_markdown(metrics, tasks, p.base.disturbed)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    write_csv(rows, out / "results.csv")
    bar_chart(rows, chart)
    korol_curves = {t: curves / t / "korol.csv" for t in tasks if (curves / t / "korol.csv").is_file()}
    if korol_curves:
        loss_curves(korol_curves, loss_chart)
    return text, len(rows), bool(korol_curves)

