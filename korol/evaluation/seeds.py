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
import subprocess
import tarfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from korol.config import find_dotted
from korol.errors import KorolError
from korol.evaluation.report import collect

__all__ = ["PAPER_KINOVA", "PAPER_TABLE_1", "SeedRow", "aggregate", "current_outputs", "experiment_metrics", "fill_in", "markdown",
           "paper_value", "read_csv", "write_csv"]

CSV_COLUMNS = ["task", "method", "mode", "distribution", "seed", "cases", "success_rate"]

# The paper's Table 1 (success %, 200 unseen cases, mean of 5 seeds), (10 demos, 200 demos),
# by the variant that runs each row here (../shared/notes/baselines.md has the whole table).
PAPER_TABLE_1: dict[str, dict[str, tuple[float, float]]] = {
    "bc-gt": {"door": (0, 96.1), "tool": (0, 49.5), "relocation": (0, 48.1), "reorientation": (19.4, 67.8)},
    "ndp-gt": {"door": (5.2, 99.9), "tool": (30.2, 96.9), "relocation": (1.9, 99.8), "reorientation": (21.6, 64.6)},
    "dp-gt": {"door": (97.5, 100), "tool": (99.4, 100), "relocation": (59.6, 99.2), "reorientation": (83.8, 93.3)},
    "kodex": {"door": (99.6, 100), "tool": (100, 100), "relocation": (77.0, 95.6), "reorientation": (7.6, 83.6)},
    "bc-image": {"door": (0, 0), "tool": (0, 0), "relocation": (0, 0), "reorientation": (0, 0)},
    "ndp-image": {"door": (0, 99.3), "tool": (0, 96.2), "relocation": (0, 92.7), "reorientation": (25.3, 67.7)},
    "dp-image": {"door": (93.2, 99.9), "tool": (97.8, 99.7), "relocation": (86.4, 100), "reorientation": (31.5, 33.0)},
    "korol": {"door": (98.6, 99.9), "tool": (94.3, 100), "relocation": (99.8, 100), "reorientation": (55.6, 86.4)},
}
PAPER_TABLE_1["korol-reference"] = PAPER_TABLE_1["korol-average"] = PAPER_TABLE_1["korol"]
# The paper's real-robot table (successes of 20 cases on a Kinova arm, one run), (20 demos, 50
# demos), in %, by the variants that run each row in our simulated tasks: its NDP and Diffusion
# Policy rows stand beside both observations of ours (the paper trains them as in its simulation).
_KINOVA_COUNTS = {
    "korol": {"toy-relocation": (20, 20), "pickup": (17, 19), "insertion": (11, 14)},
    "ndp": {"toy-relocation": (10, 11), "pickup": (0, 0), "insertion": (0, 0)},
    "dp": {"toy-relocation": (0, 13), "pickup": (2, 7), "insertion": (5, 9)},
}
PAPER_KINOVA: dict[str, dict[str, tuple[float, float]]] = {
    variant: {t: (5.0 * a, 5.0 * b) for t, (a, b) in _KINOVA_COUNTS[row].items()}
    for variant, row in (("korol", "korol"), ("korol-average", "korol"), ("ndp-gt", "ndp"), ("ndp-image", "ndp"), ("dp-gt", "dp"),
                         ("dp-image", "dp"))}
# each table with the demo counts of its columns, in their order
_PAPER_COLUMNS = ((PAPER_TABLE_1, (10, 200)), (PAPER_KINOVA, (20, 50)))


def paper_value(variant: str, task: str, demos: int | None) -> float | None:
    """The paper's success % of ``variant`` on ``task`` at ``demos`` training demos (Table 1 at 10
    or 200, the real-robot table at 20 or 50); None where the paper has no such value."""
    for table, counts in _PAPER_COLUMNS:
        if task in table["korol"]:
            value = table.get(variant, {}).get(task)
            return value[counts.index(demos)] if value is not None and demos in counts else None
    return None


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
        closed_loop: Sequence[str] = ()) -> tuple[dict[str, list[str]], list[str]]:
    """Return ``{task: variants of methods}`` that an experiment evaluated, and the variants of
    ``closed_loop`` it also ran re-planning, by its own ``params.yaml`` beside its ``metrics/`` (a
    profile may have gained tasks or variants since it ran: a first try with ``--set
    base.tasks=[door]``); all of them when that file, or its list, is not there."""
    base = run_base(folder) or {}
    ran_tasks, ran_methods = set(base.get("tasks", tasks)), set(base.get("methods", methods))
    ran_closed = set(base.get("closed_loop", closed_loop))
    evaluated = [m for m in methods if m in ran_methods]
    return {t: evaluated for t in tasks if t in ran_tasks}, [m for m in closed_loop if m in ran_closed]


def aggregate(runs: Mapping[int, Path], tasks: Sequence[str], methods: Sequence[str],
              closed_loop: Sequence[str] = (),
              only: Mapping[int, Mapping[str, Sequence[str]]] | None = None) -> list[SeedRow]:
    """Return one row per (task, method, mode, distribution) over the seeds of ``runs``; a
    missing metrics file of a variant that the experiment ran is an error naming it (one it did
    not run, by its own params, leaves its row without that seed). ``only`` restricts a seed to
    ``{task: variants}`` (a run part-way through)."""
    only = only or {}
    table: dict[tuple[str, str, str, str], SeedRow] = {}
    for seed, folder in sorted(runs.items()):
        evaluated, ran_closed = ran(Path(folder), tasks, methods, closed_loop)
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
        out.write("| " + " | ".join(header) + " |\n|" + " --- |" * len(header) + "\n")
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
            out.write("| " + " | ".join(cells) + " |\n")
        out.write("\n")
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


_ABSENT = object()


def _param(tree: Any, dotted: str) -> Any:
    """``tree``'s value at a dotted key as dvc.lock names params (``evaluate.cases``), or ``_ABSENT``."""
    value, missing = find_dotted(tree, dotted)
    return _ABSENT if missing else value


def current_outputs(root: Path) -> set[Path]:
    """The output files of ``root``'s DVC pipeline (a copy of the repository that ran a profile
    with ``dvc repro``) that their stage's lock entry vouches for: the file has the locked hash,
    the stage's params in the lock equal ``root/params.yaml``'s, and each of its file deps has
    its locked hash. A metrics file left from an earlier checkout (another seed, the default
    profile's committed files) fails one of these; folder deps (code) are not hashed here."""
    import yaml
    from dvc_data.hashfile.hash import file_md5  # DVC's own hash, what it writes into dvc.lock

    root = Path(root)
    params = yaml.safe_load((root / "params.yaml").read_text()) or {}
    hashes: dict[Path, str | None] = {}

    def same(path: str, md5: str) -> bool:
        file = root / path
        if file not in hashes:
            hashes[file] = file_md5(str(file)) if file.is_file() else None
        return hashes[file] == md5

    current: set[Path] = set()
    for lock in [root / "dvc.lock", *sorted((root / "pipelines").glob("*/dvc.lock"))]:
        if not lock.is_file():
            continue
        for entry in ((yaml.safe_load(lock.read_text()) or {}).get("stages") or {}).values():
            outs = [o for o in entry.get("outs") or () if not str(o.get("md5", "")).endswith(".dir")]
            locked = (entry.get("params") or {}).get("params.yaml") or {}
            if not outs or any(_param(params, key) != value for key, value in locked.items()):
                continue
            deps = [d for d in entry.get("deps") or () if not str(d.get("md5", "")).endswith(".dir")]
            if all(same(d["path"], d["md5"]) for d in deps):
                current |= {root / o["path"] for o in outs if same(o["path"], o["md5"])}
    return current


def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise KorolError(f"git {' '.join(args[:2])} in {repo}: {done.stderr.strip().splitlines()[-1:]}")
    return done.stdout


def experiment_metrics(repo: Path, names: Mapping[int, str], into: Path, metrics: str = "metrics",
                       missing_ok: bool = False) -> dict[int, Path]:
    """Extract ``metrics/`` and ``params.yaml`` of each seed's DVC experiment (the newest of that
    name) into ``into/<name>/`` and return ``{seed: its metrics folder}``; an experiment not found is an error, or with
    ``missing_ok`` left out."""
    refs: dict[str, tuple[int, str]] = {}
    listing = _git(repo, "for-each-ref", "refs/exps", "--format=%(refname) %(objectname) %(committerdate:unix)")
    for line in listing.splitlines():
        ref, sha, when = line.split()
        name = ref.rsplit("/", 1)[-1]
        if name not in refs or int(when) > refs[name][0]:
            refs[name] = (int(when), sha)
    absent = [n for n in names.values() if n not in refs]
    if missing_ok:
        names = {seed: n for seed, n in names.items() if n in refs}
    elif absent:
        raise KorolError(f"no DVC experiment named {', '.join(absent)} in {repo} (dvc exp list shows "
                         "what there is; korol-stage profile makes them)")
    out = {}
    for seed, name in names.items():
        folder = into / name
        folder.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", refs[name][1], metrics,
                                  "params.yaml"], capture_output=True)  # its params: what it ran
        if archive.returncode != 0:
            raise KorolError(f"experiment {name} has no {metrics}/ in its commit")
        with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
            tar.extractall(folder, filter="data")
        out[seed] = folder / metrics
    return out
