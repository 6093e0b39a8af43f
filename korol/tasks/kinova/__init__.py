"""The three Kinova arm tasks (paper section "Real World Experiment"), simulated in robosuite 1.5.

Registering them imports nothing of robosuite: the adapters (``korol.tasks.kinova.adapter``)
import it when an env is made. Layout per task:

* ``envs.py``: the robosuite ``ManipulationEnv`` subclasses (objects, seeded layout, measures);
* ``objects.py``: the objects built from primitives; ``dims.py``: their sizes;
* ``adapter.py``: the ``TaskEnv`` adapters (robot state, action = robot-state target, RGB-D,
  exact state save/restore); ``rules.py``: the success rules on the measures.

Robot state (7): grip-site position (3), orientation as a rotation vector relative to the
gripper-down home orientation (3), gripper opening in [0, 1] (1). Actions are robot-state
targets of the same 7 numbers, tracked by an absolute OSC (see ``adapter.py``).
"""

from korol.tasks.registry import CameraSpec, TaskSpec, register_task

ROBOT_STATE_NAMES = ("eef_x", "eef_y", "eef_z", "eef_rx", "eef_ry", "eef_rz", "gripper_opening")

# Seen from the table's far side (+x), looking back at the arm: the whole table, the start pose of
# the gripper (20 cm above the table) and every randomised layout are in view.
CAMERA = CameraSpec(lookat=(-0.08, 0.0, 0.88), distance=1.0, azimuth=180.0, elevation=-45.0)


def _pose_names(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{k}" for k in ("x", "y", "z", "rx", "ry", "rz"))


def _register() -> None:
    common = dict(
        suite="kinova", robot_state_dim=7, goal_dim=0, action_dim=7, camera=CAMERA,
        actuation="pose_tracking", expert="scripted", robot_state_names=ROBOT_STATE_NAMES,
        commanded_dims=(6,),  # the gripper: open/close is commanded; a held object stops its opening
    )
    register_task(TaskSpec(
        name="toy-relocation", object_state_dim=10, horizon=80,
        success_rule=("at the last step the toy's centre is inside the target frame, the toy rests "
                      "on the table, the gripper is open and does not touch it"),
        margin_rule="final offset of the toy from the target frame's centre (m; lower is better)",
        adapter="korol.tasks.kinova.adapter:ToyRelocationEnv",
        object_state_names=(*_pose_names("toy"), "target_x", "target_y", "target_z",
                            "target_yaw"),
        **common,
    ))
    register_task(TaskSpec(
        name="pickup", object_state_dim=9, horizon=90,
        success_rule=("the teapot is at least 10 cm above its resting height on each of the last "
                      "5 steps and the gripper touches its handle at the last step"),
        margin_rule="final lift of the teapot above its resting height (m; higher is better)",
        adapter="korol.tasks.kinova.adapter:TeapotPickupEnv",
        object_state_names=(*_pose_names("teapot"), "handle_x", "handle_y", "handle_z"),
        **common,
    ))
    register_task(TaskSpec(
        name="insertion", object_state_dim=10, horizon=80,
        success_rule=("at the last step the cube is inside the shape sorter wholly below its top "
                      "and the gripper does not touch it"),
        margin_rule="final offset of the cube from the sorter hole's centre (m; lower is better)",
        adapter="korol.tasks.kinova.adapter:CubeInsertionEnv",
        object_state_names=(*_pose_names("cube"), "sorter_x", "sorter_y", "sorter_z",
                            "sorter_yaw"),
        **common,
    ))


_register()
