"""``TaskEnv`` adapters over the robosuite Kinova tasks of ``korol.tasks.kinova.envs``.

Robot state (n = 7): grip-site position (3, world metres); orientation (3) as the rotation vector
of ``R_site @ R_REF.T``, the world-frame rotation from the home orientation ``R_REF`` (gripper
pointing straight down, fingers closing along world y) to the current one, so a pure turn of
``yaw`` about the vertical reads ``(0, 0, yaw)``; it is continuous while the gripper stays within
180 degrees of pointing down, which is the whole workspace here. Gripper opening (1) in [0, 1]
(finger gap / 8 cm).

Action (7) = the robot state to track next: ``step(a)`` sends robosuite's absolute OSC the target
position ``a[:3]`` (clipped to ``WORKSPACE``), orientation ``Rotation.from_rotvec(a[3:6]) * R_REF``,
and a gripper command *close* when ``a[6] < GRIPPER_CLOSE_BELOW`` (else open). The Panda gripper
only sees the sign of its command, and holding a 4 cm object reads an opening of ~0.5, so a
replayed opening closes below 0.9 of fully open and opens above it. Experts and ``execute_plan``
therefore speak the same language: a planned robot state is an action.

State save/restore copies MuJoCo's full integration state (``mj_getState``), the model's body
poses (the fixed target frame / sorter are placed there) and the gripper's command, so a restored
env steps exactly as the saved one.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from korol.errors import KorolError
from korol.tasks.base import Measures, TaskEnv
from korol.tasks.disturbance import DisturbanceSpec
from korol.tasks.kinova import rules
from korol.tasks.registry import TaskSpec

__all__ = ["CubeInsertionEnv", "GRIPPER_CLOSE_BELOW", "KinovaEnv", "R_REF", "TeapotPickupEnv",
           "ToyRelocationEnv", "WORKSPACE"]

# Home grip-site orientation (columns: site x, y, z axes in world): site z points down.
R_REF = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
GRIPPER_CLOSE_BELOW = 0.9
# Position targets are clipped to this box (m, world): a wild plan cannot throw the arm around.
WORKSPACE = np.array([[-0.40, -0.40, 0.80], [0.35, 0.40, 1.30]])
_MODEL_FIELDS = ("body_pos", "body_quat")


class KinovaEnv(TaskEnv):
    """Shared adapter; a subclass names its robosuite env and applies its success rule."""

    env_name: ClassVar[str]

    def __init__(self, spec: TaskSpec, image_size: int = 64, distribution: str = "env",
                 osc_kp: float = 300.0, control_freq: float = 20.0) -> None:
        # The paper's Kinova tasks ran on a real robot and give no ranges: ``paper`` is our draw.
        super().__init__(spec, image_size, distribution)
        os.environ.setdefault("MUJOCO_GL", "egl")
        import robosuite

        from korol.tasks.kinova import envs  # noqa: F401  (registers the env classes)

        self.osc_kp, self.control_freq = float(osc_kp), float(control_freq)
        self.env = robosuite.make(self.env_name, robots="Kinova3", osc_kp=self.osc_kp,
                                  control_freq=self.control_freq)
        self._model, self._data = self.env.sim.model._model, self.env.sim.data._data
        import mujoco
        from scipy.spatial.transform import Rotation

        self._mujoco, self._rotation = mujoco, Rotation

    def _refresh(self) -> None:
        # robosuite's lite physics ends a step after integration, with positions, contacts and
        # sites still those of the last substep's start; recompute them so that states, measures
        # and frames belong to the current qpos (and equal those after ``set_state``).
        self._mujoco.mj_forward(self._model, self._data)

    # -- episode ----------------------------------------------------------------------------
    def reset(self, seed: int) -> Measures:
        self.env.episode_rng = np.random.default_rng(int(seed))
        self.env.reset()
        self._refresh()
        return self.env.measures()

    def osc_action(self, target: np.ndarray) -> np.ndarray:
        """Return robosuite's absolute OSC action (7,) for a 7-D robot-state target."""
        target = np.asarray(target, dtype=np.float64)
        pos = np.clip(target[:3], WORKSPACE[0], WORKSPACE[1])
        ori = (self._rotation.from_rotvec(target[3:6]) * self._rotation.from_matrix(R_REF))
        grip = 1.0 if target[6] < GRIPPER_CLOSE_BELOW else -1.0
        return np.concatenate([pos, ori.as_rotvec(), [grip]])

    def step(self, action: np.ndarray) -> Measures:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.spec.action_dim,):
            raise KorolError(f"{self.spec.name}: action must have shape ({self.spec.action_dim},) "
                             f"(a robot-state target), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise KorolError(f"{self.spec.name}: action has non-finite values: {action}")
        self.env.step(self.osc_action(action))
        self._refresh()
        return self.env.measures()

    # -- states -----------------------------------------------------------------------------
    def robot_state(self) -> np.ndarray:
        pos, mat = self.env.site_pose()
        rotvec = self._rotation.from_matrix(mat @ R_REF.T).as_rotvec()
        return np.concatenate([pos, rotvec, [self.env.gripper_opening()]])

    def object_state(self) -> np.ndarray:
        return self.env.object_state()

    def disturbed_value(self) -> np.ndarray:
        return self.env.moved_xy()

    def set_disturbed_value(self, value: np.ndarray) -> None:
        self.env.move_xy(np.asarray(value, np.float64))
        self._refresh()

    def layout(self) -> dict[str, Any]:
        """Return the privileged poses of this episode (for scripted experts)."""
        return self.env.layout()

    def observation(self) -> np.ndarray:
        """Return robot state and ground-truth object state, concatenated (n + m,)."""
        return np.concatenate([self.robot_state(), self.object_state()])

    def _prepare_render(self, model) -> None:
        # robosuite models draw every collision geom (group 0) over its visual twin: move them to
        # a hidden group (drawing only; contacts use contype/conaffinity). The frames then show
        # the real colours and render ~1.7x faster.
        model.geom_group[model.geom_group == 0] = 3

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        return self._render_mujoco(self._model, self._data)

    def get_state(self) -> dict[str, np.ndarray]:
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(self._model, spec))
        mujoco.mj_getState(self._model, self._data, physics, spec)
        state = {"physics": physics,
                 "gripper_action": np.asarray(self.env.gripper.current_action, float).copy()}
        for name in _MODEL_FIELDS:
            state[name] = getattr(self._model, name).copy()
        return state

    def set_state(self, state: Mapping[str, np.ndarray]) -> None:
        import mujoco

        missing = [k for k in ("physics", "gripper_action", *_MODEL_FIELDS) if k not in state]
        if missing:
            raise KorolError(f"{self.spec.name}: state lacks {', '.join(missing)}")
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.asarray(state["physics"], dtype=np.float64)
        if physics.shape != (mujoco.mj_stateSize(self._model, spec),):
            raise KorolError(f"{self.spec.name}: state 'physics' has shape {physics.shape}, "
                             "not this model's")
        for name in _MODEL_FIELDS:
            getattr(self._model, name)[:] = state[name]
        mujoco.mj_setState(self._model, self._data, physics, spec)
        self._refresh()
        self.env.gripper.current_action = np.array(state["gripper_action"], dtype=float)

    def init_state_layout(self) -> dict[str, tuple[int, ...]]:
        """qpos and qvel of the whole scene (arm, gripper, free objects), the bodies' placement
        (``body_pos``, ``body_quat``: where the layout puts the fixed bodies), the gripper's
        current command (2) and the solver's warm start (optional: zeros when absent)."""
        m = self._model
        return {"qpos": (m.nq,), "qvel": (m.nv,), "body_pos": (m.nbody, 3),
                "body_quat": (m.nbody, 4), "gripper_action": (2,)}

    def init_state(self) -> dict[str, np.ndarray]:
        return {"qpos": self._data.qpos.copy(), "qvel": self._data.qvel.copy(),
                **{name: getattr(self._model, name).copy() for name in _MODEL_FIELDS},
                "gripper_action": np.asarray(self.env.gripper.current_action, float).copy(),
                "qacc_warmstart": self._data.qacc_warmstart.copy()}

    def reset_to(self, state: Mapping[str, Any]) -> Measures:
        state = self._check_init_state(state, {"qacc_warmstart": (self._model.nv,)})
        self.reset(0)  # robosuite's own episode state (controller, gripper, step counter)
        for name in _MODEL_FIELDS:
            getattr(self._model, name)[:] = state[name]
        self._data.qpos[:] = state["qpos"]
        self._data.qvel[:] = state["qvel"]
        self._data.qacc_warmstart[:] = state.get("qacc_warmstart", 0.0)
        self._refresh()
        self.env.gripper.current_action = state["gripper_action"].copy()
        return self.env.measures()

    def serialize(self) -> dict[str, Any]:
        import mujoco
        import robosuite

        return {
            "task": self.spec.name,
            "env_name": self.env_name,
            "image_size": self.image_size,
            "distribution": self.distribution,
            "kwargs": {"osc_kp": self.osc_kp, "control_freq": self.control_freq},
            "robot": "Kinova3",
            "gripper": "PandaGripper",
            "versions": {"robosuite": robosuite.__version__, "mujoco": mujoco.__version__},
        }

    def close(self) -> None:
        self._close_renderer()
        self.env.close()


class ToyRelocationEnv(KinovaEnv):
    env_name = "KorolToyRelocation"
    disturbance = DisturbanceSpec("target frame position (x, y)", window=(5, 20),
                                  magnitude=((0.04, 0.08), (0.04, 0.08)),
                                  bounds=((-0.12, 0.04), (-0.20, 0.20)))  # envs.KorolToyRelocation's ranges

    def success(self, history: Sequence[Measures]) -> bool:
        return bool(history) and rules.toy_released_in_target(history[-1])

    def margin(self, history: Sequence[Measures]) -> float:
        return float(history[-1]["toy_offset"])


class TeapotPickupEnv(KinovaEnv):
    env_name = "KorolTeapotPickup"
    disturbance = DisturbanceSpec("teapot position (x, y)", window=(5, 15),
                                  magnitude=((0.03, 0.06), (0.03, 0.06)),
                                  bounds=((-0.04, 0.08), (-0.15, 0.15)))  # envs.KorolTeapotPickup's ranges

    def success(self, history: Sequence[Measures]) -> bool:
        return rules.pickup_success(history)

    def margin(self, history: Sequence[Measures]) -> float:
        return float(history[-1]["lift"])


class CubeInsertionEnv(KinovaEnv):
    env_name = "KorolCubeInsertion"
    disturbance = DisturbanceSpec("shape sorter position (x, y)", window=(5, 20),
                                  magnitude=((0.03, 0.06), (0.03, 0.06)),
                                  bounds=((-0.10, 0.04), (-0.18, 0.18)))  # envs.KorolCubeInsertion's ranges

    def success(self, history: Sequence[Measures]) -> bool:
        return bool(history) and rules.cube_in_sorter(history[-1])

    def margin(self, history: Sequence[Measures]) -> float:
        return float(history[-1]["cube_offset"])
