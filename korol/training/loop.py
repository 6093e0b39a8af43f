"""One fit loop for the methods trained by gradient steps (after robomimic's single training loop
over ``train_on_batch``): the method gives its model, its batches, its loss and its validation
metric as a ``Trainee``; the loop owns the epochs, validation every k epochs, the tracker, the
curves, snapshots, the model checkpoint, and the resume checkpoint that lets a killed run go on.
BC, NDP and Diffusion Policy hand it their functions (``EpochTrainee``); KOROL's Algorithm 1 is a
trainee whose ``begin`` fits K on the untrained features and whose epochs end in K's refit
(``korol.methods.korol.train.KorolTrainee``).

Resuming: every ``CHECKPOINT_EVERY_S`` seconds of training, and after the last epoch, the loop
writes ``<out>.ckpt/latest.pt``: the trainee's state (its modules, optimiser and schedules), the
numpy generator the run draws its batches from, torch's global generator (the noise of Diffusion
Policy, the encoder's random shift) and the curves so far, with the run's fingerprint (the store's
content, the variant's resolved settings, seed, device and the method's code hashes). A rerun of
the same variant on the same store continues from it, and its checkpoint is the one the
uninterrupted run writes, tensor for tensor; a resume file of another run is set aside in one
line. A finished run removes it unless ``FitRun.keep_resume``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from korol.atomic import write_csv
from korol.checkpoint import read_checkpoint, save_checkpoint
from korol.errors import KorolError

if TYPE_CHECKING:
    from korol.data.store import Store
    from korol.methods import FitRun

__all__ = ["CHECKPOINT_EVERY_S", "EpochTrainee", "Trainee", "fingerprint", "fit_loop", "remove_resume", "resume_state", "rng_from_state",
           "rng_state"]

CHECKPOINT_EVERY_S = 30.0  # seconds of training between two writes of latest.pt


class Trainee:
    """What a method hands ``fit_loop``.

    ``train_epoch(epoch)`` runs epoch ``epoch`` (1-based) over the method's batches, stepping its
    optimiser, and returns the row's training fields (``train_loss``, ``lr``); ``validate(epoch)``
    returns the validation fields of a validated epoch; ``payload()`` the model checkpoint's
    content after the last epoch. ``modules``, ``optimisers`` and ``schedules`` (anything with
    ``state_dict`` / ``load_state_dict``) are what changes during training; a trainee with more
    (a learning rate it keeps itself, a step count) extends ``state`` / ``load_state``."""

    modules: Sequence[torch.nn.Module] = ()
    optimisers: Sequence[Any] = ()
    schedules: Sequence[Any] = ()
    # a row of the curves every epoch (``unvalidated`` filling the validation fields of the
    # epochs between validations), not only every validated one
    rows_every_epoch: bool = False
    unvalidated: dict[str, float] = {}

    def begin(self) -> dict[str, float] | None:
        """A fresh run's first step before any epoch; a row for epoch 0 or None (KOROL: K
        fitted on the untrained encoder's features, validated)."""
        return None

    def train_epoch(self, epoch: int) -> dict[str, float]:
        raise NotImplementedError

    def validate(self, epoch: int) -> dict[str, float]:
        raise NotImplementedError

    def recorded(self, row: dict[str, float]) -> None:
        """Called with each row once it is complete (KOROL: keeps the best epoch's model)."""

    def payload(self, epoch: int | None = None) -> dict[str, Any]:
        """The model checkpoint's content: after the last epoch (``None``), or as it is after
        ``epoch`` for a snapshot (``FitRun.snapshots``)."""
        raise NotImplementedError

    def state(self) -> dict[str, Any]:
        return {"modules": [m.state_dict() for m in self.modules],
                "optimisers": [o.state_dict() for o in self.optimisers],
                "schedules": [s.state_dict() for s in self.schedules]}

    def load_state(self, state: dict[str, Any]) -> None:
        for kind in ("modules", "optimisers", "schedules"):
            for part, saved in zip(getattr(self, kind), state[kind], strict=True):
                part.load_state_dict(saved)


def rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """A numpy generator's state as plain numbers (what a checkpoint holds)."""
    s = rng.bit_generator.state
    return {"bit_generator": s["bit_generator"], "state": int(s["state"]["state"]),
            "inc": int(s["state"]["inc"]), "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"])}


def rng_from_state(d: dict[str, Any], rng: np.random.Generator | None = None) -> np.random.Generator:
    """Set ``rng`` (or a new generator) to the state ``rng_state`` recorded; return it."""
    rng = rng if rng is not None else np.random.default_rng()
    rng.bit_generator.state = {"bit_generator": d["bit_generator"],
                               "state": {"state": d["state"], "inc": d["inc"]},
                               "has_uint32": d["has_uint32"], "uinteger": d["uinteger"]}
    return rng


def fingerprint(run: FitRun, store: Store, device: torch.device, module: str = __name__) -> dict[str, Any]:
    """What a resumed run must share with the one that wrote latest.pt: the store's content,
    the variant's resolved settings, seed and device, and the method's code: every module it
    imports (``run.code``, else ``module``'s import closure), so that a change which makes DVC
    rerun the stage also refuses the resume."""
    from korol.code_hash import method_code

    return {"store": store.fingerprint, "train": run.settings.model_dump(), "seed": run.seed,
            "device": device.type, "code": run.code or method_code(module)}


_WHAT_DIFFERS = {"store": "the store's content", "train": "the variant's settings", "seed": "base.seed",
                 "device": "the device", "code": "the training code"}


def resume_state(latest: Path, fingerprint: dict[str, Any]) -> dict[str, Any] | None:
    """Return the trainer state of ``latest`` if it was written by this very run; else say in
    one line why training starts afresh and return None. A corrupt file is an error."""
    if not latest.is_file():
        return None
    saved = read_checkpoint(latest, "resume checkpoint", f"delete {latest} to train from the start")
    theirs = saved.get("fingerprint", {})
    differs = [what for key, what in _WHAT_DIFFERS.items() if theirs.get(key) != fingerprint[key]]
    if theirs.get("code") != fingerprint["code"]:
        old = theirs.get("code") or {}
        changed = sorted(m for m in set(old) | set(fingerprint["code"]) if old.get(m) != fingerprint["code"].get(m))
        differs[differs.index(_WHAT_DIFFERS["code"])] += f" ({', '.join(changed[:3])}{', ...' if len(changed) > 3 else ''})"
    if differs:
        print(f"{latest}: not resumed, {' and '.join(differs)} changed since it was written; "
              "training from the start")
        return None
    return saved["state"]


def remove_resume(latest: Path) -> None:
    """Remove ``latest`` and its folder when that is left empty (a folder the user passed keeps
    what else it holds)."""
    latest.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        latest.parent.rmdir()


def fit_loop(run: FitRun, store: Store, trainee: Trainee, epochs: int, validate_every: int,
             rng: np.random.Generator, fields: Sequence[str], device: torch.device,
             stop_after: int | None = None, checkpoint_dir: Path | None = None,
             code_module: str = __name__) -> list[dict[str, float]] | None:
    """Train ``trainee`` for ``epochs`` epochs, validating every ``validate_every`` and after the
    last (each validated epoch one row of the curves, or every epoch with
    ``trainee.rows_every_epoch``; ``fields`` the columns), resuming from ``latest.pt`` in
    ``checkpoint_dir`` (default ``<run.out>.ckpt``) when that run's fingerprint matches; save the
    model after each epoch of ``run.snapshots``, then ``run.out`` from ``trainee.payload()`` and the
    curves to ``run.curves``; return the rows. ``rng`` is the generator the trainee draws its
    batches from (set in place on a resume); ``code_module`` names the code a resume
    must share when ``run.code`` is not set. ``stop_after`` (tests) ends the run after that many
    epochs in total, latest.pt written, without ``run.out``, and returns None."""
    out = Path(run.out)
    latest = (checkpoint_dir or out.with_suffix(".ckpt")) / "latest.pt"
    mark = fingerprint(run, store, device, code_module)
    history: list[dict[str, float]] = []
    done = 0
    state = resume_state(latest, mark)
    if state is not None:
        trainee.load_state(state["trainee"])
        rng_from_state(state["rng"], rng)
        torch.set_rng_state(state["torch_rng"])
        history, done = list(state["history"]), int(state["epoch"])
        print(f"resuming {run.variant} training from {latest} after epoch {done}")
    else:
        first = trainee.begin()
        if first is not None:
            history.append(first)
            trainee.recorded(first)
            run.tracker.log_metrics({k: v for k, v in first.items() if k != "epoch"}, step=0)
    last_write = time.perf_counter()
    for epoch in range(done + 1, epochs + 1):
        if stop_after is not None and epoch - 1 >= stop_after:
            return None
        row = {"epoch": epoch, **trainee.train_epoch(epoch)}
        validated = epoch % validate_every == 0 or epoch == epochs
        if validated or trainee.rows_every_epoch:
            row.update(trainee.validate(epoch) if validated else trainee.unvalidated)
            history.append(row)
            trainee.recorded(row)
            run.tracker.log_metrics({k: v for k, v in row.items() if k != "epoch"}, step=epoch)
        if epoch in run.snapshots:  # the model as it is now (train --snapshot)
            save_checkpoint(run.snapshots[epoch], trainee.payload(epoch))
        if time.perf_counter() - last_write >= CHECKPOINT_EVERY_S or epoch in (epochs, stop_after):
            save_checkpoint(latest, {"fingerprint": mark, "state": {
                "trainee": trainee.state(), "rng": rng_state(rng),
                "torch_rng": torch.get_rng_state(), "history": history, "epoch": epoch}})
            last_write = time.perf_counter()
    if run.curves is not None:
        write_csv(run.curves, history, list(fields))
    save_checkpoint(out, trainee.payload())
    if not run.keep_resume:
        remove_resume(latest)
    return history

class EpochTrainee(Trainee):
    """A ``Trainee`` from a method's own functions: ``train_epoch``, ``validate`` and ``payload``
    as above; ``extra``, a ``(get, set)`` pair for state the method keeps outside its modules,
    optimisers and schedules (a learning rate it decays itself, a step count)."""

    def __init__(self, train_epoch: Callable[[int], dict[str, float]],
                 validate: Callable[[int], dict[str, float]], payload: Callable[[], dict[str, Any]],
                 modules: Sequence[torch.nn.Module] = (), optimisers: Sequence[Any] = (),
                 schedules: Sequence[Any] = (),
                 extra: tuple[Callable[[], dict[str, Any]], Callable[[dict[str, Any]], None]] | None = None) -> None:
        self._train, self._validate, self._payload, self._extra = train_epoch, validate, payload, extra
        self.modules, self.optimisers, self.schedules = list(modules), list(optimisers), list(schedules)

    def train_epoch(self, epoch: int) -> dict[str, float]:
        return self._train(epoch)

    def validate(self, epoch: int) -> dict[str, float]:
        return self._validate(epoch)

    def payload(self, epoch: int | None = None) -> dict[str, Any]:
        if epoch is not None:
            raise KorolError(f"{self._payload.__qualname__}: this method saves no epoch snapshots")
        return self._payload()

    def state(self) -> dict[str, Any]:
        return {**super().state(), "extra": self._extra[0]() if self._extra else {}}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        if self._extra:
            self._extra[1](state["extra"])
