"""Benchmark: the wall time of every stage of a ``dvc repro``, summed by stage kind and by task.

Usage:
    python bench/repro_times.py [--csv times.csv] -- dvc repro [args]   # run it and time it
    python bench/repro_times.py --stamps stamps.txt [--csv times.csv]   # summarise a timed run

Running a command, it passes the command's output through and notes the time at which each
``Running stage '<name>'`` line appears; a stage's time is from its line to the next stage's (or
to the command's end), so it includes the process's start-up and DVC's own hashing and caching
between stages. ``--stamps`` reads lines ``<unix seconds> Running stage '<name>'`` (and a last
``<unix seconds> END``) written by any other watcher. Prints one table by stage kind (the name
before ``@``) and one by task, in minutes, and the total.
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import yaml

STAGE = re.compile(r"Running stage '([^']+)'")


def run_and_stamp(command: list[str]) -> tuple[list[tuple[float, str]], int]:
    """Run ``command``, echo its output, return (time, stage) of each stage start plus its end."""
    stamps: list[tuple[float, str]] = []
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        match = STAGE.search(line)
        if match:
            stamps.append((time.time(), match.group(1)))
    rc = proc.wait()
    stamps.append((time.time(), "END"))
    return stamps, rc


def read_stamps(path: Path) -> list[tuple[float, str]]:
    stamps = []
    for line in path.read_text().splitlines():
        when, _, rest = line.partition(" ")
        match = STAGE.search(rest)
        stamps.append((float(when), match.group(1) if match else rest.strip()))
    return stamps


def durations(stamps: list[tuple[float, str]]) -> list[tuple[str, float]]:
    """Each stage's seconds: from its start to the next stamp. A stage of a pipeline file other
    than the root's is named without its file (``pipelines/data/dvc.yaml:generate_demos@door``:
    ``generate_demos@door``), so that runs before and after a stage moved compare."""
    return [(name.rpartition(":")[2], later - when) for (when, name), (later, _) in zip(stamps, stamps[1:])
            if name != "END"]


def _task_of(stage: str, tasks: list[str]) -> str:
    """The longest task name the stage's item is or starts with (``train@toy-relocation-korol``:
    toy-relocation); ``(methods)`` for an item naming no task (method code, multi-task training),
    ``(all)`` for a stage without one (the report)."""
    _, _, item = stage.partition("@")
    if not item:
        return "(all)"
    named = [t for t in tasks if item == t or item.startswith(t + "-")]
    return max(named, key=len) if named else "(methods)"


def summary(times: list[tuple[str, float]], tasks: list[str]) -> str:
    by_kind: dict[str, list[float]] = defaultdict(list)
    by_task: dict[str, float] = defaultdict(float)
    for name, seconds in times:
        by_kind[name.partition("@")[0]].append(seconds)
        by_task[_task_of(name, tasks)] += seconds
    lines = ["| stage | runs | minutes | mean s |", "| --- | --- | --- | --- |"]
    for kind, values in sorted(by_kind.items(), key=lambda kv: -sum(kv[1])):
        lines.append(f"| {kind} | {len(values)} | {sum(values) / 60:.1f} | {sum(values) / len(values):.0f} |")
    lines += ["", "| task | minutes |", "| --- | --- |"]
    lines += [f"| {task} | {seconds / 60:.1f} |" for task, seconds in sorted(by_task.items(), key=lambda kv: -kv[1])]
    total = sum(s for _, s in times)
    lines += ["", f"{len(times)} stages, {total / 60:.1f} min"]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stamps", type=Path, help="summarise this stamp file instead of running a command")
    parser.add_argument("--csv", type=Path, help="also write stage,seconds rows here")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"), help="for base.tasks")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- dvc repro [args]")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if args.stamps is None and not command:
        parser.error("give a command after -- or --stamps FILE")
    rc = 0
    if args.stamps is not None:
        stamps = read_stamps(args.stamps)
    else:
        stamps, rc = run_and_stamp(command)
    times = durations(stamps)
    if args.csv is not None:
        with args.csv.open("w", newline="") as f:
            csv.writer(f).writerows([("stage", "seconds"), *((n, f"{s:.1f}") for n, s in times)])
    tasks = yaml.safe_load(args.params.read_text())["base"]["tasks"]
    print(summary(times, tasks))
    sys.exit(rc)


if __name__ == "__main__":
    main()
