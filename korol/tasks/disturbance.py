"""Disturbances: the task's object or goal moved once during an episode (evaluate's ``perturb``).

Each task's spec names what moves (``TaskSpec.disturbance``): the door frame, the nail board's
height, the relocation target, the pen's goal orientation, the toy-relocation target frame, the
shape sorter, the teapot. At a step drawn uniformly from the spec's ``window`` that value is moved
by an offset whose size per component is drawn uniformly from ``magnitude`` and whose sign is
drawn among those that keep it inside ``bounds`` (the task's case ranges: the moved object is
always where a case could have put it, so every method has seen such a layout in its demos).

The draw is seeded from the case seed alone (``draw_disturbance``), so a case is disturbed the
same way for every method and for the expert. The runner applies it before the step's action
(``korol.rollout.execute.run_episode``); the env's ``disturbed_value`` and
``set_disturbed_value`` read and write the moved quantity.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from korol.errors import KorolError

if TYPE_CHECKING:
    from korol.tasks.base import TaskEnv

__all__ = ["Disturbance", "DisturbanceSpec", "case_disturbance", "draw_disturbance"]

_STREAM = 0xD157  # the disturbance's own generator stream of a case seed


@dataclass(frozen=True)
class DisturbanceSpec:
    """What a task's disturbance moves and how far (see the module docstring)."""

    moves: str  # in words, e.g. "door frame position (x, z)"
    window: tuple[int, int]  # the step is drawn from low..high inclusive
    magnitude: tuple[tuple[float, float], ...]  # per component: |offset| ~ U(low, high)
    bounds: tuple[tuple[float, float], ...]  # per component: the moved value stays inside

    def __post_init__(self) -> None:
        if len(self.magnitude) != len(self.bounds):
            raise KorolError(f"disturbance of {self.moves}: {len(self.magnitude)} magnitudes for "
                             f"{len(self.bounds)} bounds")
        if not 0 <= self.window[0] <= self.window[1]:
            raise KorolError(f"disturbance of {self.moves}: window {self.window} is not 0 <= low <= high")


@dataclass(frozen=True)
class Disturbance:
    """One case's disturbance: before the action of ``step``, add ``offset`` to the moved value."""

    step: int
    offset: tuple[float, ...]

    def to_dict(self) -> dict[str, object]:
        return {"step": self.step, "offset": list(self.offset)}


def draw_disturbance(spec: DisturbanceSpec, seed: int, value: np.ndarray, horizon: int) -> Disturbance:
    """Return case ``seed``'s disturbance of the moved ``value`` (its value at the reset).

    A component whose offset fits inside the bounds either way gets a random sign; one that fits
    only one way gets that sign; one that fits neither is moved to the farther bound."""
    value = np.asarray(value, np.float64)
    if value.shape != (len(spec.bounds),):
        raise KorolError(f"disturbance of {spec.moves}: the moved value has shape {value.shape}, "
                         f"expected ({len(spec.bounds)},)")
    low, high = spec.window
    if high >= horizon:
        raise KorolError(f"disturbance of {spec.moves}: window {spec.window} reaches past the "
                         f"horizon of {horizon} steps")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _STREAM]))
    step = int(rng.integers(low, high + 1))
    offset = []
    for v, (m_lo, m_hi), (b_lo, b_hi) in zip(value, spec.magnitude, spec.bounds):
        size, coin = rng.uniform(m_lo, m_hi), rng.random()
        fits = [s for s in (1.0, -1.0) if b_lo <= v + s * size <= b_hi]
        if len(fits) == 2:
            offset.append(size if coin < 0.5 else -size)
        elif fits:
            offset.append(fits[0] * size)
        else:
            offset.append((b_hi if b_hi - v >= v - b_lo else b_lo) - v)
    return Disturbance(step, tuple(float(o) for o in offset))


def case_disturbance(seed: int, horizon: int) -> Callable[[TaskEnv], Disturbance]:
    """Return the draw of case ``seed``'s disturbance from its freshly reset env (what
    ``run_episode`` and ``roll_out_expert`` take); a task without one is a one-line error."""

    def draw(env: TaskEnv) -> Disturbance:
        if env.disturbance is None:
            raise KorolError(f"{env.spec.name}: this task defines no disturbance; set evaluate.perturb false")
        return draw_disturbance(env.disturbance, seed, env.disturbed_value(), horizon)

    return draw
