"""The DAPG expert as an ``Expert``: the deterministic policy on the env's own observation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from korol.experts.dapg import DapgPolicy, load_policy, resolve_policy_path
from korol.tasks.base import TaskEnv
from korol.tasks.registry import TaskSpec


class DapgExpert:
    """Acts with a DAPG policy; deterministic, so ``reset`` has nothing to do."""

    def __init__(self, policy: DapgPolicy) -> None:
        self.policy = policy

    def reset(self, env: TaskEnv, seed: int) -> None:
        return None

    def act(self, env: TaskEnv) -> np.ndarray:
        return self.policy(env.observation())


def make_dapg_expert(spec: TaskSpec, expert_dir: str | Path | None = None, **_: Any) -> DapgExpert:
    """Return the DAPG expert of an ADROIT task (files: ``expert_dir``, $KOROL_DAPG_DIR, or fetch)."""
    return DapgExpert(load_policy(resolve_policy_path(spec.name, expert_dir)))
