"""Which parts of the paper korol reproduces, and how closely: the README's generated table.

Each row is one result of the paper (``PARTS``) beside what korol measured for it here, read
from the report CSVs (``reports/results.csv`` of the default profile, ``reports/<profile>.csv``
of a profile's experiments). A row whose files are absent says so; it never shows a number that
was not measured. Success rates are in percent, on two case distributions: ``reference`` (the
reference code's own test cases, where the paper's numbers come from; the headline and the gap)
and ``paper`` (the appendix's ranges). A profile's value is the mean over the seeds that ran,
their count beside it.

Where a task's reference cases are drawn from the same ranges as the simulator's own (``env``:
door, tool and reorientation; ``tests/test_tasks.py`` checks each draw) and a variant was not
evaluated on the reference cases, its ``env`` rate stands in, marked ``*``: other cases of the
same ranges. On the Kinova tasks the reference cases are the env cases (``TaskSpec.drawn``).
"""

from __future__ import annotations

import csv
import statistics
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from korol.reporting.paper import PAPER_MULTI, paper_value
from korol.reporting.table import markdown_table

__all__ = ["BEGIN", "END", "PARTS", "Part", "markdown"]

BEGIN, END = "<!-- reproduced:begin -->", "<!-- reproduced:end -->"
ADROIT = ("door", "tool", "relocation", "reorientation")
KINOVA = ("toy-relocation", "pickup", "insertion")
@dataclass(frozen=True)
class Part:
    """One result of the paper; ``source`` is ``(csv stem, variant)`` of the measurement, or
    None where nothing here measures it yet (``note`` says why)."""

    label: str
    tasks: tuple[str, ...]
    paper: dict[str, float] | None
    source: tuple[str, str] | None
    note: str
    points: tuple[str, ...] = ()  # a sweep's labels: then the cells are these points on tasks[0]


M_POINTS = tuple(f"refit_every={m}" for m in (1, 10, 20, 50, 100, 0))


def _paper(variant: str, demos: int, tasks: tuple[str, ...] = ADROIT) -> dict[str, float]:
    """The paper's success % of ``variant`` at ``demos`` on each of ``tasks`` it reports."""
    values = {t: paper_value(variant, t, demos) for t in tasks}
    return {t: v for t, v in values.items() if v is not None}


def _ten(row: str, variant: str, note: str, paper_row: str | None = None) -> Part:
    """A row of Table 1's 10-demo column, measured by profile paper-10's ``variant``."""
    return Part(f"Table 1, 10 demos: {row}", ADROIT, _paper(paper_row or variant, 10), ("paper-10", variant), note)


def _kinova(demos: int, row: str, variant: str, profile: str | None, note: str) -> Part:
    """A row of the paper's real-robot table (successes of 20 cases) at ``demos`` (20 or 50)."""
    return Part(f"Kinova, {demos} demos: {row} (paper: real robot, 20 cases)", KINOVA, _paper(variant, demos, KINOVA),
                (profile, variant) if profile else None, note)


def _default(row: str, variant: str, note: str = "make repro") -> Part:
    """A row of Table 1's 200-demo column beside the default profile's run of ``variant`` (25 demos,
    20 of them training)."""
    return Part(f"20 training demos, default profile: {row} (paper: 200 demos)", ADROIT, _paper(variant, 200),
                ("results", variant), note)


PARTS: tuple[Part, ...] = (
    _ten("KOROL", "korol-reference", "profile paper-10: the reference schedule at 64 px", paper_row="korol"),
    _ten("KOROL, the default's CPU recipe", "korol",
         "profile paper-10: methods.korol at 64 px, the keypoint encoder (its schedule, departures and "
         "encoder, docs/training.md)"),
    _ten("KOROL, the CPU recipe with the average-pool encoder", "korol-average",
         "profile paper-10: methods.korol-average at 64 px, ResNet-18's global average pool"),
    Part("Table 1, 10 demos: KOROL at 128 px (door)", ("door",), _paper("korol", 10, ("door",)),
         ("paper-10-128", "korol-reference"), "profile paper-10-128: the reference schedule at 128 px, one seed "
         "(paper-10's seed 0 at 64 px: 35.0)"),
    _ten("KODex", "kodex", "profile paper-10"),
    _ten("NDP w GT", "ndp-gt", "profile paper-10; NDP at its CPU scale (3000 epochs, 60 bases; the reference: 1000, 30)"),
    _ten("Diffusion Policy w GT", "dp-gt",
         "profile paper-10; Diffusion Policy at its CPU scale (U-Net 128/256/512, 667 epochs, DDPM with 10 "
         "steps; the reference: 256/512/1024, 1000, 100)"),
    _ten("BC w GT", "bc-gt",
         "profile paper-10; 1001 epochs on every task (the reference: 2001 on relocation and reorientation)"),
    _ten("BC (image)", "bc-image",
         "profile paper-10; BC on images at its CPU scale (200 epochs, 400 steps; the reference: 1001 epochs)"),
    _ten("NDP (image)", "ndp-image",
         "profile paper-10; NDP on images at its CPU scale (1000 epochs; the reference: 3001)"),
    _ten("Diffusion Policy (image)", "dp-image",
         "profile paper-10; closed loop on images, U-Net 128/256/512, 20 epochs of batch 8 (the reference: "
         "256/512/1024, 500 epochs at 50 demos): undertrained, no CPU scale yet (docs/methods.md)"),
    Part("Table 1, 200 demos: KOROL", ("door", "tool"), _paper("korol", 200, ("door", "tool")),
         ("paper-200", "korol-reference"),
         "profile paper-200: the reference schedule at 64 px, seed 0 (training here: tool 30 min, door 1 h 43 min); "
         "door's paper range is the expert's: it solves 63.0% of those cases, KOROL 89.7% of them and 13.5% of the rest"),
    Part("Table 1, 200 demos: KODex", ("door", "tool"), _paper("kodex", 200, ("door", "tool")),
         ("paper-200", "kodex"), "profile paper-200"),
    Part("Table 1, 200 demos: every row, every task", ADROIT, _paper("korol", 200), None,
         "not run here (profile paper: 256 px, 200 demos, a GPU machine)"),
    _default("KOROL", "korol", "make repro; 64 px, the CPU schedule with the keypoint encoder, 25 cases per draw; "
             "the paper has no 20-demo column on ADROIT"),
    _default("KODex", "kodex"),
    _default("BC w GT", "bc-gt"),
    _default("BC image", "bc-image"),
    _kinova(20, "KOROL", "korol-average", "kinova-20", "profile kinova-20: simulated tasks of ours, 50 cases, 64 px, "
            "the CPU recipe with the average-pool encoder (korol-average)"),
    _kinova(20, "NDP w GT", "ndp-gt", "kinova-20", "profile kinova-20; the paper's NDP row beside our "
            "ground-truth NDP"),
    _kinova(20, "Diffusion Policy w GT", "dp-gt", "kinova-20", "profile kinova-20; the paper's Diffusion Policy "
            "row beside our ground-truth one (its CPU scale, 1,200-1,400 steps)"),
    _kinova(50, "KOROL", "korol-average", "kinova-50", "profile kinova-50: 50 training demos (63 generated), 50 cases, "
            "64 px, the CPU recipe with the average-pool encoder (korol-average)"),
    _kinova(50, "NDP w GT", "ndp-gt", "kinova-50", "profile kinova-50"),
    _kinova(50, "Diffusion Policy w GT", "dp-gt", "kinova-50", "profile kinova-50; its CPU scale, 3,000-3,400 steps, "
            "102-109 min a task (profiles/kinova-50.yaml)"),
    Part("Kinova, default profile: KOROL (20 training demos; paper: 20 demos, real robot, 20 cases)", KINOVA,
         _paper("korol", 20, KINOVA), ("results", "korol"),
         "make repro: 25 generated, 5 held out, 25 cases, the keypoint encoder"),
    Part("Multi-task K_multi, ResNet-18 (paper: 800 demos)", ADROIT, PAPER_MULTI["resnet18"],
         ("multi", "korol-multi"), "profile multi: 4 x 50 demos, 64 px, ResNet-18's average pool, 25 cases per draw"),
    Part("Multi-task K_multi, ResNet-34 (ResNet-50: 100 / 100 / 81.3 / 85.9)", ADROIT, PAPER_MULTI["resnet34"],
         None, "built (korol-multi-34, korol-multi-50), not run here"),
    Part("Ablation of the refit period M (door, 100 epochs; M = 1 / 10 / 20 / 50 / 100 / infinity)", ("door",),
         dict(zip(M_POINTS, (80.4, 87.2, 96.2, 99.9, 99.9, 0.0))), ("m-ablation", "korol-reference"),
         "profile m-ablation: the reference schedule at 10 demos, 64 px, one seed; every M within one "
         "95% interval of mean-plan (docs/training.md)", points=M_POINTS),
    Part("CAM figure (features on the object)", ADROIT, None, None,
         "export-cam draws it and measures it (cam.json: the CAM's share of each scene part); door at 10 demos, "
         "64 px: korol's keypoint encoder puts its CAM on the handle (lift 2.6, the hand 1.4; the average "
         "pool: 0.4 and 0.7), first the handle's hub, then the hand, then the door's edge (docs/training.md)"),
)


def _rates(path: Path, variant: str, distribution: str = "paper") -> tuple[dict[str, float], dict[str, int]]:
    """Return ``{task: mean success %}`` of ``variant`` (open loop) in a report CSV, and
    ``{task: the number of seeds it averages}`` (1 for the default profile's CSV)."""
    by_task: dict[str, list[float]] = defaultdict(list)
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            if row["method"] == variant and row["mode"] == "open loop" and row["distribution"] == distribution:
                by_task[row["task"]].append(100 * float(row["success_rate"]))
    return {t: statistics.fmean(v) for t, v in by_task.items()}, {t: len(v) for t, v in by_task.items()}


# Tasks whose reference cases come from the env's ranges, by another draw (the reference seeds
# its own RandomState): their env rates stand in for reference rates not measured.
ENV_RANGES = ("door", "tool", "reorientation")


def _reference_rates(path: Path, variant: str) -> tuple[dict[str, float], dict[str, int], set[str]]:
    """``_rates`` on the reference cases, the env's standing in where they may (``ENV_RANGES``;
    the Kinova tasks' reference cases are their env cases), and the tasks whose value stands in."""
    rates, seeds = _rates(path, variant, "reference")
    env, env_seeds = _rates(path, variant, "env")
    standing = set()
    for task, value in env.items():
        if task not in rates and (task in ENV_RANGES or task in KINOVA):
            rates[task], seeds[task] = value, env_seeds[task]
            if task in ENV_RANGES:
                standing.add(task)
    return rates, seeds, standing


def _seed_count(columns: tuple[str, ...], seeds: dict[str, int]) -> str:
    """`` (2 seeds)``, or the count of each column where they differ (a run part-way through)."""
    counts = [seeds[c] for c in columns if c in seeds]
    if len(set(counts)) == 1:
        return f" ({counts[0]} seed{'s' if counts[0] != 1 else ''})"
    return " (seeds: " + " / ".join(str(seeds[c]) if c in seeds else "-" for c in columns) + ")"


def _cells(tasks: tuple[str, ...], values: dict[str, float] | None, marked: set[str] = frozenset()) -> str:
    if not values:
        return "-"
    return " / ".join(f"{values[t]:.1f}{'*' if t in marked else ''}" if t in values else "-" for t in tasks)


def _measured(path: Path, part: Part, distribution: str) -> tuple[dict[str, float], dict[str, int], set[str]]:
    """A part's rates on one case distribution (``reference`` or ``paper``), keyed by its columns
    (tasks, or a sweep's points on its task), their seed counts and the columns stood in by env."""
    def one(variant: str):
        return _reference_rates(path, variant) if distribution == "reference" else (*_rates(path, variant), set())

    if not part.points:
        return one(part.source[1])
    rates, seeds, standing = {}, {}, set()
    for point in part.points:
        by_task, n, env = one(f"{part.source[1]} ({point})")
        if part.tasks[0] in by_task:
            rates[point], seeds[point] = by_task[part.tasks[0]], n[part.tasks[0]]
            if part.tasks[0] in env:
                standing.add(point)
    return rates, seeds, standing


def markdown(reports: Path) -> str:
    """Return the table of ``PARTS`` with what ``reports`` (the folder of the CSVs) holds."""
    lines = [
        "Success %, tasks in the order of the second column, on the reference code's own test cases "
        "(the gap is theirs) and on the paper's appendix ranges; * marks the env's cases standing in "
        "for the reference's where both draw from the same ranges (door, tool, reorientation). Written by "
        "`korol-stage report --readme README.md` from `reports/*.csv`.",
        "",
    ]
    table = []
    for part in PARTS:
        cells, gap, how = {"reference": "-", "paper": "-"}, "-", part.note
        path = reports / f"{part.source[0]}.csv" if part.source else None
        columns = part.points or part.tasks
        if path is not None and path.is_file():
            for distribution in cells:
                rates, seeds, standing = _measured(path, part, distribution)
                if not rates:
                    continue
                cells[distribution] = _cells(columns, rates, standing)
                if part.source[0] != "results":
                    cells[distribution] += _seed_count(columns, seeds)
                if distribution == "reference" and part.paper:
                    gap = _cells(columns, {t: rates[t] - part.paper[t] for t in rates if t in part.paper})
            if cells == {"reference": "-", "paper": "-"}:
                how = f"{how}; not in {path.name} yet"
        elif path is not None:
            how = f"{how}; {path.name} not made yet"
        table.append([part.label, ", ".join(part.tasks), _cells(columns, part.paper), cells["reference"], gap,
                      cells["paper"], how])
    header = ["part of the paper", "tasks", "paper", "korol, reference cases", "gap (points)", "korol, paper ranges", "how"]
    return "\n".join(lines) + "\n" + markdown_table(header, table)
