"""Profiles: a named set of params overrides and the training seeds it runs, kept as a file in
``profiles/`` (``paper.yaml``: the paper's scale on a GPU machine; ``paper-10.yaml``: Table 1's
10-demo column on a CPU). A profile file has three keys::

    description: one line
    seeds: [0, 1, 2, 3, 4]
    params:            # a partial params.yaml tree, merged over params.yaml
      base: {tasks: [door, tool]}
      methods: {korol-reference: {epochs: 201}}

and optionally ``sweep``, one params key and the values it takes (``sweep:
{methods.korol-reference.refit_every: [1, 10, 0]}``: the M ablation), and ``paper``, the paper's
success (%) at each swept value on the profile's first task (``paper: {1: 80.4, 0: 0}``), which
the report writes beside the measured rows. It runs as one DVC
experiment per seed and swept value (``dvc exp run -n <profile>[-<key><value>]-seed<k> -S
key=value ...``, queued or in the workspace); ``korol-stage profile`` prints or runs those
commands. Every
override is checked against params.yaml's schema, and every variant in ``base.methods`` or named
by an override against its method's settings on every task, before anything runs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import yaml

from korol.config import ConfigError, apply_overrides, find_dotted, load_params, parse_params

__all__ = ["Profile", "flatten", "load_profile"]


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    seeds: tuple[int, ...]
    overrides: tuple[str, ...]  # section.key=value, as --set and dvc exp run -S take them
    sweep_key: str | None = None
    sweep_values: tuple[Any, ...] = ()
    paper: tuple[tuple[str, float], ...] = ()  # (point label, the paper's success %) of swept values
    # the dotted keys params.yaml does not hold (a variant leaves them at its method's default):
    # DVC's -S adds such a key only as +key=value
    absent: frozenset[str] = frozenset()

    def paper_rows(self, variant: str, task: str) -> dict[str, dict[str, float]]:
        """``{"<variant> (<point>)": {task: the paper's %}}``, as the report labels swept rows."""
        return {f"{variant} ({point})": {task: value} for point, value in self.paper}

    def points(self) -> list[tuple[str, tuple[str, ...]]]:
        """Each swept value's label (``refit_every=50``; ``""`` without a sweep) and overrides."""
        if self.sweep_key is None:
            return [("", ())]
        leaf = self.sweep_key.rsplit(".", 1)[-1]
        return [(f"{leaf}={_value(v)}", (f"{self.sweep_key}={_value(v)}",)) for v in self.sweep_values]

    def experiment_name(self, seed: int, point: str = "") -> str:
        return f"{self.name}-{point.replace('=', '')}-seed{seed}" if point else f"{self.name}-seed{seed}"

    def runs(self) -> list[tuple[str, int, str, tuple[str, ...]]]:
        """Each experiment, swept value by swept value: (point label, seed, name, overrides)."""
        return [(point, seed, self.experiment_name(seed, point), self.overrides + swept)
                for point, swept in self.points() for seed in self.seeds]

    def commands(self, queue: bool) -> list[list[str]]:
        """The ``dvc exp run`` command line of each experiment of ``runs``."""
        def dvc(override: str) -> str:
            return ("+" if override.partition("=")[0] in self.absent else "") + override

        return [["dvc", "exp", "run", *(["--queue"] if queue else []), "-n", name,
                 *(arg for o in overrides for arg in ("-S", dvc(o))), "-S", f"base.seed={seed}"]
                for _, seed, name, overrides in self.runs()]


def _value(value: Any) -> str:
    """A YAML flow scalar or list (no spaces) that korol's ``--set`` and DVC's ``-S`` read back as is."""
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_value(v) for v in value) + "]"
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).removesuffix("...\n").strip()


def flatten(tree: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Return the ``dotted.key=value`` overrides of a nested mapping, one per leaf (a list is a leaf)."""
    out = []
    for key, value in tree.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out += flatten(value, dotted + ".")
        else:
            out.append(f"{dotted}={_value(value)}")
    return out


def load_profile(path: str | Path, params_path: str | Path = "params.yaml", extra: Sequence[str] = (),
                 seeds: Sequence[int] | None = None) -> Profile:
    """Return the profile of a file, checked against ``params_path``; errors are one line.
    ``extra`` overrides go after the file's (a smaller try: ``base.tasks=[door]``), and ``seeds``
    keeps only those of the file's seeds."""
    from korol.methods import resolve_variant
    from korol.tasks import list_tasks

    path = Path(path)
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml"))) or "none"
        raise ConfigError(f"{path}: no such profile (profiles there: {known})")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError:
        raise ConfigError(f"{path}: not valid YAML") from None
    if not isinstance(raw, dict) or set(raw) - {"description", "seeds", "params", "sweep", "paper"} or "params" not in raw:
        raise ConfigError(f"{path}: a profile has the keys description, seeds, params, sweep and paper")
    sweep = raw.get("sweep") or {}
    if not isinstance(sweep, dict) or len(sweep) > 1 or not all(isinstance(v, list) and v for v in sweep.values()):
        raise ConfigError(f"{path}: sweep: expected one params key and a list of its values")
    listed = raw.setdefault("seeds", [0])
    if not isinstance(listed, list) or not listed or not all(isinstance(s, int) and not isinstance(s, bool)
                                                            and s >= 0 for s in listed):
        raise ConfigError(f"{path}: seeds: expected a list of integers >= 0, got {listed!r}")
    if not isinstance(raw["params"], dict):
        raise ConfigError(f"{path}: params: expected a mapping of params.yaml sections")
    if seeds is not None:
        unknown = [s for s in seeds if s not in raw["seeds"]]
        if unknown:
            raise ConfigError(f"{path}: seed {unknown[0]} is not one of the profile's seeds {raw['seeds']}")
        seeds = [s for s in raw["seeds"] if s in seeds]
    else:
        seeds = raw["seeds"]
    overrides = tuple(flatten(raw["params"])) + tuple(extra)
    load_params(params_path)  # params.yaml's own errors name it alone
    key, values = next(iter(sweep.items())) if sweep else (None, ())
    paper = raw.get("paper") or {}
    if paper and (not sweep or not isinstance(paper, dict) or set(paper) - set(values)
                  or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in paper.values())):
        raise ConfigError(f"{path}: paper: expected the paper's success % of swept values of {key or 'a sweep'} "
                          f"({', '.join(map(str, values))}), got {paper!r}")
    profile = Profile(path.stem, str(raw.get("description", "")), tuple(seeds), overrides, key, tuple(values))
    labels = dict(zip(values, (point for point, _ in profile.points())))
    profile = replace(profile, paper=tuple((labels[v], float(x)) for v, x in paper.items()))
    text = yaml.safe_load(Path(params_path).read_text())
    keys = {o.partition("=")[0] for _, swept in profile.points() for o in overrides + swept}
    profile = replace(profile, absent=frozenset(k for k in keys if find_dotted(text, k)[1]))
    source = f"{params_path} with profile {path}" + (" and --set" if extra else "")
    for _, swept in profile.points():
        params = parse_params(apply_overrides(text, overrides + swept), source=source)
        touched = {o.split(".")[1].split("=")[0] for o in overrides + swept if o.startswith("methods.")}
        for variant in sorted(set(params.base.methods) | touched):
            for task in params.base.tasks:
                resolve_variant(params, variant, task, known_tasks=list_tasks())
    # a key params.yaml does not hold (a variant at its method's default) is set by DVC's -S only as
    # +key=value (``commands``); the schema's own checks above refuse a typo ("unknown key")
    return profile
