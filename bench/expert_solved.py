"""Success on the cases the expert itself solves, and on the ones it does not, over seeds.

The paper's case ranges include cases our DAPG expert fails (door, paper range: 63% of paper-10's
200 cases), so a method that follows the demos well is capped near the expert's rate there. This
splits every evaluated case by the expert's own outcome (``per_case[].expert_success`` of
``metrics/<task>/<variant>.json``) and prints, per variant and task, the mean over the given runs of
the success rate on each part, counting only metrics files the run's dvc.lock vouches for
(``korol.reporting.repo.current_outputs``, as ``korol-stage report --run`` does).

Run: ``.venv/bin/python bench/expert_solved.py <seed-0 copy>/metrics <seed-1 copy>/metrics ...`` (paper-10
seeds run as ``dvc repro`` in copies of the repository; 17 s for five on the 2-core CPU beside two trainings:
hashing the vouched files is most of it).
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

from korol.reporting.repo import current_outputs

TASKS = ("door", "tool", "relocation", "reorientation")
VARIANTS = ("korol-reference", "korol", "kodex", "ndp-gt", "dp-gt", "mean-plan", "nearest-demo")


def split_rates(cases: list[dict]) -> tuple[float, float | None, float]:
    """(success % where the expert succeeds, % where it fails or None, the expert's own %) of one
    distribution's ``per_case`` list."""
    solved = [c["success"] for c in cases if c["expert_success"]]
    unsolved = [c["success"] for c in cases if not c["expert_success"]]
    return (100 * sum(solved) / max(len(solved), 1), 100 * sum(unsolved) / len(unsolved) if unsolved else None,
            100 * len(solved) / len(cases))


def main(folders: list[Path]) -> None:
    vouched = {f: {p.resolve() for p in current_outputs(f.parent)} for f in folders}
    # each vouched metrics file read once, for both distributions: {(task, variant): [its JSON per run]}
    results = {(t, v): [json.loads((f / t / f"{v}.json").read_text()) for f in folders
                        if (f / t / f"{v}.json").resolve() in vouched[f]]
               for t in TASKS for v in VARIANTS}
    for distribution in ("paper", "env"):
        print(f"\n{distribution} range: success % on the expert's solved cases / on its failed ones "
              f"(runs), mean over runs")
        print("| variant | " + " | ".join(TASKS) + " |\n| --- |" + " --- |" * len(TASKS))
        expert = {}
        for variant in VARIANTS:
            cells = []
            for task in TASKS:
                parts = [split_rates(r[distribution]["per_case"]) for r in results[task, variant]]
                if not parts:
                    cells.append("-")
                    continue
                expert.setdefault(task, parts[0][2])
                failed = [p[1] for p in parts if p[1] is not None]
                cells.append(f"{statistics.mean(p[0] for p in parts):.1f} / "
                             + (f"{statistics.mean(failed):.1f}" if failed else "-") + f" ({len(parts)})")
            print(f"| {variant} | " + " | ".join(cells) + " |")
        print("| expert solves | " + " | ".join(f"{expert.get(t, float('nan')):.1f}%" for t in TASKS) + " |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: bench/expert_solved.py METRICS_FOLDER [METRICS_FOLDER ...] (each beside its params.yaml and dvc.lock)")
    main([Path(a) for a in sys.argv[1:]])
