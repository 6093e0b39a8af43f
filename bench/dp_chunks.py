"""How far a Diffusion Policy checkpoint's chunks are from the demos it was trained on.

Feeds a policy (``dp-gt`` or ``dp-image``) the stored observations of a store's episodes at a few
start steps and prints the RMS between the chunk it samples and the demo's own next states,
beside standing still (the demo's first 9 states against its first): a policy whose chunks are
further off than standing still on its own training demos is undertrained, whatever the closed
loop does. It reads the stored frames, so the renderer and the controller play no part.

    python bench/dp_chunks.py --store data/datasets/door.zarr --model models/door/dp-image.pt \\
        --variant dp-image --task door [--steps 10] [--episodes 2]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from korol.data.store import open_store
from korol.methods import Observation, load_agent
from korol.methods.diffusion import DpAgent, DpAgentSettings
from korol.tasks.registry import get_task

STARTS = (0, 8, 24, 40)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--variant", required=True, help="the params variant the checkpoint was trained as")
    ap.add_argument("--task", required=True)
    ap.add_argument("--steps", type=int, default=10, help="DDPM denoising steps (params.yaml's: 10)")
    ap.add_argument("--episodes", type=int, default=2, help="training episodes to score (all validation ones too)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    store = open_store(args.store)
    agent = load_agent(args.model, args.variant, get_task(args.task))
    if not isinstance(agent, DpAgent):
        raise SystemExit(f"{args.model}: a {type(agent).__name__}, not a Diffusion Policy checkpoint (dp-gt, dp-image)")
    agent.configure(DpAgentSettings(inference_steps=args.steps, sampler="ddpm"))
    print(f"{args.variant} ({args.model}), DDPM {args.steps}: chunk RMS against the demo at t0 = "
          f"{', '.join(map(str, STARTS))}; standing still over the first 9 states")
    for split, episodes in (("train", store.train_episodes[:args.episodes]), ("val", store.val_episodes)):
        for e in episodes:  # one episode's rows at a time (the store's frames need not fit in memory)
            robot, obj, goal = (store.episode(int(e), key) for key in ("robot_state", "object_state", "goal"))
            rgbd = store.episode(int(e), "rgbd") if "rgbd" in agent.needs else None
            errors = []
            for t0 in (t for t in STARTS if t < len(robot)):
                seen = [Observation(robot_state=robot[i].astype(np.float64), object_state=obj[i].astype(np.float64),
                                    rgbd=rgbd[i] if rgbd is not None else None, goal=goal[i])
                        for i in (max(t0 - 1, 0), t0)]
                agent.reset()
                chunk = agent.act(seen, len(robot) - t0 - 1)
                true = robot[t0: t0 + len(chunk)]
                errors.append(float(np.sqrt(np.mean((chunk[: len(true)] - true) ** 2))))
            still = float(np.sqrt(np.mean((robot[:9] - robot[0]) ** 2)))
            print(f"  {split} episode {e}: {' '.join(f'{x:.4f}' for x in errors)}   standing still {still:.4f}")


if __name__ == "__main__":
    main()
