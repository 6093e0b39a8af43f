"""Tasks: one registry for the ADROIT and Kinova suites (simulators imported lazily)."""

from korol.tasks.registry import CameraSpec, TaskSpec, get_task, list_tasks, register_task

__all__ = ["CameraSpec", "TaskSpec", "get_task", "list_tasks", "register_task"]
