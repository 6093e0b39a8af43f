"""Where and when a result was made, as the metrics files record it and the report's CSV carries
it: the commit, the CPU model, its cores and the torch threads, the date and the stage's wall
time. Written by the code, so no document has to say which machine ran what."""

from __future__ import annotations

import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

__all__ = ["cpu_model", "stamp"]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what the platform says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def stamp(started: float, root: str | Path = ".") -> dict[str, Any]:
    """The provenance of a stage that began at ``time.perf_counter()`` value ``started``."""
    from korol.tracking import git_commit

    torch = sys.modules.get("torch")  # the threads of a stage that uses torch; else OpenMP's setting
    threads = torch.get_num_threads() if torch is not None else int(os.environ.get("OMP_NUM_THREADS", 0)) or None
    return {"commit": git_commit(root), "cpu": cpu_model(), "cores": os.cpu_count(), "threads": threads,
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "wall_s": round(time.perf_counter() - started, 1)}
