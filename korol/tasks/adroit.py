"""The four ADROIT hand tasks over gymnasium-robotics 1.4.2 (appendix "Task State Space Design").

Each adapter drives the unwrapped ``AdroitHand*-v1`` env (so no time limit or checker wrappers
interfere; the horizon is the spec's) and reads states straight from ``model``/``data``:

* door: robot 28 = qpos[:28] (ARTz, ARRx, ARRy, ARRz, 24 hand joints); object 7 = handle position,
  hinge velocity, door (frame) position. Success: final hinge angle > 1.35 rad.
* tool: robot 26 = qpos[:26] (ARRx, ARRy, 24 hand joints); object 15 = hammer position, hammer Euler
  angles, hammer 6-D velocity (clipped to [-1, 1] as in the env's observation), nail position.
  Success: final nail-to-goal distance < 0.01.
* relocation: robot 30 = qpos[:30]; object 12 = ball minus target, ball rotation (its 3 hinge
  angles), ball 6-D velocity; goal 3 = target position. Success: ball within 0.1 of the target
  on more than 10 steps.
* reorientation: robot 24 = qpos[:24]; object 12 = pen position, pen direction minus goal
  direction, pen 6-D velocity; goal 3 = goal direction (unit). Success: cos(pen, goal) > 0.90 on
  more than 10 steps, the pen never dropped (centre below 0.075 m) and at rest at the end.

State save/restore does not use the env's ``set_env_state`` (broken for hammer and relocate,
gymnasium-robotics issue 165): ``get_state`` copies qpos, qvel, time and every body position,
body orientation and site position of the model (where the resets randomise door, nail board,
ball, target and goal), plus activations and the solver's warm start, and ``set_state`` writes
them back and runs ``mj_forward``, so stepping on from a restored state repeats the original.

Case distributions (``distribution``): ``env`` is gymnasium-robotics' own reset; ``paper`` redraws
what the appendix "Task State Space Design" randomises with the appendix's ranges, from a
generator seeded by the case seed (``PAPER_RANGES``):

* door: door position x U(-0.3, 0), y U(0.2, 0.35), z U(0.252, 0.402) (env: x U(-0.3, -0.2),
  y U(0.25, 0.35), z U(0.252, 0.35));
* relocation: target x, y U(-0.25, 0.25), z U(0.15, 0.35) and the ball at x = y = 0, as the
  reference fixed it (env: target x, y U(-0.2, 0.2), ball x U(-0.15, 0.15), y U(-0.15, 0.3));
* tool (nail height U(0.1, 0.25)) and reorientation (goal pitch, yaw U(-1, 1)): the paper's ranges
  are the env's, so ``paper`` is the env's draw.

``reference`` is the authors' own test cases, the ones the paper's numbers come from
(hychen-naza/KOROL ``Korol/utils/gym_env.py``: ``env.seed(ep); env.reset()`` for ep = 0..199 on
the ``*_v0`` envs it bundles, ``mj_envs/robohive/envs/hands``), reproduced value for value: gym
0.13's ``seeding.np_random(ep)`` (``reference_rng``: sha512 of the seed, into a legacy
``RandomState``), then the draws of each ``reset_model`` in their order. korol's case seed
``REFERENCE_FIRST_SEED + ep`` is the reference's case ``ep``, so evaluate's default seeds
(``evaluate.first_seed`` 100000, 200 cases) are exactly its 200 test cases:

* door: the frame at x U(-0.3, -0.2), y U(0.25, 0.35), z U(0.252, 0.35) (the env's ranges);
* tool: the nail board's height U(0.1, 0.25), x and y the model's (the env's range);
* relocation: the ball at x = y = 0 (the reference's randomisation of it is commented out), the
  target x, y U(-0.2, 0.2), z U(0.15, 0.35);
* reorientation: the goal's Euler angles (U(-1, 1), U(-1, 1), 0), its quaternion by the
  reference's ``euler2quat`` (gymnasium-robotics' is the same function).

Nothing else is drawn there: the hand starts from the model's initial pose, as in every draw here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from korol.tasks.base import Measures, TaskEnv
from korol.tasks.disturbance import DisturbanceSpec
from korol.tasks.registry import CameraSpec, TaskSpec, register_task

# The 24 hand joints in qpos order: 2 wrist, then the fingers (little finger and thumb have 5).
HAND_JOINTS = ("WRJ1", "WRJ0") + tuple(
    f"{finger}J{k}"
    for finger, joints in (("FF", 4), ("MF", 4), ("RF", 4), ("LF", 5), ("TH", 5))
    for k in reversed(range(joints))
)

# The appendix's test ranges (low, high) per axis, where they differ from the env's reset.
PAPER_RANGES = {
    "door": ((-0.3, 0.0), (0.2, 0.35), (0.252, 0.402)),  # door (frame body) position
    "relocation": ((-0.25, 0.25), (-0.25, 0.25), (0.15, 0.35)),  # target site position
}

# korol's case seed of the reference's test case 0 (see the module docstring).
REFERENCE_FIRST_SEED = 100_000


def reference_rng(seed: int) -> np.random.RandomState:
    """Return the generator the reference seeds for case ``seed - REFERENCE_FIRST_SEED``.

    gym 0.13's ``seeding.np_random(ep)``: ``create_seed`` (ep mod 2**64), ``hash_seed`` (the first
    8 bytes of sha512 of its decimal string, as little-endian 32-bit words) and
    ``RandomState().seed(words)``; ``uniform(a, b)`` on it is the reference's draw."""
    import hashlib

    ep = (int(seed) - REFERENCE_FIRST_SEED) % 2**64
    big = int.from_bytes(hashlib.sha512(str(ep).encode()).digest()[:8], "little")
    words = [0] if big == 0 else []
    while big > 0:  # gym's _int_list_from_bigint: no padding, the key's length matters
        big, word = divmod(big, 2**32)
        words.append(word)
    return np.random.RandomState(words)


# The reference's test ranges (low, high), in the order of its draws (see the module docstring).
REFERENCE_RANGES = {
    "door": ((-0.3, -0.2), (0.25, 0.35), (0.252, 0.35)),  # frame body position x, y, z
    "tool": ((0.1, 0.25),),  # nail board height
    "relocation": ((-0.2, 0.2), (-0.2, 0.2), (0.15, 0.35)),  # target site position x, y, z
    "reorientation": ((-1.0, 1.0), (-1.0, 1.0)),  # goal Euler angles x, y (z = 0)
}

# Model fields the resets randomise (copied whole: cheap, and robust to which one a task uses).
_MODEL_FIELDS = ("body_pos", "body_quat", "site_pos")


class AdroitEnv(TaskEnv):
    """Shared plumbing of the ADROIT adapters; subclasses give the states and the rule.

    An initial state in the task's own terms (``init_state``, ``reset_to``) is DAPG's
    ``init_state_dict``: ``qpos`` and ``qvel`` plus the placement the reset randomises
    (``placement``: key -> (model field, body or site name)); keys DAPG records but the reset
    does not need (``derived``) are accepted and ignored.
    """

    env_id: ClassVar[str]
    placement: ClassVar[dict[str, tuple[str, str]]]
    derived: ClassVar[dict[str, tuple[int, ...]]] = {}

    def __init__(self, spec: TaskSpec, image_size: int = 64, distribution: str = "env") -> None:
        super().__init__(spec, image_size, distribution)
        import gymnasium as gym
        import gymnasium_robotics  # noqa: F401  (registers the AdroitHand envs)

        gym.register_envs(gymnasium_robotics)
        self.env = gym.make(self.env_id).unwrapped
        self.model, self.data = self.env.model, self.env.data
        self.env.reset(seed=0)  # sets the env's own cached quantities (e.g. the pen's lengths)
        self._setup()

    def _setup(self) -> None:
        """Look up the ids a subclass reads; called once after construction."""

    def _site(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos.copy()

    def _body(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def reset(self, seed: int) -> Measures:
        self.env.reset(seed=int(seed))
        if self.distribution != "env" and self.spec.drawn(self.distribution) != "env":
            import mujoco

            if self.distribution == "reference":
                self._draw_reference_case(reference_rng(seed))
            else:
                self._draw_paper_case(np.random.default_rng(int(seed)))
            mujoco.mj_forward(self.model, self.data)
        return self.measures()

    def _placement_row(self, key: str) -> np.ndarray:
        field, name = self.placement[key]
        element = self.model.site(name) if field == "site_pos" else self.model.body(name)
        return getattr(self.model, field)[element.id]

    def init_state_layout(self) -> dict[str, tuple[int, ...]]:
        return {"qpos": (self.model.nq,), "qvel": (self.model.nv,),
                **{k: self._placement_row(k).shape for k in self.placement}}

    def init_state(self) -> dict[str, np.ndarray]:
        return {"qpos": self.data.qpos.copy(), "qvel": self.data.qvel.copy(),
                **{k: self._placement_row(k).copy() for k in self.placement}}

    def reset_to(self, state: Mapping[str, Any]) -> Measures:
        import mujoco

        state = self._check_init_state(state, self.derived)
        self.env.reset(seed=0)  # clears the simulation (mj_resetData) as a seeded reset does
        for key in self.placement:
            self._placement_row(key)[:] = state[key]
        self.data.qpos[:] = state["qpos"]
        self.data.qvel[:] = state["qvel"]
        mujoco.mj_forward(self.model, self.data)
        return self.measures()

    # the disturbed quantity (``korol.tasks.disturbance``): a placement key and the components
    # of its row that move
    disturbed: ClassVar[tuple[str, tuple[int, ...]] | None] = None

    def disturbed_value(self) -> np.ndarray:
        key, components = self.disturbed
        return self._placement_row(key)[list(components)].copy()

    def set_disturbed_value(self, value: np.ndarray) -> None:
        import mujoco

        key, components = self.disturbed
        self._placement_row(key)[list(components)] = np.asarray(value, np.float64)
        mujoco.mj_forward(self.model, self.data)

    def _draw_paper_case(self, rng: np.random.Generator) -> None:
        """Overwrite the env's draw with the paper's ranges (tasks whose spec says they differ)."""
        raise NotImplementedError(f"{self.spec.name}: paper_cases_differ without a paper draw")

    def _draw_reference_case(self, rng: np.random.RandomState) -> None:
        """Overwrite the env's draw with the reference's test case (``reference_rng``)."""
        raise NotImplementedError(f"{self.spec.name}: no reference draw")

    @staticmethod
    def _uniform(rng: np.random.Generator, ranges) -> np.ndarray:
        lows, highs = np.array(ranges, np.float64).T
        return rng.uniform(lows, highs)

    @staticmethod
    def _reference_uniform(rng: np.random.RandomState, ranges) -> np.ndarray:
        """One ``rng.uniform(low, high)`` per range, in order, as the reference calls it."""
        return np.array([rng.uniform(low, high) for low, high in ranges])

    def step(self, action: np.ndarray) -> Measures:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.spec.action_dim,):
            raise ValueError(
                f"{self.spec.name}: action must have shape ({self.spec.action_dim},), "
                f"got {action.shape}"
            )
        self.env.step(action)
        return self.measures()

    def robot_state(self) -> np.ndarray:
        return self.data.qpos[: self.spec.robot_state_dim].copy()

    def observation(self) -> np.ndarray:
        return np.asarray(self.env._get_obs(), dtype=np.float64)

    def measures(self) -> dict[str, float]:
        """Return the task measures that ``success`` reads, at the current state."""
        raise NotImplementedError

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        return self._render_mujoco(self.model, self.data)

    def segment(self) -> np.ndarray:
        return self._mujoco_renderer(self.model).segment(self.data)

    def get_state(self) -> dict[str, np.ndarray]:
        state = {
            "qpos": self.data.qpos.copy(),
            "qvel": self.data.qvel.copy(),
            "act": self.data.act.copy(),
            # the solver's warm start: without it the next step differs in the last digits
            "qacc_warmstart": self.data.qacc_warmstart.copy(),
            "time": np.array([self.data.time]),
        }
        for name in _MODEL_FIELDS:
            state[name] = getattr(self.model, name).copy()
        return state

    def set_state(self, state: Mapping[str, np.ndarray]) -> None:
        import mujoco

        missing = [k for k in ("qpos", "qvel", "act", "qacc_warmstart", "time", *_MODEL_FIELDS)
                   if k not in state]
        if missing:
            raise ValueError(f"{self.spec.name}: state lacks {', '.join(missing)}")
        for name in _MODEL_FIELDS:
            getattr(self.model, name)[:] = state[name]
        self.data.qpos[:] = state["qpos"]
        self.data.qvel[:] = state["qvel"]
        self.data.act[:] = state["act"]
        self.data.qacc_warmstart[:] = state["qacc_warmstart"]
        self.data.time = float(state["time"][0])
        mujoco.mj_forward(self.model, self.data)

    def serialize(self) -> dict[str, Any]:
        import gymnasium_robotics
        import mujoco

        return {
            "task": self.spec.name,
            "env_id": self.env_id,
            "image_size": self.image_size,
            "distribution": self.distribution,
            "versions": {
                "mujoco": mujoco.__version__,
                "gymnasium_robotics": gymnasium_robotics.__version__,
            },
        }

    def close(self) -> None:
        self._close_renderer()
        self.env.close()


class DoorEnv(AdroitEnv):
    env_id = "AdroitHandDoor-v1"
    placement = {"door_body_pos": ("body_pos", "frame")}
    # sideways and up or down, before the hand reaches the handle (moving it towards the hand
    # could push the door through the fingers)
    disturbed = ("door_body_pos", (0, 2))
    disturbance = DisturbanceSpec("door frame position (x, z)", window=(5, 15),
                                  magnitude=((0.05, 0.1), (0.04, 0.08)),
                                  bounds=(PAPER_RANGES["door"][0], PAPER_RANGES["door"][2]))

    def _setup(self) -> None:
        hinge = self.model.joint("door_hinge")
        self._hinge_qpos = int(hinge.qposadr[0])
        self._hinge_dof = int(hinge.dofadr[0])

    def object_state(self) -> np.ndarray:
        return np.concatenate([
            self._site("S_handle"),
            [self.data.qvel[self._hinge_dof]],
            self.model.body("frame").pos.copy(),
        ])

    def _draw_paper_case(self, rng: np.random.Generator) -> None:
        self.model.body("frame").pos[:] = self._uniform(rng, PAPER_RANGES["door"])

    def _draw_reference_case(self, rng: np.random.RandomState) -> None:
        self.model.body("frame").pos[:] = self._reference_uniform(rng, REFERENCE_RANGES["door"])

    def measures(self) -> dict[str, float]:
        return {"hinge": float(self.data.qpos[self._hinge_qpos])}

    def success(self, history: Sequence[Measures]) -> bool:
        return bool(history) and history[-1]["hinge"] > 1.35

    def margin(self, history: Sequence[Measures]) -> float:
        return float(history[-1]["hinge"])


class ToolEnv(AdroitEnv):
    env_id = "AdroitHandHammer-v1"
    placement = {"board_pos": ("body_pos", "nail_board")}
    derived = {"target_pos": (3,)}  # the nail's world position, which follows from the board's
    disturbed = ("board_pos", (2,))
    disturbance = DisturbanceSpec("nail board height", window=(5, 15), magnitude=((0.04, 0.08),),
                                  bounds=REFERENCE_RANGES["tool"])

    def object_state(self) -> np.ndarray:
        from gymnasium_robotics.utils.rotations import quat2euler

        return np.concatenate([
            self._body("Object"),
            quat2euler(self.data.body("Object").xquat.copy()),
            np.clip(self.data.qvel[-6:], -1.0, 1.0),
            self._site("S_target"),
        ])

    def _draw_reference_case(self, rng: np.random.RandomState) -> None:
        self.model.body("nail_board").pos[2] = self._reference_uniform(rng, REFERENCE_RANGES["tool"])[0]

    def measures(self) -> dict[str, float]:
        return {"nail_dist": float(np.linalg.norm(self._site("S_target") - self._site("nail_goal")))}

    def success(self, history: Sequence[Measures]) -> bool:
        return bool(history) and history[-1]["nail_dist"] < 0.01

    def margin(self, history: Sequence[Measures]) -> float:
        return float(history[-1]["nail_dist"])


class RelocationEnv(AdroitEnv):
    """The ``paper`` distribution puts the ball at x = y = 0, as the reference does, and draws
    the target from the appendix's range; ``env`` keeps the env's draw of both. The object state
    holds only ball *minus target*, so with the env's drawn ball start no method can see where the
    ball is (KODex: 7% success on 100 cases with 50 demos, against 100% with the ball fixed)."""

    env_id = "AdroitHandRelocate-v1"
    placement = {"obj_pos": ("body_pos", "Object"), "target_pos": ("site_pos", "target")}
    derived = {"hand_qpos": (30,), "palm_pos": (3,)}  # qpos[:30] and the palm site's position
    disturbed = ("target_pos", (0, 1, 2))
    disturbance = DisturbanceSpec("relocation target position", window=(10, 30),
                                  magnitude=((0.1, 0.15), (0.1, 0.15), (0.0, 0.05)),
                                  bounds=PAPER_RANGES["relocation"])

    def _draw_paper_case(self, rng: np.random.Generator) -> None:
        self.model.body("Object").pos[:2] = 0.0
        self.model.site("target").pos[:] = self._uniform(rng, PAPER_RANGES["relocation"])

    def _draw_reference_case(self, rng: np.random.RandomState) -> None:
        self.model.body("Object").pos[:2] = 0.0
        self.model.site("target").pos[:] = self._reference_uniform(rng, REFERENCE_RANGES["relocation"])

    def object_state(self) -> np.ndarray:
        return np.concatenate([
            self._body("Object") - self._site("target"),
            self.data.qpos[33:36],
            self.data.qvel[30:36],
        ])

    def goal(self) -> np.ndarray:
        return self._site("target")

    def measures(self) -> dict[str, float]:
        return {"ball_dist": float(np.linalg.norm(self._body("Object") - self._site("target")))}

    def success(self, history: Sequence[Measures]) -> bool:
        return sum(m["ball_dist"] < 0.1 for m in history) > 10

    def margin(self, history: Sequence[Measures]) -> float:
        return float(min(m["ball_dist"] for m in history))


PEN_DROP_HEIGHT = 0.075  # m; the env's own "dropped" threshold (reward penalty)
PEN_REST_LIN_SPEED = 0.1  # m/s: "at rest" at the final step (pen centre)
PEN_REST_ANG_SPEED = 1.0  # rad/s: a pen held still in the fingers still turns a little


class ReorientationEnv(AdroitEnv):
    env_id = "AdroitHandPen-v1"
    placement = {"desired_orien": ("body_quat", "target")}  # the goal's quaternion (w, x, y, z)
    disturbance = DisturbanceSpec("pen goal orientation (Euler x, y)", window=(10, 30),
                                  magnitude=((0.4, 0.8), (0.4, 0.8)), bounds=REFERENCE_RANGES["reorientation"])

    def disturbed_value(self) -> np.ndarray:
        from gymnasium_robotics.utils.rotations import quat2euler

        return quat2euler(self.model.body("target").quat.copy())[:2]

    def set_disturbed_value(self, value: np.ndarray) -> None:
        import mujoco
        from gymnasium_robotics.utils.rotations import euler2quat

        self.model.body("target").quat[:] = euler2quat(np.array([*np.asarray(value, np.float64), 0.0]))
        mujoco.mj_forward(self.model, self.data)

    def _direction(self, top: str, bottom: str) -> np.ndarray:
        d = self._site(top) - self._site(bottom)
        return d / np.linalg.norm(d)

    def object_state(self) -> np.ndarray:
        return np.concatenate([
            self._body("Object"),
            self._direction("object_top", "object_bottom") - self.goal(),
            self.data.qvel[-6:],
        ])

    def goal(self) -> np.ndarray:
        return self._direction("target_top", "target_bottom")

    def _draw_reference_case(self, rng: np.random.RandomState) -> None:
        from gymnasium_robotics.utils.rotations import euler2quat

        pitch, yaw = self._reference_uniform(rng, REFERENCE_RANGES["reorientation"])
        self.model.body("target").quat[:] = euler2quat(np.array([pitch, yaw, 0.0]))

    def measures(self) -> dict[str, float]:
        vel = self.data.qvel[-6:]
        return {
            "cos": float(self._direction("object_top", "object_bottom") @ self.goal()),
            "pen_z": float(self._body("Object")[2]),
            "lin_speed": float(np.linalg.norm(vel[:3])),
            "ang_speed": float(np.linalg.norm(vel[3:])),
        }

    def success(self, history: Sequence[Measures]) -> bool:
        if not history:
            return False
        aligned = sum(m["cos"] > 0.90 for m in history) > 10
        dropped = min(m["pen_z"] for m in history) < PEN_DROP_HEIGHT
        last = history[-1]
        at_rest = last["lin_speed"] < PEN_REST_LIN_SPEED and last["ang_speed"] < PEN_REST_ANG_SPEED
        return aligned and not dropped and at_rest

    def margin(self, history: Sequence[Measures]) -> float:
        return float(max(m["cos"] for m in history))


def _register() -> None:
    common = dict(suite="adroit", actuation="inverse_dynamics", expert="dapg")
    register_task(TaskSpec(
        name="door", robot_state_dim=28, object_state_dim=7, goal_dim=0, action_dim=28,
        horizon=70,
        camera=CameraSpec(lookat=(-0.15, -0.05, 0.2), distance=1.2, azimuth=70.0, elevation=-30.0),
        success_rule="final door hinge angle > 1.35 rad",
        margin_rule="final door hinge angle (rad; higher is better)",
        paper_cases_differ="door" in PAPER_RANGES,
        adapter="korol.tasks.adroit:DoorEnv",
        robot_state_names=("ARTz", "ARRx", "ARRy", "ARRz", *HAND_JOINTS),
        object_state_names=("handle_x", "handle_y", "handle_z", "hinge_vel",
                            "door_x", "door_y", "door_z"),
        **common,
    ))
    register_task(TaskSpec(
        name="tool", robot_state_dim=26, object_state_dim=15, goal_dim=0, action_dim=26,
        horizon=50,
        camera=CameraSpec(lookat=(0.0, -0.1, 0.12), distance=0.75, azimuth=20.0, elevation=-30.0),
        success_rule="final nail-to-goal distance < 0.01",
        margin_rule="final nail-to-goal distance (m; lower is better)",
        adapter="korol.tasks.adroit:ToolEnv",
        robot_state_names=("ARRx", "ARRy", *HAND_JOINTS),
        object_state_names=("hammer_x", "hammer_y", "hammer_z", "hammer_rx", "hammer_ry",
                            "hammer_rz", "hammer_vx", "hammer_vy", "hammer_vz", "hammer_wx",
                            "hammer_wy", "hammer_wz", "nail_x", "nail_y", "nail_z"),
        **common,
    ))
    register_task(TaskSpec(
        name="relocation", robot_state_dim=30, object_state_dim=12, goal_dim=3, action_dim=30,
        horizon=100,
        camera=CameraSpec(lookat=(0.0, 0.0, 0.15), distance=1.1, azimuth=90.0, elevation=-40.0),
        success_rule="ball within 0.1 of the target on more than 10 steps",
        margin_rule="minimum ball-to-target distance (m; lower is better)",
        paper_cases_differ="relocation" in PAPER_RANGES,
        adapter="korol.tasks.adroit:RelocationEnv",
        robot_state_names=("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz", *HAND_JOINTS),
        object_state_names=("ball_minus_target_x", "ball_minus_target_y", "ball_minus_target_z",
                            "ball_rx", "ball_ry", "ball_rz", "ball_vx", "ball_vy", "ball_vz",
                            "ball_wx", "ball_wy", "ball_wz"),
        **common,
    ))
    register_task(TaskSpec(
        name="reorientation", robot_state_dim=24, object_state_dim=12, goal_dim=3, action_dim=24,
        horizon=100,
        camera=CameraSpec(lookat=(0.0, -0.2, 0.25), distance=0.5, azimuth=-45.0, elevation=-30.0),
        success_rule=("cos(pen, goal) > 0.90 on more than 10 steps, pen not dropped, "
                      "pen at rest at the end"),
        margin_rule="best cosine between the pen's and the goal's direction (higher is better)",
        adapter="korol.tasks.adroit:ReorientationEnv",
        robot_state_names=HAND_JOINTS,
        object_state_names=("pen_x", "pen_y", "pen_z", "dir_minus_goal_x", "dir_minus_goal_y",
                            "dir_minus_goal_z", "pen_vx", "pen_vy", "pen_vz", "pen_wx",
                            "pen_wy", "pen_wz"),
        **common,
    ))


_register()
