"""Benchmark: what Diffusion Policy at the paper profile's scale costs, in FLOPs and in hours.

Usage:
    python bench/dp_flops.py [--profile profiles/paper.yaml] [--tflops 100] [--step-ms 20] [--time-steps 2]

Diffusion Policy is most of the paper profile's compute (docs/pipeline.md). For each ADROIT task
and each variant (``dp-gt``, ``dp-image``) of the profile, this builds the variant's U-Net (and
the image variant's encoder) at the profile's settings, counts the FLOPs of one training step
(forward and backward at the profile's batch; torch's ``FlopCounterMode``, matrix products and
convolutions) and of one denoising pass at evaluation, and multiplies them by the profile's
schedule: ``epochs`` x the batches of every window of the store's training demos (its
``val_fraction`` held out) of the task's horizon, and ``inference_steps`` passes per chunk over the cases of each distribution.

Hours are FLOPs divided by ``--tflops``, a sustained rate you assume for your GPU (an H100's
dense bf16 peak is about 990 TFLOP/s, its TF32 495; small 1-D convolutions reach a fraction), or
the training steps times ``--step-ms``, an assumed floor on one optimiser step (kernel launches,
the EMA's pass over every weight), whichever is larger: at batch 8 the image variant's steps
are too small to be bound by FLOPs; evaluation likewise at ``--pass-ms`` a denoising pass of
one case (its chunks are sampled one case at a time). The rates are assumptions; the counts are
not. Not counted: simulating and rendering the cases, which run on the CPU cores.
``--time-steps`` also times that many training steps here, so the counted FLOPs and this CPU's
measured seconds give its rate: the same conversion from a measured throughput.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from korol.config import load_params
from korol.data.split import split_episodes
from korol.methods import resolve_variant
from korol.methods.diffusion import make_unet, unet_dims, window_targets
from korol.profiles import load_profile
from korol.tasks import get_task
from korol.models.build import new_encoder


def _training_demos(params) -> int:
    """The store's training split of the profile's demos (the paper profile: 200 of 250)."""
    return len(split_episodes(params.generate_demos.num_demos, params.build_dataset.val_fraction, 0)[0])


def _flops(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def variant_cost(params, variant: str, task: str, time_steps: int) -> dict[str, float]:
    """FLOPs of one training step and one evaluation pass, the schedule's counts, and (when
    ``time_steps``) this CPU's seconds per training step."""
    resolved = resolve_variant(params, variant, task)
    cfg, agent = resolved.settings, resolved.agent
    spec = get_task(task)
    n = spec.robot_state_dim
    size = params.generate_demos.image_size
    encoder = new_encoder(cfg.encoder, size, spec.goal_dim) if cfg.encoder is not None else None
    dim, obs_dim = unet_dims(cfg, n, spec.object_state_dim)
    net = make_unet(cfg, dim, obs_dim)
    b = cfg.batch_size

    def _images(k: int) -> tuple[torch.Tensor, ...]:
        images = torch.randn(k, encoder.config["in_channels"], size, size)
        return (images, torch.randn(k, spec.goal_dim)) if spec.goal_dim else (images,)

    def train_step() -> None:
        cond = torch.randn(b, obs_dim * cfg.obs_horizon)
        if encoder is not None:
            feats = encoder(*_images(b * cfg.obs_horizon))
            cond = torch.cat([feats.view(b, -1), cond[:, : n * cfg.obs_horizon]], dim=1)
        eps = net(torch.randn(b, cfg.pred_horizon, dim), torch.randint(0, cfg.train_steps, (b,)), cond)
        eps.square().mean().backward()

    def denoise_pass() -> None:
        with torch.no_grad():
            net(torch.randn(1, cfg.pred_horizon, dim), torch.zeros(1, dtype=torch.long),
                torch.randn(1, obs_dim * cfg.obs_horizon))

    def encode_pair() -> None:  # a chunk's observations, encoded at evaluation
        with torch.no_grad():
            encoder(*_images(cfg.obs_horizon))

    frames = spec.horizon + 1
    windows = len(window_targets(frames, cfg.obs_horizon, cfg.pred_horizon, cfg.action_horizon)[0])
    demos = _training_demos(params)
    steps = cfg.epochs * -(-demos * windows // b)
    passes_per_chunk = agent.inference_steps if agent is not None else cfg.train_steps
    chunks = -(-spec.horizon // cfg.action_horizon)
    distributions = len({spec.drawn(d) for d in params.evaluate.distributions})
    cases = params.evaluate.cases * distributions
    passes = passes_per_chunk * chunks * cases
    out = {"steps": steps, "train_flops": _flops(train_step), "passes": passes,
           "eval_flops": _flops(denoise_pass) * passes + (_flops(encode_pair) * chunks * cases if encoder is not None else 0),
           "cases": cases, "params_m": sum(p.numel() for p in net.parameters()) / 1e6}
    if time_steps:
        train_step()  # warm-up
        start = time.perf_counter()
        for _ in range(time_steps):
            train_step()
        out["cpu_s_per_step"] = (time.perf_counter() - start) / time_steps
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="profiles/paper.yaml")
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--tflops", type=float, default=100.0, help="sustained TFLOP/s assumed for the GPU")
    parser.add_argument("--step-ms", type=float, default=20.0, help="assumed floor on one training step, ms")
    parser.add_argument("--pass-ms", type=float, default=3.0, help="assumed floor on one denoising pass, ms")
    parser.add_argument("--time-steps", type=int, default=0, help="also time this many training steps here")
    parser.add_argument("--tasks", nargs="*", default=None)
    args = parser.parse_args()
    profile = load_profile(args.profile, args.params)
    params = load_params(args.params, profile.overrides)
    tasks = args.tasks or [t for t in params.base.tasks if get_task(t).actuation == "inverse_dynamics"]
    variants = [v for v in params.base.methods if v.startswith("dp-")]
    print(f"profile {profile.name}: {_training_demos(params)} training demos at "
          f"{params.generate_demos.image_size} px, one seed; GPU hours at {args.tflops:g} sustained TFLOP/s "
          f"or {args.step_ms:g} ms a training step and {args.pass_ms:g} ms a denoising pass, whichever is longer")
    print("| variant, task | U-Net M params | training steps | GFLOP a step | training PFLOP | evaluation PFLOP "
          "| GPU h (train + eval) | this CPU: s a step, GFLOP/s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    total = 0.0
    for variant in variants:
        for task in tasks:
            c = variant_cost(params, variant, task, args.time_steps)
            train, evaluate = c["steps"] * c["train_flops"], c["eval_flops"]
            rate = args.tflops * 1e12
            hours = (max(train / rate, c["steps"] * args.step_ms / 1e3)
                     + max(evaluate / rate, c["passes"] * args.pass_ms / 1e3)) / 3600
            total += hours
            cpu = (f"{c['cpu_s_per_step']:.2f} s, {c['train_flops'] / c['cpu_s_per_step'] / 1e9:.0f}"
                   if "cpu_s_per_step" in c else "-")
            print(f"| {variant}, {task} | {c['params_m']:.1f} | {c['steps']:,} | {c['train_flops'] / 1e9:.1f} "
                  f"| {train / 1e15:.1f} | {evaluate / 1e15:.2f} ({c['cases']} cases, {c['passes']:,} passes) "
                  f"| {hours:.1f} | {cpu} |")
    print(f"Diffusion Policy, both variants, {len(tasks)} tasks, one seed: {total:.1f} GPU h; "
          f"x{len(profile.seeds)} seeds: {total * len(profile.seeds):.0f} h")


if __name__ == "__main__":
    main()
