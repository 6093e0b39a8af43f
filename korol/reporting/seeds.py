"""Results across training seeds, as the paper reports them (Table 1: success over 200 unseen
cases, the mean of 5 seeds): per task, method and case distribution, the mean, standard deviation
and range of the success rates of a profile's runs, beside the paper's value.

A profile's runs are its DVC experiments (``<profile>-seed<k>``, ``korol.profiles``); their
metrics files are read from the experiments' commits (``git archive`` of ``metrics/``), or from
any folders given as ``{seed: metrics folder}``.
"""

from __future__ import annotations

import csv
import io
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from korol.errors import KorolError
from korol.reporting.paper import paper_value
from korol.reporting.report import collect
from korol.reporting.table import markdown_table

__all__ = ["CSV_COLUMNS", "SeedRow", "aggregate", "fill_in", "markdown", "ran", "read_csv", "run_base", "write_csv"]

CSV_COLUMNS = ["task", "method", "mode", "distribution", "seed", "cases", "success_rate"]

@dataclass
class SeedRow:
    """One variant on one task and case distribution, over seeds."""

    task: str
    method: str
    mode: str
    distribution: str
    rates: dict[int, float]  # seed -> success rate
    cases: int | None

    @property
    def mean(self) -> float:
        return statistics.fmean(self.rates.values())

    @property
    def std(self) -> float:
        return statistics.stdev(self.rates.values()) if len(self.rates) > 1 else 0.0


def run_base(folder: Path) -> dict[str, Any] | None:
    """The ``base`` section of the ``params.yaml`` an experiment ran, beside its ``metrics/``
    folder; None when that file is not there."""
    import yaml

    params = Path(folder).parent / "params.yaml"
    if not params.is_file():
        return None
    return (yaml.safe_load(params.read_text()) or {}).get("base") or {}


def ran(folder: Path, tasks: Sequence[str], methods: Sequence[str],
        closed_loop: Sequence[str] = (), multi: Mapping[str, Sequence[str]] | None = None,
        ) -> tuple[dict[str, list[str]], list[str]]:
    """Return ``{task: variants of methods}`` that an experiment evaluated, and the variants of
    ``closed_loop`` it also ran re-planning, by its own ``params.yaml`` beside its ``metrics/`` (a
    profile may have gained tasks or variants since it ran: a first try with ``--set
    base.tasks=[door]``); all of them when that file, or its list, is not there. ``multi`` is
    ``{task: multi-task variants}`` (``base.multi_task`` on each of ``base.multi_tasks``): those
    the run's own ``multi_task`` and ``multi_tasks`` name follow its single-task variants."""
    base = run_base(folder) or {}
    multi = multi or {}
    ran_tasks, ran_methods = set(base.get("tasks", tasks)), set(base.get("methods", methods))
    ran_closed = set(base.get("closed_loop", closed_loop))
    ran_multi = set(base.get("multi_task", [m for ms in multi.values() for m in ms]))
    ran_multi_tasks = set(base.get("multi_tasks", multi))
    evaluated = [m for m in methods if m in ran_methods]
    return ({t: evaluated + [m for m in multi.get(t, ()) if m in ran_multi and t in ran_multi_tasks]
             for t in tasks if t in ran_tasks},
            [m for m in closed_loop if m in ran_closed])


def aggregate(runs: Mapping[int, Path], tasks: Sequence[str], methods: Sequence[str],
              closed_loop: Sequence[str] = (),
              only: Mapping[int, Mapping[str, Sequence[str]]] | None = None,
              multi: Mapping[str, Sequence[str]] | None = None) -> list[SeedRow]:
    """Return one row per (task, method, mode, distribution) over the seeds of ``runs``; a
    missing metrics file of a variant that the experiment ran is an error naming it (one it did
    not run, by its own params, leaves its row without that seed). ``only`` restricts a seed to
    ``{task: variants}`` (a run part-way through); ``multi`` is ``{task: multi-task variants}``
    as ``ran`` takes it (their files are ``<task>/<variant>.json`` too)."""
    only = only or {}
    table: dict[tuple[str, str, str, str], SeedRow] = {}
    for seed, folder in sorted(runs.items()):
        evaluated, ran_closed = ran(Path(folder), tasks, methods, closed_loop, multi)
        for task, ran_methods in evaluated.items():
            if seed in only and task not in only[seed]:
                continue
            variants = [m for m in ran_methods if seed not in only or m in only[seed][task]]
            rows, missing = collect(Path(folder), [task], variants, [m for m in ran_closed if m in variants])
            if missing:
                raise KorolError(f"seed {seed}: missing metrics files (did its experiment finish?): "
                                 + ", ".join(str(m) for m in missing[:3]) + (" ..." if len(missing) > 3 else ""))
            for r in rows:
                for dist, s in r.by_distribution.items():
                    key = (r.task, r.method, r.mode, dist)
                    row = table.setdefault(key, SeedRow(r.task, r.method, r.mode, dist, {}, s.get("cases")))
                    row.rates[seed] = float(s["success_rate"])
    return list(table.values())


def _pct(v: float) -> str:
    return f"{100 * v:.1f}"


def markdown(rows: Sequence[SeedRow], demos: int | None = None,
             paper_rows: Mapping[str, Mapping[str, float]] | None = None) -> str:
    """One table per case distribution: methods x tasks, ``mean ± std`` success (%) over the
    seeds, [min-max], and the paper's value at ``demos`` where it has one (Table 1 at 10 or 200,
    the real-robot table at 20 or 50); ``paper_rows`` gives the paper's value of other rows (a
    profile's swept ones) by label."""
    paper_rows = paper_rows or {}
    out = io.StringIO()
    tasks = list(dict.fromkeys(r.task for r in rows))
    for dist in dict.fromkeys(r.distribution for r in rows):
        sub = [r for r in rows if r.distribution == dist]
        seeds = sorted({s for r in sub for s in r.rates})
        cases = sorted({r.cases for r in sub if r.cases is not None})
        out.write(f"#### case distribution {dist}: success % over seeds {', '.join(map(str, seeds))}"
                  f" ({', '.join(map(str, cases))} cases each)\n\n")
        header = ["method", "mode"] + [t for t in tasks]
        table = []
        for method, mode in dict.fromkeys((r.method, r.mode) for r in sub):
            cells = [method, mode]
            for task in tasks:
                row = next((r for r in sub if (r.method, r.mode, r.task) == (method, mode, task)), None)
                if row is None:
                    cells.append("-")
                    continue
                lo, hi = min(row.rates.values()), max(row.rates.values())
                cell = f"{_pct(row.mean)} ± {_pct(row.std)} [{_pct(lo)}-{_pct(hi)}]"
                if sorted(row.rates) != seeds:  # a run that has not reached this task yet
                    cell += f" seeds {','.join(map(str, sorted(row.rates)))}"
                paper = paper_value(method, task, demos)
                if paper is not None and mode == "open loop":
                    cell += f" (paper {paper:g})"
                elif mode == "open loop" and task in paper_rows.get(method, {}):
                    cell += f" (paper {paper_rows[method][task]:g})"
                cells.append(cell)
            table.append(cells)
        out.write(markdown_table(header, table) + "\n")
    return out.getvalue()


def write_csv(rows: Sequence[SeedRow], path: Path) -> None:
    """Long form: one line per task, method, mode, distribution and seed (written atomically)."""
    from korol import atomic

    atomic.write_csv(path, [dict(zip(CSV_COLUMNS, (r.task, r.method, r.mode, r.distribution, seed, r.cases, rate)))
                            for r in rows for seed, rate in sorted(r.rates.items())], CSV_COLUMNS)


def read_csv(path: Path) -> list[SeedRow]:
    """The rows of a CSV that ``write_csv`` wrote (a report committed earlier), in its order."""
    table: dict[tuple[str, str, str, str], SeedRow] = {}
    with Path(path).open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != CSV_COLUMNS:
            raise KorolError(f"{path}: not a seeds report (columns {reader.fieldnames}, expected {CSV_COLUMNS}); "
                             "move it away to write a new one")
        for n, line in enumerate(reader, start=2):
            try:
                key = (line["task"], line["method"], line["mode"], line["distribution"])
                row = table.setdefault(key, SeedRow(*key, {}, int(line["cases"]) if line["cases"] else None))
                row.rates[int(line["seed"])] = float(line["success_rate"])
            except (TypeError, ValueError):
                raise KorolError(f"{path}, line {n}: expected an integer seed and a success rate, got "
                                 f"{line['seed']!r}, {line['success_rate']!r}") from None
    return list(table.values())


def fill_in(rows: Sequence[SeedRow], recorded: Sequence[SeedRow], keep) -> list[SeedRow]:
    """``rows`` with the seeds of ``recorded`` (a committed report's rows) added where a row has no
    rate of that seed and ``keep(row, seed)`` says so: a report regenerated where some of its
    experiments are gone (DVC keeps them as local git refs) keeps their results instead of
    dropping them. Rows only ``recorded`` has are appended, when ``keep`` allows any seed of theirs."""
    out = {(r.task, r.method, r.mode, r.distribution): r for r in rows}
    for old in recorded:
        key = (old.task, old.method, old.mode, old.distribution)
        for seed, rate in old.rates.items():
            if keep(old, seed) and seed not in (out[key].rates if key in out else {}):
                out.setdefault(key, SeedRow(*key, {}, old.cases)).rates[seed] = rate
    for r in out.values():
        r.rates = dict(sorted(r.rates.items()))
    return list(out.values())
