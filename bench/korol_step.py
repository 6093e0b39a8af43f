"""Benchmark: a KOROL training step against the encoder's own forward + backward.

Usage: ``python bench/korol_step.py [--store data/datasets/door.zarr] [--steps 20]``. Prints images/s
of (a) the encoder alone (forward + backward of a batch of the store's image size), (b) a full
training step (data, encoder, lift, 40-step rollout, L1 loss, backward, Adam), and the time of
the data loading and of the lift + rollout + backward on their own, per batch, and the time of
one refit of K (encode every training frame, then the least-squares fit).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from korol.config import load_params
from korol.methods import resolve_variant
from korol.data.store import open_store
from korol.koopman import plan
from korol.methods.korol.train import KorolTrainer


def _rate(fn, steps: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps


def measure(store: str, params_path: str, steps: int) -> dict[str, float | str]:
    """Return seconds per batch of the encoder alone, the full step, the data and the rollout,
    the refit's seconds and a description of the set-up."""
    params = load_params(params_path)
    cfg = resolve_variant(params, "korol").settings
    trainer = KorolTrainer(open_store(store), cfg, params.base.seed)
    start = time.perf_counter()
    trainer.refit_operator()
    refit_s = time.perf_counter() - start
    train_frames = int(sum(trainer.store.episode_ends[e] - trainer.store.episode_starts[e]
                           for e in trainer.store.train_episodes))
    b = cfg.batch_size
    pick = trainer.schedule.windows[np.arange(b) % len(trainer.schedule.windows)]
    t0 = trainer.frames.starts[pick[:, 0]] + pick[:, 1]
    images = trainer.frames.images(t0)
    goal = torch.from_numpy(trainer.frames.goal[t0]) if trainer.frames.goal.shape[1] else None
    trainer.encoder.train()

    def encoder_only():
        trainer.encoder.zero_grad()
        trainer.encoder(images, goal).sum().backward()

    def full_step():
        loss = trainer.window_loss(trainer.schedule.windows[trainer.rng.integers(0, len(trainer.schedule.windows), b)])
        trainer.optimiser.zero_grad()
        loss.backward()
        trainer.optimiser.step()

    def data_only():
        w = trainer.schedule.windows[trainer.rng.integers(0, len(trainer.schedule.windows), b)]
        starts = trainer.frames.starts[w[:, 0]] + w[:, 1]
        trainer.frames.images(starts)
        torch.from_numpy(trainer.frames.robot[starts[:, None] + np.arange(trainer.horizon + 1)])

    x = torch.from_numpy(trainer.frames.robot[t0])
    feature = torch.randn(b, cfg.encoder.feature_size, requires_grad=True)

    def rollout_only():
        plan(trainer.K, x, feature, trainer.horizon).abs().sum().backward()

    size = images.shape[-1]
    return {
        "setup": (f"image {images.shape[1]}x{size}x{size}, batch {b}, horizon {trainer.horizon}, "
                  f"p = {trainer.K.shape[0]}, backbone {cfg.encoder.backbone}, {torch.get_num_threads()} threads"),
        "batch": b, "encoder_s": _rate(encoder_only, steps), "step_s": _rate(full_step, steps),
        "data_s": _rate(data_only, steps), "rollout_s": _rate(rollout_only, steps),
        "refit_s": refit_s, "train_frames": train_frames, "p": trainer.K.shape[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", default="data/datasets/door.zarr")
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(2)
    m = measure(args.store, args.params, args.steps)
    b, enc_s, step_s, data_s, roll_s = m["batch"], m["encoder_s"], m["step_s"], m["data_s"], m["rollout_s"]
    print(m["setup"])
    print(f"encoder forward+backward  {b / enc_s:7.1f} images/s  ({enc_s * 1e3:6.1f} ms/batch)")
    print(f"full training step        {b / step_s:7.1f} images/s  ({step_s * 1e3:6.1f} ms/batch): "
          f"{enc_s / step_s:.2f}x the encoder's rate")
    print(f"  data loading            {data_s * 1e3:7.1f} ms/batch ({data_s / enc_s:.1%} of the encoder)")
    print(f"  lift+rollout+backward   {roll_s * 1e3:7.1f} ms/batch ({roll_s / enc_s:.1%} of the encoder)")
    print(f"refit of K                {m['refit_s']:7.1f} s (encode {m['train_frames']} training frames, fit p = "
          f"{m['p']}): {m['train_frames'] / m['refit_s']:.0f} frames/s")


if __name__ == "__main__":
    main()
