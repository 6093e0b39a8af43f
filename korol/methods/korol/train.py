"""KOROL training, Algorithm 1 of the paper: the object-feature extractor f_theta learned through
the rollout of a Koopman operator K that is refitted on its features every M epochs.

* Before training and after the epochs ``korol.methods.korol.schedule`` names (every ``refit_every``
  = M epochs): encode every training frame (eval mode, no grad), fit K by least squares on
  ``lift(robot_state, feature)`` (``refit_operator``; lines 2-3 and 16-20 of Algorithm 1).
  ``refit_every = 0`` fits K once only (the M = infinity ablation).
* Each optimiser step: a batch of windows (episode, t0) of ``horizon`` N steps, drawn as the
  schedule's ``sampling`` says; o_0 = f_theta(y_t0), z_0 = lift(x_t0, o_0), z_{t+1} = K z_t;
  gradients flow through the powers of K into f_theta (``train_epoch``). The loss (eq. 5 with
  the reference's L1): ``loss = sum``, the L1 of the unlifted robot states against the demo's
  summed over the horizon and the state, averaged over the batch; ``reference``, the reference
  code's 0.05 x the sum over windows and steps of the L1 averaged over the state, plus, with
  ``feature_loss_every`` k > 0 (its door script), the L1 between K's object part at steps k, 2k,
  ... and f_theta of those frames (``reference_window_loss``). Under Adam the two scalings differ
  only in how a smaller last batch weighs.
* ``loss_weights = std`` divides each state dimension's error by its std over the training frames
  (``loss_weights``); ``none`` is the reference's plain sum. On insertion the plain sum is mostly
  the gripper's yaw (std 0.44 rad) while success hangs on its position (0.04-0.09 m).
* Adam (betas 0.9, 0.999) at the schedule's learning rate of each epoch (linear decay to
  ``lr * lr_final_fraction``, or the reference's steps), re-created every epoch with
  ``optimiser_per_epoch``.
* ``first_frame_fraction`` of each batch's windows start at an episode's first frame (t0 = 0),
  the rest uniformly over all windows, as the reference samples them all (fraction 0). Execution
  plans only from the first frame, while a window from later in the episode can mostly be
  predicted from the robot state alone (docs/training.md, "KOROL training on a CPU budget", has the
  measurements behind this and the default profile's lr and ridge).
* Every ``validate_every`` epochs (and the last) also records ``val_loss`` and ``val_plan_rms``:
  the RMS robot-state error of the plan rolled out from each held-out episode's first frame over
  the whole episode, which is what execution does.
  ``select = best`` saves the (f_theta, K) pair of the epoch with the lowest one (epoch 0, the
  untrained encoder, included); ``last`` saves the last epoch's.

The epochs run in the one fit loop (``korol.training.loop.fit_loop``; ``KorolTrainee`` here):
K's first fit is its ``begin``, the refit its hook after each epoch, and the loop writes the
curves (a row every epoch), the snapshots, the model and ``latest.pt`` (encoder, K, optimiser,
epoch, RNG states, the rows so far, with the run's fingerprint) every ``CHECKPOINT_EVERY_S``
seconds and after the last epoch. A rerun resumes from it only when the store's content, the
train params, seed and device and the method's code all match, and then ends with the same
weights as an uninterrupted run; otherwise it says which of them differs and starts afresh.
"""

from __future__ import annotations


import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from korol.data.dct import model_input
from korol.data.sampler import window_index
from korol.data.store import Store
from korol.errors import KorolError
from korol.koopman import FitInfo, fit_operator, lift, lifted_dim, object_slice, plan, rollout, spectral_radius, unlift
from korol.models.build import build_encoder, resolve_device
from korol.models.encoder import encoder_adam
from korol.methods.korol.schedule import Schedule
from korol.training.loop import Trainee, fit_loop

if TYPE_CHECKING:
    from korol.methods import FitRun
    from korol.methods.korol import KorolSettings

__all__ = ["KorolTrainer", "train_korol"]


@dataclass
class _Frames:
    """The store's arrays in memory, as the trainer reads them."""

    rgbd: np.ndarray  # (T, 4, H, W) uint8
    dct: np.ndarray | None  # (T, 4, H, W) float16
    goal: np.ndarray  # (T, g) float32
    robot: np.ndarray  # (T, n) float32
    starts: np.ndarray
    ends: np.ndarray

    def images(self, frames: np.ndarray) -> torch.Tensor:
        dct = self.dct[frames] if self.dct is not None else None
        return torch.from_numpy(model_input(self.rgbd[frames], dct, with_dct=self.dct is not None))


@dataclass
class KorolTrainer:
    """State of one KOROL training run; see the module docstring for the algorithm."""

    store: Store
    cfg: KorolSettings
    seed: int
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    encode_batch: int = 64

    def __post_init__(self) -> None:
        torch.manual_seed(self.seed)
        self.rng = np.random.default_rng(self.seed)
        s = self.store
        self.frames = _Frames(
            rgbd=s.read("rgbd"),
            dct=s.read("dct") if self.cfg.encoder.channels == "rgbd+dct" else None,
            goal=s.read("goal") if s.has("goal") else np.zeros((s.n_frames, 0), np.float32),
            robot=s.read("robot_state"),
            starts=s.episode_starts, ends=s.episode_ends,
        )
        self.n = self.frames.robot.shape[1]
        # a multi-task store's padding (korol.data.multi): 1 where a frame's task has the joint
        mask = getattr(s, "robot_mask", None)
        self.robot_mask = torch.from_numpy(mask).to(self.device) if mask is not None else None
        weights = loss_weights(s.stats("robot_state")["std"], self.cfg.loss_weights)
        self.loss_weights = torch.from_numpy(weights).to(self.device)
        self.encoder = build_encoder(self.cfg.encoder, s).to(self.device)
        self.k_learned = self.cfg.k_update == "gradient"
        if self.k_learned:  # a parameter from the start, so that the optimiser holds it
            p = lifted_dim(self.n, self.encoder.config["feature_size"])
            self.K = torch.nn.Parameter(torch.eye(p, device=self.device))
        self.optimiser = self.new_optimiser()
        lengths = s.episode_ends - s.episode_starts
        # N of eq. 5, shortened to the shortest episode if need be (one N for train and val)
        self.horizon = int(min(self.cfg.horizon, lengths.min() - 1))
        self.schedule = Schedule(self.cfg, s.episode_ends, s.train_episodes, self.horizon)
        self.val_windows = window_index(s.episode_ends, s.val_episodes, self.horizon)
        if not self.k_learned:
            self.K = torch.zeros(0)
        self.fit_info: FitInfo | None = None
        self.epoch = 0
        self.best: dict[str, Any] = {}  # epoch, val_plan_rms, encoder, K of the lowest val_plan_rms

    def new_optimiser(self) -> torch.optim.Adam:
        groups = [{"params": list(self.encoder.parameters()), "lr_scale": 1.0}]
        if self.k_learned:  # K at k_lr, following the schedule as the encoder's lr does
            groups.append({"params": [self.K], "lr_scale": self.cfg.k_lr / self.cfg.lr})
        return encoder_adam(groups, self.cfg.lr, self.device)

    def record(self, row: dict[str, float]) -> None:
        """With ``select = best``, consider an epoch's row (the fit loop keeps the rows)."""
        if self.cfg.select == "best":  # the copy costs a state dict in latest.pt
            self.consider_best(row["val_plan_rms"])

    def consider_best(self, val_plan_rms: float) -> None:
        """Keep the current (f_theta, K) as the best if its val_plan_rms is the lowest so far."""
        if self.best and not val_plan_rms < self.best["val_plan_rms"]:
            return
        self.best = {"epoch": self.epoch, "val_plan_rms": val_plan_rms,
                     "encoder": {k: v.detach().clone() for k, v in self.encoder.state_dict().items()},
                     "K": self.K.detach().cpu().double().clone()}

    # --- Algorithm 1, lines 2-3 and 16-20 ------------------------------------------------------
    @torch.no_grad()
    def encode(self, frames: np.ndarray) -> np.ndarray:
        """Return the object features (len(frames), m) of stored frames, eval mode."""
        self.encoder.eval()
        out = []
        for start in range(0, len(frames), self.encode_batch):
            out.append(self._encode_frames(frames[start:start + self.encode_batch]).double().cpu().numpy())
        return np.concatenate(out)

    def refit_operator(self) -> FitInfo:
        """Encode every training frame and refit K on lift(robot state, feature)."""
        trajectories = []
        for e in self.store.train_episodes:
            frames = np.arange(self.frames.starts[e], self.frames.ends[e])
            trajectories.append(lift(self.frames.robot[frames].astype(np.float64), self.encode(frames)))
        K, info = fit_operator(trajectories, ridge=self.cfg.ridge, return_info=True)
        if self.k_learned:
            with torch.no_grad():
                self.K.copy_(torch.from_numpy(K).float())
        else:
            self.K = torch.from_numpy(K).float().to(self.device)
        self.fit_info = info
        return info

    # --- Algorithm 1, lines 5-15 ---------------------------------------------------------------
    def window_loss(self, windows: np.ndarray) -> torch.Tensor:
        """Return the rollout loss of a batch of windows (rows episode, t0): with ``loss = sum``
        the L1 error summed over horizon and state, averaged over the windows; with
        ``reference`` the reference's 0.05 * sum over windows and steps of the L1 averaged over
        the state, plus its object-feature term when ``feature_loss_every`` is set."""
        if self.cfg.loss == "reference" or self.cfg.feature_loss_every:
            return self.reference_window_loss(windows)
        horizon = self.horizon
        t0 = self.frames.starts[windows[:, 0]] + windows[:, 1]
        steps = t0[:, None] + np.arange(horizon + 1)[None]  # (B, N+1) frame indices
        x = torch.from_numpy(self.frames.robot[steps]).to(self.device)  # (B, N+1, n)
        feature = self._encode_frames(t0)  # (B, m)
        planned = plan(self.K, x[:, 0], feature, horizon)  # (B, N+1, n), differentiable in feature
        error = (planned[:, 1:] - x[:, 1:]).abs() * self.loss_weights
        if self.robot_mask is not None:
            error = error * self.robot_mask[torch.from_numpy(steps[:, 1:])]
        return error.sum(dim=(1, 2)).mean()

    def reference_window_loss(self, windows: np.ndarray) -> torch.Tensor:
        """The reference's loss (door's ``Door_optimal_feature_training.py``): per window, the
        frames t0, t0 + k, t0 + 2k, ... (k = ``feature_loss_every``; t0 alone when 0) are encoded
        together, in train mode one window per forward pass, so BatchNorm's statistics are those
        of one window's frames; the rollout from (x_t0, o_t0) is compared at every step with the
        demo's robot state (L1 averaged over the state) and, at steps k, 2k, ..., its object part
        with the encoder's feature of that frame (L1 averaged over the feature, gradients into
        both sides). The sum over steps and windows is scaled by 0.05."""
        horizon, every = self.horizon, self.cfg.feature_loss_every
        t0 = self.frames.starts[windows[:, 0]] + windows[:, 1]
        steps = t0[:, None] + np.arange(horizon + 1)[None]
        x = torch.from_numpy(self.frames.robot[steps]).to(self.device)  # (B, N+1, n)
        offsets = self.window_offsets()
        frames = t0[:, None] + offsets[None]  # (B, F) frames encoded per window
        if self.encoder.training and every:
            feats = torch.stack([self._encode_frames(f) for f in frames])
        else:
            feats = self._encode_frames(frames.reshape(-1)).view(len(t0), len(offsets), -1)  # (B, F, m)
        z = rollout(self.K, lift(x[:, 0], feats[:, 0]), horizon)  # (B, N+1, p)
        n, m = x.shape[-1], feats.shape[-1]
        error = (unlift(z[:, 1:], n) - x[:, 1:]).abs() * self.loss_weights
        if self.robot_mask is None:
            robot = error.mean(dim=-1).sum()
        else:  # the mean over the joints the window's task has
            mask = self.robot_mask[torch.from_numpy(steps[:, 1:])]
            robot = ((error * mask).sum(dim=-1) / mask.sum(dim=-1)).sum()
        objects = (z[:, offsets[1:], object_slice(n, m)] - feats[:, 1:]).abs().mean(dim=-1).sum()
        return 0.05 * (robot + objects)

    def window_offsets(self) -> np.ndarray:
        """The frames of a window that the loss encodes, from t0: every ``feature_loss_every``
        steps, or t0 alone."""
        every = self.cfg.feature_loss_every
        return np.arange(0, self.horizon + 1, every) if every else np.zeros(1, np.int64)

    def _encode_frames(self, frames: np.ndarray) -> torch.Tensor:
        """f_theta of stored frames (with their goals), in the encoder's current mode."""
        goal = torch.from_numpy(self.frames.goal[frames]).to(self.device) if self.frames.goal.shape[1] else None
        return self.encoder(self.frames.images(frames).to(self.device), goal)

    def train_epoch(self) -> tuple[float, int]:
        """Run one epoch of the schedule's optimiser steps at its learning rate; return the mean
        training loss and the number of images encoded."""
        self.encoder.train()
        if self.cfg.optimiser_per_epoch:
            self.optimiser = self.new_optimiser()
        for group in self.optimiser.param_groups:
            group["lr"] = self.schedule.lr(self.epoch) * group.get("lr_scale", 1.0)
        losses, images = [], 0
        per_window = len(self.window_offsets())
        for windows in self.schedule.epoch_batches(self.rng):
            loss = self.window_loss(windows)
            self.optimiser.zero_grad()
            loss.backward()
            self.optimiser.step()
            losses.append(loss.item())
            images += len(windows) * per_window
        return float(np.mean(losses)), images

    @torch.no_grad()
    def validate(self, max_windows: int = 256) -> float:
        """Return the rollout loss on (a fixed, evenly spaced subset of) validation windows."""
        self.encoder.eval()
        idx = np.linspace(0, len(self.val_windows) - 1, min(max_windows, len(self.val_windows))).astype(int)
        losses = [self.window_loss(self.val_windows[idx[i:i + 64]]).item() * len(idx[i:i + 64])
                  for i in range(0, len(idx), 64)]
        return float(np.sum(losses) / len(idx))

    @torch.no_grad()
    def plan_rms(self, episodes) -> float:
        """Return the mean over episodes of the RMS error of the plan from the first frame."""
        K = self.K.detach().cpu().double().numpy()
        errors = []
        for e in episodes:
            start, end = self.frames.starts[e], self.frames.ends[e]
            x0 = self.frames.robot[start].astype(np.float64)
            planned = plan(K, x0, self.encode(np.array([start]))[0], int(end - start) - 1)
            error = planned - self.frames.robot[start:end]
            if self.robot_mask is not None:  # the episode's own joints
                error = error[:, self.robot_mask[start].cpu().numpy() > 0]
            errors.append(np.sqrt(np.mean(error ** 2)))
        return float(np.mean(errors))

    # --- checkpoints ---------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {
            "encoder": self.encoder.state_dict(), "encoder_config": self.encoder.config,
            "K": self.K.detach().cpu().double(), "optimiser": self.optimiser.state_dict(),
            "epoch": self.epoch, "best": self.best,  # the fit loop keeps the RNG states
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.encoder.load_state_dict(state["encoder"])
        if self.k_learned:
            with torch.no_grad():
                self.K.copy_(state["K"].float())
        else:
            self.K = state["K"].float().to(self.device)
        self.optimiser.load_state_dict(state["optimiser"])
        self.epoch = int(state["epoch"])
        self.best = dict(state["best"])


def loss_weights(std: np.ndarray, kind: str, floor: float = 0.05) -> np.ndarray:
    """Return the per-dimension weights (n,) of the rollout loss, averaging 1.

    ``std`` is each robot-state dimension's std over the training frames (the store's stats).
    ``none``: all ones (the reference's L1). ``std``: 1 / that std, floored at ``floor`` times the
    largest, so that a dimension in metres counts as much as one in radians and a nearly constant
    one is not blown up.
    """
    std = np.asarray(std, dtype=np.float64)
    if kind == "none":
        return np.ones(len(std), np.float32)
    w = 1.0 / np.maximum(std, floor * std.max())
    return (w / w.mean()).astype(np.float32)


HISTORY_FIELDS = ["epoch", "train_loss", "val_loss", "val_plan_rms", "refit", "spectral_radius", "condition_number",
                  "images_per_s", "lr"]



def snapshot_paths(out: str | Path, epochs: Sequence[int], method: str, total: int) -> dict[int, Path]:
    """``{epoch: snapshot_path(out, epoch)}`` for ``train --snapshot``, checked: only KOROL saves
    snapshots (``method`` is the variant's method), and only of epochs 1..``total``."""
    wanted = sorted(set(epochs))
    if wanted and method != "korol":
        raise KorolError(f"--snapshot: only KOROL variants save epoch snapshots (this one runs {method})")
    if wanted and not 1 <= wanted[0] <= wanted[-1] <= total:
        raise KorolError(f"--snapshot {wanted}: epochs of the run are 1..{total}")
    return {n: snapshot_path(out, n) for n in wanted}


def snapshot_path(out: str | Path, epoch: int) -> Path:
    """Where ``train --snapshot N`` saves the model after epoch N: ``<out stem>.epoch-<N>.pt``."""
    out = Path(out)
    return out.with_name(f"{out.stem}.epoch-{epoch}{out.suffix}")


def _model_payload(trainer: KorolTrainer, run: FitRun, store: Store, method: str, encoder: dict[str, Any],
                   K: torch.Tensor, epoch: int, extra: dict[str, Any] | None) -> dict[str, Any]:
    """Return the model checkpoint of (``encoder``, ``K``) as of ``epoch``."""
    return {**run.header(store, method), "n": trainer.n, "encoder": encoder,
            "encoder_config": trainer.encoder.config, "K": K, "channels": run.settings.encoder.channels,
            "depth_clip": store.depth_clip, "epochs": trainer.epoch, "selected_epoch": epoch, **(extra or {})}


class KorolTrainee(Trainee):
    """Algorithm 1 as the fit loop's trainee: K fitted before the first epoch, a row every epoch,
    K refitted after the epochs the schedule names (lines 16-20), the best epoch kept with
    ``select: best``."""

    rows_every_epoch = True
    unvalidated = {"val_loss": float("nan"), "val_plan_rms": float("nan")}

    def __init__(self, trainer: KorolTrainer, run: FitRun, store: Store, method: str,
                 extra: dict[str, Any] | None) -> None:
        self.trainer, self.run, self.store, self.method, self.extra = trainer, run, store, method, extra

    def begin(self) -> dict[str, float]:
        t = self.trainer
        identity = t.k_learned and self.run.settings.k_init == "identity"
        info = None if identity else t.refit_operator()  # K learned from the identity: no first fit
        return _row(0, float("nan"), t.validate(), t.plan_rms(self.store.val_episodes), True, info,
                    float("nan"), t.schedule.lr(0))

    def train_epoch(self, epoch: int) -> dict[str, float]:
        t = self.trainer
        start = time.perf_counter()
        lr = t.schedule.lr(t.epoch)
        train_loss, images = t.train_epoch()
        images_per_s = images / (time.perf_counter() - start)
        t.epoch = epoch
        refit = t.schedule.refit_after(epoch)
        info = t.refit_operator() if refit else t.fit_info  # the refit hook of Algorithm 1
        row = _row(epoch, train_loss, float("nan"), float("nan"), refit, info, images_per_s, lr)
        return {k: v for k, v in row.items() if k not in ("epoch", "val_loss", "val_plan_rms")}

    def validate(self, epoch: int) -> dict[str, float]:
        return {"val_loss": self.trainer.validate(), "val_plan_rms": self.trainer.plan_rms(self.store.val_episodes)}

    def recorded(self, row: dict[str, float]) -> None:
        self.trainer.record(row)

    def payload(self, epoch: int | None = None) -> dict[str, Any]:
        t = self.trainer
        if epoch is None and self.run.settings.select == "best":
            encoder, K, epoch = t.best["encoder"], t.best["K"], t.best["epoch"]
        else:
            encoder, K, epoch = t.encoder.state_dict(), t.K.detach().cpu().double(), t.epoch
        return _model_payload(t, self.run, self.store, self.method, encoder, K, epoch, self.extra)

    def state(self) -> dict[str, Any]:
        return self.trainer.state()

    def load_state(self, state: dict[str, Any]) -> None:
        self.trainer.load_state(state)


def train_korol(store: Store, run: FitRun, checkpoint_dir: Path | None = None,
                stop_after: int | None = None, method: str = "korol",
                extra: dict[str, Any] | None = None) -> dict[str, float]:
    """Run Algorithm 1 with ``run.settings`` through the fit loop (``korol.training.loop``:
    resuming from ``checkpoint_dir/latest.pt`` when it matches, default ``<out>.ckpt``) and write
    ``run.out`` (encoder + K + config) and the curves ``run.curves``; return the final metrics.
    ``stop_after`` ends the run after that many epochs in total without writing ``run.out`` (to
    test resuming; latest.pt is written at that epoch); ``method`` is the one the checkpoint names
    (its loader), ``extra`` more of what it records (a multi-task model's layout)."""
    cfg = run.settings
    device = resolve_device(run.device)
    trainer = KorolTrainer(store, cfg, run.seed, device)
    history = fit_loop(run, store, KorolTrainee(trainer, run, store, method, extra), cfg.epochs,
                       cfg.validate_every, trainer.rng, HISTORY_FIELDS, device,
                       stop_after if stop_after is not None else run.stop_after, checkpoint_dir, __name__)
    if history is None:
        return {}  # stopped early
    epoch = trainer.best["epoch"] if cfg.select == "best" else trainer.epoch
    K = trainer.best["K"] if cfg.select == "best" else trainer.K.detach().cpu().double()
    final = history[-1]
    refits = sum(1 for r in history if r["refit"])
    return {"final_train_loss": final["train_loss"], "final_val_loss": final["val_loss"],
            "initial_val_loss": history[0]["val_loss"], "final_val_plan_rms": final["val_plan_rms"],
            "initial_val_plan_rms": history[0]["val_plan_rms"], "selected_epoch": epoch,
            "selected_val_plan_rms": history[epoch]["val_plan_rms"], "refits": refits,
            "spectral_radius": spectral_radius(K), "epochs": trainer.epoch,
            "images_per_s": float(np.nanmean([r["images_per_s"] for r in history]))}


def _row(epoch: int, train_loss: float, val_loss: float, val_plan_rms: float, refit: bool,
         info: FitInfo | None, images_per_s: float, lr: float) -> dict[str, float]:
    return {"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss, "val_plan_rms": val_plan_rms,
            "refit": float(refit),
            "spectral_radius": info.spectral_radius if info else float("nan"),
            "condition_number": info.condition_number if info else float("nan"),
            "images_per_s": images_per_s, "lr": lr}
