"""Benchmark: expert yield, sim steps/s, render frames/s and bytes per episode, per task.

Usage: ``python bench/demos.py [--seeds 50] [--image-size 64] TASK [TASK ...]``. Rolls out the
task's expert from seeds 0..N-1 in this process, renders every state, writes each episode to a
temporary folder (to measure its size), and prints one line per task.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from korol.data.episodes import write_episode
from korol.experts import make_expert
from korol.experts.generate import rollout_expert
from korol.tasks import get_task


def bench_task(task: str, seeds: int, image_size: int) -> str:
    """Return the summary line of one task."""
    spec = get_task(task)
    expert = make_expert(spec)
    wins, sim_s, render_s, steps, frames, sizes, failures = 0, 0.0, 0.0, 0, 0, [], []
    with spec.make_env(image_size=image_size) as env, tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        for seed in range(seeds):
            episode, t = rollout_expert(env, expert, seed, spec.horizon)
            wins += episode.success
            if not episode.success:
                failures.append(seed)
            sim_s, render_s = sim_s + t["sim_s"], render_s + t["render_s"]
            steps, frames = steps + t["steps"], frames + t["frames"]
            sizes.append(write_episode(tmp, episode).stat().st_size)
        wall = time.perf_counter() - start
    return (f"{task:14s} yield {wins}/{seeds}  horizon {spec.horizon}  sim {steps / sim_s:6.0f} steps/s  "
            f"render {frames / render_s:5.0f} frames/s (RGB+depth {image_size}px)  "
            f"{np.mean(sizes) / 1024:6.0f} KiB/episode  wall {wall:5.1f} s  failed seeds {failures}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="+")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--image-size", type=int, default=64)
    args = parser.parse_args()
    for task in args.tasks:
        print(bench_task(task, args.seeds, args.image_size), flush=True)


if __name__ == "__main__":
    main()
