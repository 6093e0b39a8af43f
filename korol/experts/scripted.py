"""Scripted Kinova experts: waypoint state machines over the privileged layout of an episode.

At ``reset`` the expert reads the episode's layout (``env.layout()``: target frame, teapot handle
or sorter pose) and plans a list of waypoints (grip-site position, yaw about the vertical,
gripper open 1 / closed 0, steps to wait there). Each ``act`` moves a commanded target towards the
current waypoint at a bounded speed and returns it as the action, a 7-D robot-state target
(``korol.tasks.kinova.adapter``: position, rotation vector ``(0, 0, yaw)``, gripper opening). A
waypoint counts as reached when the target is on it and the grip site within its tolerance.

Demos differ through randomisation seeded from the episode seed: the speed, the carrying height,
where in the target the object is released, the wait times, and a small (1 mm) jitter on every
commanded position.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from korol.errors import KorolError
from korol.tasks.base import TaskEnv
from korol.tasks.kinova import dims
from korol.tasks.registry import TaskSpec

__all__ = ["ScriptedExpert", "Waypoint", "make_scripted_expert"]

OPEN, CLOSED = 1.0, 0.0
TOP = dims.TABLE_TOP
# Grip-site height above the object's centre when it is held (pads sit 4 mm above the site).
HELD_DEPTH = 0.004


@dataclass(frozen=True)
class Waypoint:
    pos: np.ndarray  # (3,) grip-site position, world
    yaw: float  # rad about the vertical, relative to the home orientation
    grip: float  # OPEN or CLOSED
    wait: int = 0  # steps to stay once reached
    tol: float = 0.01  # m, grip site to waypoint distance that counts as reached
    speed: float = 1.0  # times the expert's speed, on the way to this waypoint


Planner = Callable[[dict, np.ndarray, np.random.Generator], list[Waypoint]]


def _wrap_quarter(yaw: float) -> float:
    """Return ``yaw`` modulo 90 degrees, in [-45, 45) degrees (a square's symmetry)."""
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def _wrap_half(yaw: float) -> float:
    """Return ``yaw`` modulo 180 degrees, in [-90, 90) degrees (a parallel gripper's symmetry)."""
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


def _in_frame(centre: np.ndarray, yaw: float, dx: float, dy: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([centre[0] + c * dx - s * dy, centre[1] + s * dx + c * dy])


def plan_toy_relocation(layout: dict, start: np.ndarray, rng: np.random.Generator) -> list[Waypoint]:
    """Carry the held toy over the frame, lower it to just above the table, open, back off."""
    tpos, tyaw = layout["target_pos"], float(layout["target_yaw"])
    yaw = _wrap_quarter(tyaw) + rng.uniform(-0.1, 0.1)  # square the toy up with the frame, roughly
    xy = _in_frame(tpos, tyaw, *rng.uniform(-0.02, 0.02, size=2))
    carry_z = TOP + rng.uniform(0.10, 0.14)
    release_z = TOP + dims.TOY_HALF[2] - HELD_DEPTH + rng.uniform(0.008, 0.015)
    return [
        Waypoint(np.array([*xy, carry_z]), yaw, CLOSED, tol=0.02),
        Waypoint(np.array([*xy, release_z]), yaw, CLOSED, wait=int(rng.integers(1, 4)), tol=0.006,
                 speed=0.6),
        Waypoint(np.array([*xy, release_z]), yaw, OPEN, wait=int(rng.integers(8, 11))),
        Waypoint(np.array([*xy, TOP + rng.uniform(0.12, 0.16)]), yaw, OPEN),
    ]


def plan_pickup(layout: dict, start: np.ndarray, rng: np.random.Generator) -> list[Waypoint]:
    """Come down over the handle bar with the fingers across it, close, lift 15-18 cm."""
    handle, pot_yaw = layout["handle_pos"], float(layout["teapot_yaw"])
    yaw = _wrap_half(pot_yaw)  # fingers close along the teapot's y axis: across the bar
    xy = handle[:2] + rng.uniform(-0.003, 0.003, size=2)
    grasp_z = TOP + rng.uniform(0.047, 0.055)
    return [
        Waypoint(np.array([*xy, TOP + rng.uniform(0.15, 0.18)]), yaw, OPEN, tol=0.01),
        Waypoint(np.array([*xy, grasp_z]), yaw, OPEN, wait=int(rng.integers(2, 5)), tol=0.005,
                 speed=0.5),
        # the fingers take ~8 steps to close on the bar; a replayed plan closes ~2 steps later
        Waypoint(np.array([*xy, grasp_z]), yaw, CLOSED, wait=int(rng.integers(11, 14))),
        Waypoint(np.array([*xy, grasp_z + rng.uniform(0.15, 0.18)]), yaw, CLOSED),
    ]


def plan_insertion(layout: dict, start: np.ndarray, rng: np.random.Generator) -> list[Waypoint]:
    """Carry the held cube over the hole, squared up with the sorter, lower, open, back off."""
    spos, syaw, top = layout["sorter_pos"], float(layout["sorter_yaw"]), float(layout["sorter_top"])
    yaw = _wrap_quarter(syaw)  # the held cube's faces are parallel to the pads
    xy = spos[:2] + rng.uniform(-0.002, 0.002, size=2)
    cube_low = -HELD_DEPTH + dims.CUBE_HALF  # grip site above the cube's bottom face
    return [
        Waypoint(np.array([*xy, top + cube_low + rng.uniform(0.03, 0.05)]), yaw, CLOSED, tol=0.01),
        Waypoint(np.array([*xy, top + cube_low + rng.uniform(0.004, 0.008)]), yaw, CLOSED,
                 wait=int(rng.integers(2, 5)), tol=0.004, speed=0.5),
        Waypoint(np.array([*xy, top + cube_low + 0.006]), yaw, OPEN, wait=int(rng.integers(8, 11))),
        Waypoint(np.array([*xy, top + rng.uniform(0.10, 0.14)]), yaw, OPEN),
    ]


PLANNERS: dict[str, Planner] = {
    "toy-relocation": plan_toy_relocation,
    "pickup": plan_pickup,
    "insertion": plan_insertion,
}


class ScriptedExpert:
    """Follows a task planner's waypoints with a speed-limited target; see the module docstring."""

    def __init__(self, planner: Planner, control_freq: float = 20.0, speed: float = 0.3,
                 yaw_speed: float = 1.5, jitter: float = 0.001) -> None:
        self.planner = planner
        self.dt = 1.0 / control_freq
        self.base_speed, self.yaw_speed, self.jitter = speed, yaw_speed, jitter

    def reset(self, env: TaskEnv, seed: int) -> None:
        self.seed = int(seed)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5C41]))
        self.speed = self.base_speed * self.rng.uniform(0.8, 1.2)
        self.start = env.robot_state()
        self.target = self.start[:3].copy()
        self.yaw = float(self.start[5])
        self.waypoints = self.planner(env.layout(), self.start, self.rng)
        self.index, self.waited = 0, 0

    def layout_changed(self, env: TaskEnv) -> None:
        """Re-plan the waypoints on the env's new layout (a disturbance moved the target, the
        sorter or the teapot), with the same random draws as at the reset, and go on from the
        current waypoint."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5C41]))
        rng.uniform(0.8, 1.2)  # the speed's draw, so the planner's draws are the reset's
        self.waypoints = self.planner(env.layout(), self.start, rng)

    @property
    def done(self) -> bool:
        """Whether the last waypoint has been reached (the expert then holds it)."""
        return self.index >= len(self.waypoints)

    def act(self, env: TaskEnv) -> np.ndarray:
        wp = self.waypoints[min(self.index, len(self.waypoints) - 1)]
        step = wp.pos - self.target
        dist = np.linalg.norm(step)
        max_step = self.speed * wp.speed * self.dt
        self.target = wp.pos.copy() if dist <= max_step else self.target + step * (max_step / dist)
        self.yaw += float(np.clip(wp.yaw - self.yaw, -self.yaw_speed * self.dt,
                                  self.yaw_speed * self.dt))
        if not self.done and np.allclose(self.target, wp.pos) and abs(self.yaw - wp.yaw) < 1e-9:
            if np.linalg.norm(env.robot_state()[:3] - wp.pos) < wp.tol:
                self.waited += 1
                if self.waited > wp.wait:
                    self.index, self.waited = self.index + 1, 0
        pos = self.target + self.rng.normal(0.0, self.jitter, size=3)
        return np.concatenate([pos, [0.0, 0.0, self.yaw], [wp.grip]])


def make_scripted_expert(spec: TaskSpec, **options: Any) -> ScriptedExpert:
    """Return the scripted expert of a Kinova task (``options``: speed, yaw_speed, jitter)."""
    planner = PLANNERS.get(spec.name)
    if planner is None:
        raise KorolError(f"no scripted expert for task {spec.name!r}; "
                         f"scripted tasks: {', '.join(sorted(PLANNERS))}")
    return ScriptedExpert(planner, **options)
