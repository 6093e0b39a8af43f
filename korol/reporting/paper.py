"""The paper's numbers (``paper.yaml`` beside this file): Table 1, the real-robot table and the
multi-tasking table, as the variants that run each row here name them."""

from __future__ import annotations

from pathlib import Path

import yaml

__all__ = ["PAPER_KINOVA", "PAPER_MULTI", "PAPER_TABLE_1", "paper_value"]

_DATA = yaml.safe_load((Path(__file__).with_name("paper.yaml")).read_text())


def _table_1() -> dict[str, dict[str, tuple[float, float]]]:
    rows = {v: {t: tuple(map(float, pair)) for t, pair in tasks.items()}
            for v, tasks in _DATA["table_1"]["rows"].items()}
    rows.update({v: rows[row] for v, row in _DATA["table_1"]["same_as"].items()})
    return rows


def _kinova() -> dict[str, dict[str, tuple[float, float]]]:
    kinova = _DATA["kinova"]
    percent = 100.0 / kinova["cases"]
    return {variant: {t: (percent * a, percent * b) for t, (a, b) in kinova["rows"][row].items()}
            for variant, row in kinova["variants"].items()}


# (10 demos, 200 demos) and (20 demos, 50 demos), success %
PAPER_TABLE_1: dict[str, dict[str, tuple[float, float]]] = _table_1()
PAPER_KINOVA: dict[str, dict[str, tuple[float, float]]] = _kinova()
PAPER_MULTI: dict[str, dict[str, float]] = {b: dict(v) for b, v in _DATA["multi"].items()}
# each table with the demo counts of its columns, in their order
_PAPER_COLUMNS = ((PAPER_TABLE_1, tuple(_DATA["table_1"]["demos"])), (PAPER_KINOVA, tuple(_DATA["kinova"]["demos"])))


def paper_value(variant: str, task: str, demos: int | None) -> float | None:
    """The paper's success % of ``variant`` on ``task`` at ``demos`` training demos (Table 1 at 10
    or 200, the real-robot table at 20 or 50); None where the paper has no such value."""
    for table, counts in _PAPER_COLUMNS:
        if task in table["korol"]:
            value = table.get(variant, {}).get(task)
            return value[counts.index(demos)] if value is not None and demos in counts else None
    return None
