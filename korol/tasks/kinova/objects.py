"""The task objects, built from primitives as robosuite ``CompositeObject`` s (imports robosuite).

Sizes (``korol.tasks.kinova.dims``) suit the Panda gripper: the toy is 4 x 4 x 5 cm, the cube
4 cm, the teapot handle a 1.6 cm square bar. Fixed objects (target frame, shape sorter) have no joint;
the env places them each reset by writing their body pose into the model.
"""

from __future__ import annotations

import numpy as np
from robosuite.models.objects import CompositeObject

from korol.tasks.kinova.dims import *  # noqa: F403  (the sizes)

__all__ = ["cube", "shape_sorter", "target_frame", "teapot", "toy"]


def toy(name: str = "toy") -> CompositeObject:
    """A green block with a darker stripe, free to move (starts in the gripper)."""
    return CompositeObject(
        name=name,
        total_size=TOY_HALF,
        geom_types=["box", "box"],
        geom_sizes=[list(TOY_HALF), [TOY_HALF[0] + 0.0005, TOY_HALF[1] + 0.0005, 0.004]],
        geom_locations=[(0, 0, 0), (0, 0, 0.012)],
        geom_names=["block", "stripe"],
        geom_rgbas=[(0.15, 0.75, 0.2, 1), (0.05, 0.4, 0.1, 1)],
        geom_frictions=[(1.5, 0.01, 0.001), (1.5, 0.01, 0.001)],
        obj_types=["all", "visual"],
        density=400.0,
        locations_relative_to_center=True,
    )


def cube(name: str = "cube") -> CompositeObject:
    """A light blue cube (the gripper itself is dark blue), free to move (starts in the gripper)."""
    h = CUBE_HALF
    return CompositeObject(
        name=name,
        total_size=(h, h, h),
        geom_types=["box"],
        geom_sizes=[(h, h, h)],
        geom_locations=[(0, 0, 0)],
        geom_names=["block"],
        geom_rgbas=[(0.3, 0.7, 1.0, 1)],
        geom_frictions=[(1.5, 0.01, 0.001)],
        density=400.0,
        locations_relative_to_center=True,
    )


def target_frame(name: str = "target") -> CompositeObject:
    """A flat blue square outline lying on the table (visual only: nothing rests on its edge)."""
    inner, w, hz = FRAME_INNER_HALF, FRAME_BAR_HALF_WIDTH, FRAME_HALF_HEIGHT
    outer = inner + w
    long_bar = (outer + w, w, hz)
    side_bar = (w, outer - w, hz)
    return CompositeObject(
        name=name,
        total_size=(outer + w, outer + w, hz),
        geom_types=["box"] * 4,
        geom_sizes=[long_bar, long_bar, side_bar, side_bar],
        geom_locations=[(0, outer, 0), (0, -outer, 0), (outer, 0, 0), (-outer, 0, 0)],
        geom_names=["bar_py", "bar_ny", "bar_px", "bar_nx"],
        geom_rgbas=[(0.1, 0.2, 0.95, 1)] * 4,
        obj_types="visual",
        joints=None,
        locations_relative_to_center=True,
    )


def shape_sorter(name: str = "sorter") -> CompositeObject:
    """A hollow box (four walls and a lid) with a square hole in the lid; body origin on the table."""
    s, t, hole, top = SORTER_HALF, SORTER_WALL, SORTER_HOLE_HALF, SORTER_HEIGHT
    wall_hz = (top - t) / 2  # walls stand on the table up to the lid
    lid_z = top - t / 2
    strip = (s - hole) / 2  # lid strips on each side of the hole
    sizes = [
        (s, t / 2, wall_hz), (s, t / 2, wall_hz), (t / 2, s - t, wall_hz), (t / 2, s - t, wall_hz),
        (s, strip, t / 2), (s, strip, t / 2), (strip, hole, t / 2), (strip, hole, t / 2),
    ]
    locations = [
        (0, s - t / 2, wall_hz), (0, -s + t / 2, wall_hz),
        (s - t / 2, 0, wall_hz), (-s + t / 2, 0, wall_hz),
        (0, hole + strip, lid_z), (0, -hole - strip, lid_z),
        (hole + strip, 0, lid_z), (-hole - strip, 0, lid_z),
    ]
    wall_rgba, lid_rgba = (0.95, 0.75, 0.1, 1), (0.9, 0.45, 0.1, 1)
    return CompositeObject(
        name=name,
        total_size=(s, s, top / 2),
        geom_types=["box"] * 8,
        geom_sizes=sizes,
        geom_locations=locations,
        geom_names=["wall_py", "wall_ny", "wall_px", "wall_nx",
                    "lid_py", "lid_ny", "lid_px", "lid_nx"],
        geom_rgbas=[wall_rgba] * 4 + [lid_rgba] * 4,
        joints=None,
        locations_relative_to_center=True,
    )


def teapot(name: str = "teapot") -> CompositeObject:
    """A light teapot: cylindrical body, lid knob, spout (+x) and a loop handle (-x).

    The handle is a vertical square bar at ``TEAPOT_HANDLE_RADIUS`` on the body's -x side, joined
    to the body by two horizontal struts; a top-down grasp closes on the bar across y.
    """
    r, hz = TEAPOT_BODY_RADIUS, TEAPOT_BODY_HALF_HEIGHT
    hb, hh, hr = TEAPOT_HANDLE_HALF, TEAPOT_HANDLE_HALF_HEIGHT, TEAPOT_HANDLE_RADIUS
    strut_half_len = (hr - r) / 2 + hb / 2
    strut_x = -(r + strut_half_len) + 0.004  # overlap the body a little
    spout_quat = (np.cos(np.pi / 8), 0, np.sin(np.pi / 8), 0)  # tilted 45 degrees up and out
    body_rgba, handle_rgba = (0.85, 0.85, 0.9, 1), (0.6, 0.15, 0.15, 1)
    return CompositeObject(
        name=name,
        total_size=(hr + hb, r, hz + 0.012),
        geom_types=["cylinder", "sphere", "capsule", "box", "box", "box"],
        geom_sizes=[(r, hz), (0.012,), (0.01, 0.035), (hb, hb, hh),
                    (strut_half_len, hb, 0.005), (strut_half_len, hb, 0.005)],
        geom_locations=[(0, 0, 0), (0, 0, hz), (r + 0.02, 0, 0.0), (-hr, 0, 0.005),
                        (strut_x, 0, 0.005 + hh - 0.005), (strut_x, 0, 0.005 - hh + 0.005)],
        geom_quats=[None, None, spout_quat, None, None, None],
        geom_names=["body", "knob", "spout", "handle_bar", "handle_top", "handle_bottom"],
        geom_rgbas=[body_rgba, body_rgba, body_rgba, handle_rgba, handle_rgba, handle_rgba],
        geom_frictions=[(1.0, 0.005, 0.0001)] * 3 + [(2.0, 0.05, 0.001)] * 3,
        geom_condims=[3, 3, 3, 4, 4, 4],
        density=[60.0, 60.0, 60.0, 300.0, 300.0, 300.0],
        locations_relative_to_center=True,
    )
