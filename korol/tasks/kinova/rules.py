"""The Kinova tasks' success rules, on the measures that the envs report (no simulator import)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from korol.tasks.kinova import dims

__all__ = ["cube_in_sorter", "pickup_success", "toy_released_in_target"]

PICKUP_LIFT = 0.10  # m above the resting height
PICKUP_HOLD_STEPS = 5  # lifted on each of the last this many steps
TOY_REST_SPEED = 0.05  # m/s
OPEN_RELEASED = 0.8  # gripper opening above which the gripper counts as open

Measures = Mapping[str, float]


def toy_released_in_target(m: Measures) -> bool:
    """Toy centre inside the frame, resting on the table, gripper open and not touching it."""
    return (m["toy_offset"] < dims.FRAME_INNER_HALF
            and m["toy_height"] < max(dims.TOY_HALF) + 0.01
            and m["toy_speed"] < TOY_REST_SPEED
            and m["gripper_opening"] > OPEN_RELEASED
            and m["toy_gripper_contact"] == 0)


def pickup_success(history: Sequence[Measures]) -> bool:
    """Teapot lifted >= 10 cm on each of the last 5 steps and its handle touched at the end."""
    last = list(history[-PICKUP_HOLD_STEPS:])
    return (len(last) == PICKUP_HOLD_STEPS
            and all(m["lift"] >= PICKUP_LIFT for m in last)
            and last[-1]["handle_contact"] > 0)


def cube_in_sorter(m: Measures) -> bool:
    """Cube centre inside the sorter's walls, wholly below its top, not held by the gripper."""
    inner = dims.SORTER_HALF - dims.SORTER_WALL
    return m["cube_offset"] < inner and m["cube_depth"] > 0 and m["cube_gripper_contact"] == 0
