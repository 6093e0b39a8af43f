"""Neural Dynamic Policies (Bahl et al. 2020), the paper's "NDP w GT" and "NDP (image)" baselines,
as the KOROL reference runs them (hychen-naza/KOROL ``Korol/baselines/NDP_*`` and
``utils/dmp_layer.py``; ``../shared/notes/baselines.md``, "NDP"):

* one dynamic movement primitive over the whole horizon per state dimension d of
  s = [x, o] (robot state and ground-truth object state, or for the image variant the encoder's
  feature of the first frame):

      x' = -a_x x / tau,   z' = (a_z (b_z (g - y) - z) + f(x)) / tau,   y' = z / tau,
      f(x) = (w . psi(x)) x (g - y0) / sum(psi(x)),   psi_i(x) = exp(-h_i (x - c_i)^2),

  with N Gaussian bases, centres c = exp(-a_x linspace(0, 1, N)), widths h = N^1.5 / c / a_x,
  b_z = a_z / 4 (critical damping), a_x = 1, tau = 1, x(0) = 1, y(0) = y0 = s_0, z(0) = 0.01;
  explicit Euler with step dt in the reference's order (x first, psi at the new x, y advanced
  with the old z), T points with y0 first (``dmp_rollout``);
* an MLP (hidden 128, 256, 128, ReLU; the reference's initialisation) maps s_0 to the goal g (d)
  and the weights w (d x N), its output times ``output_scale`` (1000);
* trained on whole demo trajectories: the MSE over all T points and all dimensions (``gt``) or
  over the robot part of the first ``horizon`` points (``image``, the encoder trained jointly);
  Adam re-created every epoch, lr x ``lr_decay`` every ``lr_decay_every`` epochs, batches of 8
  demos, an epoch one pass over the training demos;
* executed open loop: the robot part of the DMP integrated from the first observation for the
  whole episode, through the task's actuation.

Departure: the reference's GT scripts make an epoch floor(demos / 8) batches of a fixed index
range, so at 10 demos demos 8 and 9 are never trained on; here an epoch is every training demo
once, in ceil(demos / 8) batches of near-equal size.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator
from torch import nn

from korol.data.store import Store
from korol.methods import EncoderSettings, FitRun, ImageInput, Method, Observation, Settings, register
from korol.methods._fit import ObjectInputAgent, encoder_payload, fit_inputs
from korol.methods.korol import image_agent_parts
from korol.models.encoder import ObjectEncoder
from korol.training.loop import EpochTrainee, fit_loop

__all__ = ["DmpNet", "NdpAgent", "NdpMethod", "NdpSettings", "dmp_rollout"]


class NdpSettings(Settings):
    observation: Literal["gt", "image"] = "gt"  # gt: ground-truth object state; image: first frame's feature
    encoder: EncoderSettings | None = None  # the image variant's encoder; null for gt
    basis: int = Field(30, gt=0)  # N Gaussian basis functions per dimension
    a_z: float = Field(25.0, gt=0)  # b_z = a_z / 4
    dt: float = Field(0.01, gt=0)  # Euler step
    hidden: tuple[int, ...] = Field((128, 256, 128), min_length=1)
    output_scale: float = Field(1000.0, gt=0)  # the network's output times this (the reference: 1000)
    horizon: int | None = Field(None, gt=1)  # trajectory points fitted; null: the demos' length
    lr: float = Field(0.001, gt=0)
    lr_decay: float = Field(0.9, gt=0, le=1)
    lr_decay_every: int = Field(50, gt=0)  # epochs
    batch_size: int = Field(8, gt=0)
    epochs: int = Field(1000, gt=0)
    validate_every: int = Field(50, gt=0)

    @model_validator(mode="after")
    def _encoder_iff_image(self) -> NdpSettings:
        if (self.observation == "image") != (self.encoder is not None):
            raise ValueError("encoder: set it for observation image, null for gt")
        return self


def dmp_rollout(y0: torch.Tensor, goal: torch.Tensor, w: torch.Tensor, points: int, a_z: float, dt: float,
                a_x: float = 1.0, tau: float = 1.0, dy0: float = 0.01) -> torch.Tensor:
    """Return the DMP trajectories ``(B, points, d)`` from y0 ``(B, d)`` to ``goal`` ``(B, d)``
    with forcing weights ``w`` ``(B, d, N)``, integrated as the module docstring says (row 0 is y0).

    The Euler recursion is linear in (y, z): [y, z]_k = A [y, z]_(k-1) + [0, dt/tau u_k] with
    u_k = a_z b_z g + f(x_k), so y_t = (A^t)_yy y0 + (A^t)_yz z0 + sum_(k<t) (A^(t-k))_yz dt/tau u_k:
    the forcing of all steps at once and one causal convolution, not T - 1 Python steps (ndp-gt's
    training step 17 -> 4 ms on door; the same values up to float rounding, tests/test_ndp.py)."""
    n_basis = w.shape[-1]
    b_z = a_z / 4
    # the phase after each step (x first: step k's psi is taken at the new x), in float64
    x = torch.from_numpy((1 - a_x * dt / tau) ** np.arange(1, points, dtype=np.float64))
    c = torch.exp(-a_x * torch.linspace(0, 1, n_basis, dtype=torch.float64))
    h = n_basis ** 1.5 / c / a_x
    psi = torch.exp(-h * (x[:, None] - c) ** 2)  # (T - 1, N)
    phi = (psi * x[:, None] / psi.sum(dim=1, keepdim=True)).to(y0.dtype).to(y0.device)
    f = torch.einsum("tn,bdn->btd", phi, w) * (goal - y0)[:, None, :]  # (B, T - 1, d)
    u = (a_z * b_z * goal[:, None, :] + f) * (dt / tau)
    # (A^j)_yy and (A^j)_yz for j = 0 .. T - 1, A = [[1, dt/tau], [-dt a_z b_z/tau, 1 - dt a_z/tau]]
    step = np.array([[1.0, dt / tau], [-dt * a_z * b_z / tau, 1 - dt * a_z / tau]])
    powers = np.empty((points, 2))
    m = np.eye(2)
    for j in range(points):
        powers[j] = m[0]
        m = step @ m
    p_yy, p_yz = (torch.from_numpy(powers[:, i]).to(y0.dtype).to(y0.device) for i in (0, 1))
    batch, d = y0.shape
    forcing = u.permute(0, 2, 1).reshape(batch * d, 1, points - 1)  # u_1 .. u_(T-1)
    # y_t's forcing sum_(k=1..t-1) p_yz[t - k] u_k (p_yz[0] = 0), for t = 1 .. T - 1
    kernel = p_yz[1:points - 1].flip(0).reshape(1, 1, -1)
    response = torch.nn.functional.conv1d(torch.nn.functional.pad(forcing[..., :-1], (points - 3, 0)), kernel) \
        if points > 2 else forcing[..., :0]
    rest = (p_yy[1:, None] * y0[:, None, :] + p_yz[1:, None] * (dy0 * tau)
            + torch.cat([torch.zeros_like(forcing[..., :1]), response], dim=-1).reshape(batch, d, points - 1)
            .permute(0, 2, 1))
    return torch.cat([y0[:, None, :], rest], dim=1)


class DmpNet(nn.Module):
    """s_0 (B, d) -> (goal (B, d), w (B, d, N)): the reference's MLP and initialisation."""

    def __init__(self, d: int, hidden: Sequence[int], n_basis: int, output_scale: float) -> None:
        super().__init__()
        self.d, self.n_basis, self.output_scale = d, n_basis, output_scale
        layers: list[nn.Module] = []
        width = d
        for size in hidden:
            linear = nn.Linear(width, size)
            bound = 1.0 / np.sqrt(size)  # the reference's fanin_init reads weight.size(0), the output width
            nn.init.uniform_(linear.weight, -bound, bound)
            nn.init.constant_(linear.bias, 0.1)
            layers += [linear, nn.ReLU()]
            width = size
        last = nn.Linear(width, d * n_basis + 2 * d)  # [g | w (d, N) | d unused], as the reference
        nn.init.orthogonal_(last.weight)
        nn.init.zeros_(last.bias)
        self.net = nn.Sequential(*layers, last)

    def forward(self, s0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(s0) * self.output_scale
        d, n = self.d, self.n_basis
        return out[:, :d], out[:, d:d * (n + 1)].reshape(-1, d, n)


class NdpAgent(ObjectInputAgent):
    """Plans the whole episode from the first observation: the DMP's robot part."""

    def __init__(self, net: DmpNet, cfg: NdpSettings, n: int, encoder: ObjectEncoder | None = None,
                 image: ImageInput | None = None, with_dct: bool = False) -> None:
        super().__init__(encoder, image, with_dct)
        self.net, self.cfg, self.n = net.eval(), cfg, n

    @torch.no_grad()
    def plan_from(self, s0: torch.Tensor, points: int) -> np.ndarray:
        goal, w = self.net(s0)
        traj = dmp_rollout(s0, goal, w, points, self.cfg.a_z, self.cfg.dt)
        return traj[0, :, : self.n].double().numpy()

    @torch.no_grad()
    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        now = observations[-1]
        x = torch.from_numpy(np.asarray(now.robot_state, np.float32))
        return self.plan_from(torch.cat([x, self.object_input(now)])[None], steps_left + 1)


@register
class NdpMethod(Method):
    name = "ndp"
    Settings = NdpSettings

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        cfg: NdpSettings = run.settings
        data = fit_inputs(store, run, cfg.encoder)
        device, rng, robot, n, train, encoder = data.device, data.rng, data.robot, data.n, data.train, data.encoder
        starts, ends = store.episode_starts, store.episode_ends
        shortest = int((ends - starts).min())
        points = min(cfg.horizon or shortest, shortest)
        frames = starts[:, None] + np.arange(points)[None]  # (E, T) frame indices of every episode
        if encoder is None:
            states = np.concatenate([robot, store.read("object_state")], axis=1)
            m = states.shape[1] - n
        else:
            states, m = robot, cfg.encoder.feature_size
        net = DmpNet(n + m, cfg.hidden, cfg.basis, cfg.output_scale).to(device)
        params = list(net.parameters()) + (list(encoder.parameters()) if encoder is not None else [])

        def initial(episodes: np.ndarray, train_mode: bool) -> torch.Tensor:
            first = starts[episodes]
            x = torch.from_numpy(states[first]).to(device)
            return x if encoder is None else torch.cat([x, data.features(first, train_mode)], dim=1)

        def loss_of(episodes: np.ndarray) -> torch.Tensor:
            s0 = initial(episodes, True)
            g, w = net(s0)
            traj = dmp_rollout(s0, g, w, points, cfg.a_z, cfg.dt)
            target = torch.from_numpy(states[frames[episodes]]).to(device)  # (B, T, n or n + m)
            dims = n if encoder is not None else n + m
            return ((traj[..., :dims] - target[..., :dims]) ** 2).mean()

        lr = [cfg.lr]  # decayed by the epochs, and recorded for a resume

        def train_epoch(epoch: int) -> dict[str, float]:
            if epoch > 1 and (epoch - 1) % cfg.lr_decay_every == 0:
                lr[0] *= cfg.lr_decay
            optimiser = torch.optim.Adam(params, lr=lr[0])  # re-created every epoch, as the reference
            net.train()
            order = rng.permutation(train)
            if len(order) == 1:  # BatchNorm cannot train on a batch of one: two draws
                order = np.repeat(order, 2)
            losses = []
            for batch in np.array_split(order, -(-len(order) // cfg.batch_size)):
                loss = loss_of(batch)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                losses.append(loss.item())
            return {"train_loss": float(np.mean(losses)), "lr": lr[0]}

        def validate(epoch: int) -> dict[str, float]:
            agent = NdpAgent(net, cfg, n, encoder, None, data.with_dct)
            rms = _val_plan_rms(agent, store, robot, initial)
            net.train()
            return {"val_plan_rms": rms}

        def payload() -> dict[str, Any]:
            return {**run.header(store, self.name), "n": n, "m": m, "net": net.cpu().state_dict(),
                    "points": points, **encoder_payload(encoder, cfg.encoder and cfg.encoder.channels,
                                                        store.depth_clip)}

        def set_lr(saved: dict[str, Any]) -> None:
            lr[0] = saved["lr"]

        modules = [net] + ([encoder] if encoder is not None else [])
        trainee = EpochTrainee(train_epoch, validate, payload, modules, extra=(lambda: {"lr": lr[0]}, set_lr))
        history = fit_loop(run, store, trainee, cfg.epochs, cfg.validate_every, rng,
                           ["epoch", "train_loss", "val_plan_rms", "lr"], device, run.stop_after)
        if history is None:
            return {}  # stopped early (FitRun.stop_after)
        return {"final_train_loss": history[-1]["train_loss"], "final_val_plan_rms": history[-1]["val_plan_rms"],
                "epochs": cfg.epochs, "steps": cfg.epochs * -(-len(train) // cfg.batch_size), "points": points}

    def load(self, payload: Mapping[str, Any], spec: Any) -> NdpAgent:
        cfg = NdpSettings.model_validate(payload["settings"])
        net = DmpNet(payload["n"] + payload["m"], cfg.hidden, cfg.basis, cfg.output_scale)
        net.load_state_dict(payload["net"])
        if "encoder" not in payload:
            return NdpAgent(net, cfg, payload["n"])
        encoder, image, with_dct = image_agent_parts(payload)
        return NdpAgent(net, cfg, payload["n"], encoder, image, with_dct)


@torch.no_grad()
def _val_plan_rms(agent: NdpAgent, store: Store, robot: np.ndarray, initial) -> float:
    """Mean RMS of the open-loop plan from each held-out episode's first frame against its demo."""
    errors = []
    for e in store.val_episodes:
        start, end = int(store.episode_starts[e]), int(store.episode_ends[e])
        planned = agent.plan_from(initial(np.array([e]), False), end - start)
        errors.append(float(np.sqrt(np.mean((planned - robot[start:end]) ** 2))))
    return float(np.mean(errors))
