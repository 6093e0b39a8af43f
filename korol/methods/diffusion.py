"""Diffusion Policy (Chi et al. 2023), the paper's "Diffusion Policy w GT" and "(image)"
baselines, as the KOROL reference runs them (hychen-naza/KOROL ``Korol/baselines/Diffusion_*``;
``../shared/notes/baselines.md``, "Diffusion Policy"):

* a policy: from the last ``obs_horizon`` (2) observations it samples a chunk of
  ``pred_horizon`` (16) states by DDPM (``train_steps`` noise levels, squaredcos_cap_v2 betas,
  epsilon prediction, clipped samples) with the 1-D U-Net of
  ``korol.models.unet1d`` conditioned on the flattened observations; the chunk's row 0 is the
  current state and rows 1 .. ``action_horizon`` (8) go to the task's actuation, then it observes
  again and samples the next chunk;
* states are min-max normalised to [-1, 1] per dimension over the training frames;
* ``gt``: observations and targets are s = [x, o] (robot and ground-truth object state);
  ``image``: an observation is [f(y_t), x_t] with f an encoder trained jointly (the reference's
  has GroupNorm and a 512-d feature), the targets the robot state alone;
* trained on every window of every training demo (edges padded by repetition: 1 step before,
  ``action_horizon - 1`` after), AdamW with a cosine schedule after ``warmup_steps``, an
  exponential moving average of the weights used for sampling (``ema_warmup`` false: diffusers'
  decay min((1 + s) / (10 + s), 0.9999), which is what the reference's call gives; true: the
  original's 1 - (1 + s)^-0.75).

Sampling is the variant's evaluate-time setting (``agent:`` in its entry, ``DpAgentSettings``):
``inference_steps`` denoising steps of ``sampler`` ``ddpm`` (the reference: DDPM over all
``train_steps``) or ``ddim`` (deterministic DDIM, Song et al. 2021), so a cheaper sampler is
measured on the same checkpoint. At 10 demos DDPM with 10 steps keeps the reference's success on
tool (38/40 cases against DDPM 100's 40/40) where DDIM misses the nail (16/40 at 10 steps, 9/40 at
30; docs/methods.md), so the CPU scale samples DDPM.

Departures: the GT variant observes the measured object state at each chunk (the reference feeds
back the object part of its own previous chunk); sampling noise is re-seeded at every episode's
start, so a case's outcome does not depend on which worker ran it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from korol.data.store import Store
from korol.errors import KorolError
from korol.methods import EncoderSettings, FitRun, ImageInput, Method, Observation, Settings, register
from korol.methods._fit import ObjectInputAgent, encoder_payload, fit_inputs
from korol.methods.korol import image_agent_parts
from korol.models.encoder import ObjectEncoder
from korol.models.unet1d import ConditionalUnet1D
from korol.training.loop import EpochTrainee, fit_loop

__all__ = ["DpAgent", "DpAgentSettings", "DpMethod", "DpSettings", "MinMax", "window_targets"]


class DpSettings(Settings):
    observation: Literal["gt", "image"] = "gt"
    encoder: EncoderSettings | None = None  # the image variant's (the reference: GroupNorm, feature 512)
    obs_horizon: int = Field(2, gt=0)
    pred_horizon: int = Field(16, gt=1)
    action_horizon: int = Field(8, gt=0)
    down_dims: tuple[int, ...] = Field((128, 256, 512), min_length=1)
    kernel: int = Field(5, gt=0)
    groups: int = Field(8, gt=0)
    step_dim: int = Field(128, gt=2)
    train_steps: int = Field(100, gt=1)  # DDPM noise levels
    lr: float = Field(0.0003, gt=0)
    weight_decay: float = Field(1e-06, ge=0)
    warmup_steps: int = Field(300, ge=0)
    batch_size: int = Field(256, gt=0)
    epochs: int = Field(200, gt=0)  # passes over all training windows
    ema_warmup: bool = False
    validate_every: int = Field(100, gt=0)

    @model_validator(mode="after")
    def _consistent(self) -> DpSettings:
        if (self.observation == "image") != (self.encoder is not None):
            raise ValueError("encoder: set it for observation image, null for gt")
        if self.action_horizon >= self.pred_horizon:
            raise ValueError("action_horizon: must be below pred_horizon (row 0 is the current state)")
        if self.pred_horizon % 2 ** (len(self.down_dims) - 1):
            raise ValueError(f"pred_horizon: must be divisible by 2^(levels - 1) = {2 ** (len(self.down_dims) - 1)}")
        return self


class DpAgentSettings(Settings):
    """How a trained policy samples (evaluate time; changing it does not retrain)."""

    inference_steps: int = Field(gt=0)  # denoising steps per chunk, at most the model's train_steps
    sampler: Literal["ddpm", "ddim"]  # ddpm: the reference's; ddim: deterministic, for fewer steps


class MinMax(torch.nn.Module):
    """Per-dimension min-max scaling to [-1, 1] (a constant dimension maps to -1)."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("span", torch.as_tensor(np.where(high - low > 1e-8, high - low, 1.0), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.low) / self.span * 2 - 1

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return (y + 1) / 2 * self.span + self.low


def window_targets(length: int, obs_horizon: int, pred_horizon: int, action_horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the frame offsets within one episode of every training window: observation frames
    ``(W, obs_horizon)`` and target frames ``(W, pred_horizon)``, W = length - action_horizon + 1
    current steps t (the reference's padding: obs_horizon - 1 before, action_horizon - 1 after),
    edges repeated. The targets start at the current state t."""
    t = np.arange(0, length - action_horizon + 1)
    obs = np.clip(t[:, None] + np.arange(-obs_horizon + 1, 1)[None], 0, length - 1)
    target = np.clip(t[:, None] + np.arange(pred_horizon)[None], 0, length - 1)
    return obs, target


def unet_dims(cfg: DpSettings, n: int, m: int) -> tuple[int, int]:
    """Return (state, observation) widths: gt samples and observes s = [x, o]; image samples x
    and observes [feature, x]."""
    return (n + m, n + m) if cfg.encoder is None else (n, n + cfg.encoder.feature_size)


def make_unet(cfg: DpSettings, dim: int, obs_dim: int) -> ConditionalUnet1D:
    """The denoiser of ``dim``-wide trajectories, conditioned on ``obs_horizon`` observations."""
    return ConditionalUnet1D(dim, obs_dim * cfg.obs_horizon, cfg.down_dims, cfg.kernel, cfg.groups, cfg.step_dim)


def _scheduler(cfg: DpSettings, sampler: str = "ddpm"):
    from diffusers import DDIMScheduler, DDPMScheduler

    kind = DDPMScheduler if sampler == "ddpm" else DDIMScheduler
    return kind(num_train_timesteps=cfg.train_steps, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                prediction_type="epsilon")


class DpAgent(ObjectInputAgent):
    """Samples a chunk from the last observations; executes ``action_horizon`` of it. ``scale``
    maps the states (gt: [x, o]; image: x) to [-1, 1], for the observations and the targets."""

    def __init__(self, net: ConditionalUnet1D, cfg: DpSettings, n: int, scale: MinMax,
                 encoder: ObjectEncoder | None = None, image: ImageInput | None = None, with_dct: bool = False,
                 seed: int = 0) -> None:
        super().__init__(encoder, image, with_dct)
        self.net, self.cfg, self.n, self.scale, self.seed = net.eval(), cfg, n, scale, seed
        self.history = cfg.obs_horizon
        self.configure(DpAgentSettings(inference_steps=cfg.train_steps, sampler="ddpm"))  # the reference's
        self.generator = torch.Generator().manual_seed(seed)

    def configure(self, settings: DpAgentSettings) -> None:
        if settings.inference_steps > self.cfg.train_steps:
            raise KorolError(f"agent.inference_steps {settings.inference_steps}: at most the model's "
                             f"train_steps ({self.cfg.train_steps})")
        self.sampling = settings
        self.scheduler = _scheduler(self.cfg, settings.sampler)
        self.scheduler.set_timesteps(settings.inference_steps)

    def reset(self) -> None:
        self.generator = torch.Generator().manual_seed(self.seed)

    def _observation(self, obs: Observation) -> torch.Tensor:
        x = torch.from_numpy(np.asarray(obs.robot_state, np.float32))
        if self.encoder is None:
            return self.scale(torch.cat([x, self.object_input(obs)]))
        return torch.cat([self.object_input(obs), self.scale(x)])

    @torch.no_grad()
    def sample(self, cond: torch.Tensor) -> torch.Tensor:
        """Return one denoised chunk (pred_horizon, D) in state units for the condition (1, c)."""
        dim = self.scale.low.shape[0]
        a = torch.randn((1, self.cfg.pred_horizon, dim), generator=self.generator)
        for k in self.scheduler.timesteps:
            eps = self.net(a, k, cond)
            a = self.scheduler.step(eps, k, a, generator=self.generator).prev_sample  # DDIM: eta 0, no noise
        return self.scale.inverse(a[0])

    @torch.no_grad()
    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        seen = list(observations)[-self.cfg.obs_horizon:]
        seen = [seen[0]] * (self.cfg.obs_horizon - len(seen)) + seen  # the first one repeated at the start
        cond = torch.cat([self._observation(o) for o in seen])[None]
        chunk = self.sample(cond)[:, : self.n]
        k = min(self.cfg.action_horizon, steps_left)
        return chunk[: k + 1].double().numpy()


def _ema(cfg: DpSettings, params):
    from diffusers.training_utils import EMAModel

    if cfg.ema_warmup:
        return EMAModel(params, use_ema_warmup=True, power=0.75)
    return EMAModel(params)  # min((1 + step) / (10 + step), 0.9999)


@register
class DpMethod(Method):
    name = "diffusion-policy"
    kind = "policy"
    Settings = DpSettings
    AgentSettings = DpAgentSettings

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        from diffusers.optimization import get_scheduler

        cfg: DpSettings = run.settings
        data = fit_inputs(store, run, cfg.encoder)
        device, rng, robot, n, train, encoder = data.device, data.rng, data.robot, data.n, data.train, data.encoder
        starts, ends = store.episode_starts, store.episode_ends
        train_frames = np.concatenate([np.arange(starts[e], ends[e]) for e in train])
        states = robot if encoder is not None else np.concatenate([robot, store.read("object_state")], axis=1)
        dim, obs_dim = unet_dims(cfg, n, states.shape[1] - n)
        scale = MinMax(states[train_frames].min(0), states[train_frames].max(0)).to(device)
        net = make_unet(cfg, dim, obs_dim).to(device)
        def windows(episodes) -> tuple[np.ndarray, np.ndarray]:  # store frame indices of every window
            pairs = [window_targets(int(ends[e] - starts[e]), cfg.obs_horizon, cfg.pred_horizon, cfg.action_horizon)
                     for e in episodes]
            return (np.concatenate([o + starts[e] for (o, _), e in zip(pairs, episodes)]),
                    np.concatenate([t + starts[e] for (_, t), e in zip(pairs, episodes)]))

        obs_frames, target_frames = windows(train)
        val_windows = windows(np.asarray(store.val_episodes))
        modules = [net] + ([encoder] if encoder is not None else [])
        params = [p for m in modules for p in m.parameters()]
        optimiser = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
        batches = -(-len(obs_frames) // cfg.batch_size)
        lr_schedule = get_scheduler("cosine", optimizer=optimiser, num_warmup_steps=cfg.warmup_steps,
                                    num_training_steps=batches * cfg.epochs)
        ema = _ema(cfg, params)
        noise_scheduler = _scheduler(cfg)

        def condition(frames: np.ndarray, train_mode: bool) -> torch.Tensor:  # (B, obs_horizon) -> (B, c)
            if encoder is None:
                return scale(torch.from_numpy(states[frames]).to(device)).flatten(1)
            flat = frames.reshape(-1)
            feats = data.features(flat, train_mode)
            x = scale(torch.from_numpy(robot[flat]).to(device))
            return torch.cat([feats, x], dim=1).view(len(frames), -1)

        def loss_of(obs_f: np.ndarray, target_f: np.ndarray, train_mode: bool,
                    generator: torch.Generator | None = None) -> torch.Tensor:
            cond = condition(obs_f, train_mode)
            target = scale(torch.from_numpy(states[target_f]).to(device))
            noise = torch.randn(target.shape, generator=generator).to(device)
            k = torch.randint(0, cfg.train_steps, (len(obs_f),), generator=generator).to(device)
            noisy = noise_scheduler.add_noise(target, noise, k)
            return ((net(noisy, k, cond) - noise) ** 2).mean()

        step = [0]  # optimiser steps so far, recorded for a resume

        def train_epoch(epoch: int) -> dict[str, float]:
            net.train()
            losses = []
            order = rng.permutation(len(obs_frames))
            for start in range(0, len(order), cfg.batch_size):
                rows = order[start:start + cfg.batch_size]
                if encoder is not None and len(rows) == 1:
                    continue  # BatchNorm, if any, cannot train on one window
                loss = loss_of(obs_frames[rows], target_frames[rows], True)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                lr_schedule.step()
                ema.step(params)
                step[0] += 1
                losses.append(loss.item())
            return {"train_loss": float(np.mean(losses)), "lr": lr_schedule.get_last_lr()[0]}

        def validate(epoch: int) -> dict[str, float]:
            return {"val_loss": _val_loss(val_windows, cfg.batch_size, loss_of, net, ema, params)}

        def payload() -> dict[str, Any]:
            ema.copy_to(params)  # the checkpoint holds the averaged weights, which sampling uses
            return {**run.header(store, self.name), "n": n, "dim": dim, "obs_dim": obs_dim,
                    "net": net.cpu().state_dict(), "scale": scale.cpu().state_dict(),
                    **encoder_payload(encoder, cfg.encoder and cfg.encoder.channels, store.depth_clip)}

        def set_step(saved: dict[str, Any]) -> None:
            step[0] = saved["step"]

        trainee = EpochTrainee(train_epoch, validate, payload, modules, [optimiser], [lr_schedule, ema],
                               extra=(lambda: {"step": step[0]}, set_step))
        history = fit_loop(run, store, trainee, cfg.epochs, cfg.validate_every, rng,
                           ["epoch", "train_loss", "val_loss", "lr"], device, run.stop_after)
        if history is None:
            return {}  # stopped early (FitRun.stop_after)
        return {"final_train_loss": history[-1]["train_loss"], "final_val_loss": history[-1]["val_loss"],
                "epochs": cfg.epochs, "steps": step[0], "windows": len(obs_frames),
                "parameters": sum(p.numel() for p in net.parameters())}

    def load(self, payload: Mapping[str, Any], spec: Any) -> DpAgent:
        cfg = DpSettings.model_validate(payload["settings"])
        net = make_unet(cfg, payload["dim"], payload["obs_dim"])
        net.load_state_dict(payload["net"])
        dim = payload["dim"]
        scale = MinMax(np.zeros(dim), np.ones(dim))
        scale.load_state_dict(payload["scale"])
        if "encoder" not in payload:
            return DpAgent(net, cfg, payload["n"], scale, seed=int(payload["seed"]))
        encoder, image, with_dct = image_agent_parts(payload)
        return DpAgent(net, cfg, payload["n"], scale, encoder, image, with_dct, seed=int(payload["seed"]))


@torch.no_grad()
def _val_loss(val_windows: tuple[np.ndarray, np.ndarray], batch: int, loss_of, net, ema, params,
              most: int = 256) -> float:
    """The denoising loss of the EMA weights on (an evenly spaced subset of at most ``most``)
    windows of the held-out demos, with noise and noise levels drawn from a fixed seed, so that
    two calls on the same weights agree."""
    backup = [p.detach().clone() for p in params]
    ema.copy_to(params)
    net.eval()
    obs_f, target_f = val_windows
    pick = np.linspace(0, len(obs_f) - 1, min(most, len(obs_f))).astype(int)
    generator = torch.Generator().manual_seed(0)
    total = 0.0
    for start in range(0, len(pick), batch):
        rows = pick[start:start + batch]
        total += loss_of(obs_f[rows], target_f[rows], False, generator).item() * len(rows)
    for p, b in zip(params, backup):
        p.copy_(b)
    net.train()
    return total / len(pick)
