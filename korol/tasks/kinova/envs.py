"""The three Kinova tasks as robosuite ``ManipulationEnv`` subclasses (importing this registers them).

Common set-up (``KorolKinovaTask``): robosuite's ``Kinova3`` arm with the ``PandaGripper`` (the
stock Robotiq85 cannot close on objects under ~6 cm), a 0.8 m table whose top is at z = 0.8, the
BASIC composite controller with an OSC_POSE arm in *absolute* world mode (kp = 300 by default;
kp = 150 lags a tracked plan, see ../shared/notes/robosuite-kinova.md), no robosuite cameras or
renderers (the adapter renders with ``korol.tasks.render``), ``hard_reset=False`` (one model for
the env's life) and ``ignore_done`` (the adapter owns the horizon).

Every layout comes from ``episode_rng``, which the adapter seeds before ``reset()``; robot joints
start at the Kinova3 home pose without noise. A task that starts with its object in the gripper
puts it between the fingers, closes them, and ``reset`` then runs ``settle_steps`` holding steps
so that the grasp is at rest when the episode starts.

Actions here are robosuite's own: ``[x, y, z, rx, ry, rz, g]`` = absolute world position and
rotation vector of the gripper's ``grip_site``, gripper sign (+1 close, -1 open).
"""

from __future__ import annotations

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.tasks import ManipulationTask
from scipy.spatial.transform import Rotation

from korol.tasks.kinova import dims
from korol.tasks.kinova import objects as O
from korol.tasks.kinova.rules import PICKUP_LIFT, cube_in_sorter, toy_released_in_target

__all__ = ["KorolCubeInsertion", "KorolKinovaTask", "KorolTeapotPickup", "KorolToyRelocation",
           "absolute_osc_config"]

TABLE_TOP = dims.TABLE_TOP
FINGER_TRAVEL = dims.FINGER_TRAVEL


def absolute_osc_config(kp: float = 300.0) -> dict:
    """Return Kinova3's composite controller config with its OSC arm in absolute world mode."""
    import robosuite

    cfg = robosuite.load_composite_controller_config(robot="Kinova3")
    arm = cfg["body_parts"]["right"]
    arm.update(input_type="absolute", input_ref_frame="world", kp=float(kp))
    return cfg


def _yaw_quat_wxyz(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _yaw_of_quat_wxyz(q: np.ndarray) -> float:
    return float(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_euler("ZYX")[0])


def _rotvec_of_quat_wxyz(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_rotvec()


class KorolKinovaTask(ManipulationEnv):
    """Shared plumbing: arm, table, seeded layout, gripper and contact helpers."""

    settle_steps = 0  # holding steps run at the end of reset (objects that start in the gripper)

    def __init__(self, robots="Kinova3", gripper_types="PandaGripper", controller_configs=None,
                 osc_kp: float = 300.0, table_full_size=(0.8, 0.8, 0.05), **kwargs):
        self.table_full_size = table_full_size
        self.table_offset = np.array((0.0, 0.0, TABLE_TOP))
        self.episode_rng = np.random.default_rng(0)
        if controller_configs is None:
            controller_configs = absolute_osc_config(osc_kp)
        options = dict(
            has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False,
            hard_reset=False, ignore_done=True, horizon=10**6, initialization_noise=None,
            renderer="mujoco",
        )
        options.update(kwargs)
        super().__init__(robots=robots, gripper_types=gripper_types,
                         controller_configs=controller_configs, **options)

    # -- model ------------------------------------------------------------------------------
    def _make_objects(self) -> list:
        raise NotImplementedError

    def _load_model(self):
        super()._load_model()
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(robot_model.base_xpos_offset["table"](self.table_full_size[0]))
        arena = TableArena(table_full_size=self.table_full_size, table_friction=(1.0, 5e-3, 1e-4),
                           table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        self.task_objects = self._make_objects()
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot_model],
                                      mujoco_objects=self.task_objects)

    def _setup_references(self):
        super()._setup_references()
        m = self.sim.model
        robot = self.robots[0]
        self.gripper = robot.gripper["right"]
        self.eef_site = robot.eef_site_id["right"]
        self.finger_qpos = np.array(robot._ref_gripper_joint_pos_indexes["right"])
        self.gripper_geoms = {m.geom_name2id(g) for g in self.gripper.contact_geoms}

    def _body_id(self, obj) -> int:
        return self.sim.model.body_name2id(obj.root_body)

    def _geom_ids(self, obj, names=None) -> set[int]:
        geoms = obj.contact_geoms if names is None else [obj.naming_prefix + n for n in names]
        return {self.sim.model.geom_name2id(g) for g in geoms}

    def _free_qpos(self, obj) -> slice:
        adr = self.sim.model.get_joint_qpos_addr(obj.joints[0])
        return slice(adr[0], adr[1])

    def _free_qvel(self, obj) -> slice:
        adr = self.sim.model.get_joint_qvel_addr(obj.joints[0])
        return slice(adr[0], adr[1])

    # -- layout -----------------------------------------------------------------------------
    def _reset_internal(self):
        super()._reset_internal()
        self.sim.forward()
        self._place(self.episode_rng)
        self.sim.forward()

    def _place(self, rng: np.random.Generator) -> None:
        """Set the episode's layout (object poses, fixed bodies) from ``rng``."""
        raise NotImplementedError

    # the object a disturbance moves (``korol.tasks.disturbance``): a fixed body or a free one
    disturbed_object = None

    def moved_xy(self) -> np.ndarray:
        """Return the (x, y) of the object a disturbance moves."""
        obj = getattr(self, self.disturbed_object)
        if obj.joints:
            return self._free_pose(obj)[0][:2]
        return self.sim.model.body_pos[self._body_id(obj)][:2].copy()

    def move_xy(self, xy) -> None:
        """Move that object to (x, y), at rest (its height and yaw kept)."""
        obj = getattr(self, self.disturbed_object)
        if obj.joints:
            start = self._free_qpos(obj).start
            self.sim.data.qpos[start:start + 2] = xy
            self.sim.data.qvel[self._free_qvel(obj)] = 0.0
        else:
            self.sim.model.body_pos[self._body_id(obj)][:2] = xy

    def _place_fixed(self, obj, xy, yaw: float, z: float = TABLE_TOP) -> None:
        bid = self._body_id(obj)
        self.sim.model.body_pos[bid] = (xy[0], xy[1], z)
        self.sim.model.body_quat[bid] = _yaw_quat_wxyz(yaw)

    def _put_in_gripper(self, obj, half_width: float, depth: float = 0.0) -> None:
        """Place a free object between the fingers at the grip site and command them closed."""
        d = self.sim.data
        site_pos = d.site_xpos[self.eef_site].copy()
        site_mat = d.site_xmat[self.eef_site].reshape(3, 3)
        # the site's z axis points down: the object centre sits `depth` above the site
        pos = site_pos - site_mat[:, 2] * depth
        yaw = np.arctan2(site_mat[1, 0], site_mat[0, 0])  # object faces parallel to the pads
        d.qpos[self._free_qpos(obj)] = np.concatenate([pos, _yaw_quat_wxyz(yaw)])
        d.qvel[self._free_qvel(obj)] = 0.0
        d.qpos[self.finger_qpos] = (half_width, -half_width)
        self.gripper.current_action = np.array([-1.0, 1.0])  # PandaGripper's fully "closed" command

    def reset(self):
        obs = super().reset()
        for _ in range(self.settle_steps):
            obs, *_ = self.step(self.hold_action())
        return obs

    # -- robot ------------------------------------------------------------------------------
    def site_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the grip site's world position (3,) and rotation matrix (3, 3)."""
        d = self.sim.data
        return d.site_xpos[self.eef_site].copy(), d.site_xmat[self.eef_site].reshape(3, 3).copy()

    def gripper_opening(self) -> float:
        """Return the finger opening in [0, 1] (1: fully open, 8 cm between the fingers)."""
        q = self.sim.data.qpos[self.finger_qpos]
        return float(np.clip((q[0] - q[1]) / (2 * FINGER_TRAVEL), 0.0, 1.0))

    def gripper_closing(self) -> bool:
        """Return whether the gripper's current command is to close."""
        return bool(np.asarray(self.gripper.current_action).ravel()[-1] > 0)

    def hold_action(self) -> np.ndarray:
        """Return the absolute OSC action that holds the current pose and gripper command."""
        pos, mat = self.site_pose()
        grip = 1.0 if self.gripper_closing() else -1.0
        return np.concatenate([pos, Rotation.from_matrix(mat).as_rotvec(), [grip]])

    def in_contact(self, geoms_a: set[int], geoms_b: set[int]) -> bool:
        """Return whether any geom of one set touches any geom of the other."""
        d = self.sim.data
        n = d.ncon
        if n == 0:
            return False
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        a, b = list(geoms_a), list(geoms_b)
        return bool(np.any((np.isin(g1, a) & np.isin(g2, b)) | (np.isin(g1, b) & np.isin(g2, a))))

    def _free_pose(self, obj) -> tuple[np.ndarray, np.ndarray]:
        q = self.sim.data.qpos[self._free_qpos(obj)]
        return q[:3].copy(), q[3:].copy()

    def _fixed_pose(self, obj) -> tuple[np.ndarray, float]:
        bid = self._body_id(obj)
        return self.sim.model.body_pos[bid].copy(), _yaw_of_quat_wxyz(self.sim.model.body_quat[bid])

    @staticmethod
    def _square_offset(point, centre, yaw: float) -> tuple[float, float]:
        """Return the point's (x, y) offset from ``centre`` in the frame rotated by ``yaw``."""
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = point[0] - centre[0], point[1] - centre[1]
        return c * dx + s * dy, -s * dx + c * dy

    def reward(self, action=None):
        return float(self._check_success())

    # -- what the adapter reads -------------------------------------------------------------
    def object_state(self) -> np.ndarray:
        raise NotImplementedError

    def measures(self) -> dict[str, float]:
        raise NotImplementedError

    def layout(self) -> dict[str, np.ndarray | float]:
        """Return the privileged poses a scripted expert plans from."""
        raise NotImplementedError


class KorolToyRelocation(KorolKinovaTask):
    """Carry the toy (held at the start) to a blue square frame on the table and release it."""

    settle_steps = 6
    target_x_range = (-0.12, 0.04)  # beyond x ~ 0.05 the shoulder nears its 32 Nm limit
    target_y_range = (-0.20, 0.20)
    target_yaw_range = (-np.pi / 4, np.pi / 4)
    disturbed_object = "target"

    def _make_objects(self):
        self.toy = O.toy()
        self.target = O.target_frame()
        return [self.toy, self.target]

    def _setup_references(self):
        super()._setup_references()
        self.toy_geoms = self._geom_ids(self.toy)

    def _place(self, rng):
        xy = (rng.uniform(*self.target_x_range), rng.uniform(*self.target_y_range))
        self._place_fixed(self.target, xy, rng.uniform(*self.target_yaw_range),
                          z=TABLE_TOP + dims.FRAME_HALF_HEIGHT)
        self._put_in_gripper(self.toy, dims.TOY_HALF[0], depth=0.004)

    def layout(self):
        pos, yaw = self._fixed_pose(self.target)
        return {"target_pos": pos, "target_yaw": yaw}

    def object_state(self):
        pos, quat = self._free_pose(self.toy)
        tpos, tyaw = self._fixed_pose(self.target)
        return np.concatenate([pos, _rotvec_of_quat_wxyz(quat), tpos, [tyaw]])

    def measures(self):
        pos, _ = self._free_pose(self.toy)
        tpos, tyaw = self._fixed_pose(self.target)
        dx, dy = self._square_offset(pos, tpos, tyaw)
        vel = self.sim.data.qvel[self._free_qvel(self.toy)]
        return {
            "toy_offset": float(max(abs(dx), abs(dy))),  # Chebyshev offset in the frame's axes
            "toy_height": float(pos[2] - TABLE_TOP),
            "toy_speed": float(np.linalg.norm(vel[:3])),
            "gripper_opening": self.gripper_opening(),
            "toy_gripper_contact": float(self.in_contact(self.toy_geoms, self.gripper_geoms)),
        }

    def _check_success(self):
        return toy_released_in_target(self.measures())


class KorolTeapotPickup(KorolKinovaTask):
    """Grasp the teapot by its handle and lift it."""

    teapot_x_range = (-0.04, 0.08)  # handle (8 cm towards the robot) at x < 0.05
    teapot_y_range = (-0.15, 0.15)
    teapot_yaw_range = (-np.pi / 4, np.pi / 4)  # 0: handle towards the robot (-x)
    settle_steps = 2
    rest_z = TABLE_TOP + dims.TEAPOT_BODY_HALF_HEIGHT
    disturbed_object = "teapot"

    def _make_objects(self):
        self.teapot = O.teapot()
        return [self.teapot]

    def _setup_references(self):
        super()._setup_references()
        self.handle_geoms = self._geom_ids(self.teapot, ["handle_bar", "handle_top", "handle_bottom"])
        self.handle_bar_geom = self.sim.model.geom_name2id(self.teapot.naming_prefix + "handle_bar")

    def _place(self, rng):
        x, y = rng.uniform(*self.teapot_x_range), rng.uniform(*self.teapot_y_range)
        yaw = rng.uniform(*self.teapot_yaw_range)
        d = self.sim.data
        d.qpos[self._free_qpos(self.teapot)] = np.concatenate(
            [[x, y, self.rest_z + 0.001], _yaw_quat_wxyz(yaw)])
        d.qvel[self._free_qvel(self.teapot)] = 0.0
        d.qpos[self.finger_qpos] = (FINGER_TRAVEL, -FINGER_TRAVEL)
        self.gripper.current_action = np.array([1.0, -1.0])  # PandaGripper's fully "open" command

    def handle_pos(self) -> np.ndarray:
        return self.sim.data.geom_xpos[self.handle_bar_geom].copy()

    def layout(self):
        _, quat = self._free_pose(self.teapot)
        return {"handle_pos": self.handle_pos(), "teapot_yaw": _yaw_of_quat_wxyz(quat)}

    def object_state(self):
        pos, quat = self._free_pose(self.teapot)
        return np.concatenate([pos, _rotvec_of_quat_wxyz(quat), self.handle_pos()])

    def measures(self):
        pos, _ = self._free_pose(self.teapot)
        return {
            "lift": float(pos[2] - self.rest_z),
            "handle_contact": float(self.in_contact(self.handle_geoms, self.gripper_geoms)),
            "gripper_opening": self.gripper_opening(),
        }

    def _check_success(self):
        m = self.measures()
        return m["lift"] >= PICKUP_LIFT and m["handle_contact"] > 0


class KorolCubeInsertion(KorolKinovaTask):
    """Carry the cube (held at the start) over the shape sorter's square hole and drop it in."""

    settle_steps = 6
    sorter_x_range = (-0.10, 0.04)
    sorter_y_range = (-0.18, 0.18)
    sorter_yaw_range = (-np.pi / 4, np.pi / 4)
    disturbed_object = "sorter"

    def _make_objects(self):
        self.cube = O.cube()
        self.sorter = O.shape_sorter()
        return [self.cube, self.sorter]

    def _setup_references(self):
        super()._setup_references()
        self.cube_geoms = self._geom_ids(self.cube)

    def _place(self, rng):
        xy = (rng.uniform(*self.sorter_x_range), rng.uniform(*self.sorter_y_range))
        self._place_fixed(self.sorter, xy, rng.uniform(*self.sorter_yaw_range))
        self._put_in_gripper(self.cube, dims.CUBE_HALF, depth=0.004)

    def layout(self):
        pos, yaw = self._fixed_pose(self.sorter)
        return {"sorter_pos": pos, "sorter_yaw": yaw, "sorter_top": TABLE_TOP + dims.SORTER_HEIGHT}

    def object_state(self):
        pos, quat = self._free_pose(self.cube)
        spos, syaw = self._fixed_pose(self.sorter)
        return np.concatenate([pos, _rotvec_of_quat_wxyz(quat), spos, [syaw]])

    def measures(self):
        pos, _ = self._free_pose(self.cube)
        spos, syaw = self._fixed_pose(self.sorter)
        dx, dy = self._square_offset(pos, spos, syaw)
        return {
            "cube_offset": float(max(abs(dx), abs(dy))),  # Chebyshev offset in the sorter's axes
            "cube_depth": float(TABLE_TOP + dims.SORTER_HEIGHT - (pos[2] + dims.CUBE_HALF)),  # >0: below top
            "gripper_opening": self.gripper_opening(),
            "cube_gripper_contact": float(self.in_contact(self.cube_geoms, self.gripper_geoms)),
        }

    def _check_success(self):
        return cube_in_sorter(self.measures())
