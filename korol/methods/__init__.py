"""One contract for every method, planners and policies alike, and the registry they join.

A **method** (``Method``) turns a task's store into a checkpoint (``fit``) and a checkpoint into
an **agent** (``load``). A **variant** is a named entry of params.yaml's ``methods:`` map: the
method it runs and that method's typed settings (``Method.Settings``), so ``korol`` and
``korol-no-refit`` are two entries of one method, and ``bc-gt`` and ``bc-image`` two of another.

An agent declares what it observes (``Agent.needs``, a subset of ``OBSERVATIONS``; an image is
rendered only when ``rgbd`` is in it, at ``Agent.image``'s size) and how many past observations
it wants (``Agent.history``). The runner (``korol.rollout.execute.run_episode``) builds exactly
those from the env and hands the agent nothing else: an image method never sees the ground-truth
object state. At each call ``act`` returns robot states ``(k + 1, n)``: row 0 the state the chunk
starts from (as the agent sees it), rows 1..k its next targets.

* A **planner** returns the whole rest of the horizon (``k = steps_left``) from the first
  observation; the runner executes it open loop, or re-plans every ``replan_every`` steps.
* A **policy** returns a short chunk (``k = 1`` for a one-step policy, 8 of 16 for Diffusion
  Policy) from the current observations; the runner executes it and asks again.

How targets become simulator actions stays with the task (``TaskSpec.actuation``): ADROIT's
inverse-dynamics controller, Kinova's pose tracking.

A variant's evaluate-time settings sit beside its trained ones in its entry and change how its
checkpoint is run, not the checkpoint: ``controller_state`` (which state the inverse-dynamics
controller is given, over ``evaluate.controller_state``), ``closed_loop_replan_every`` and
``agent`` (the method's ``AgentSettings``, e.g. Diffusion Policy's denoising steps). The
``method_code`` stage writes them to their own file, so changing one re-evaluates without
retraining.

Methods register themselves with ``@register`` in their own module. The built-in ones are the
modules of this package, imported on the first lookup; a variant entry's ``module:`` key names
any other importable module to import first (a method of your own, without editing korol).
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import pkgutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from pydantic import ValidationError

from korol.config import ConfigError
from korol.errors import KorolError
from korol.models.settings import EncoderSettings
from korol.rollout.agent import OBSERVATIONS, Agent, ImageInput, Observation
from korol.settings import Settings

__all__ = [
    "Agent", "EncoderSettings", "FitRun", "ImageInput", "Method", "OBSERVATIONS", "Observation",
    "Settings", "Variant", "fit_variant", "get_method", "list_methods", "load_agent", "make_run",
    "read_model", "register", "resolve_variant",
]

@dataclass
class FitRun:
    """What ``Method.fit`` gets besides the store: the variant, its settings, the run's seed and
    device, the checkpoint to write and where curves go (``curves``: a CSV path or None)."""

    variant: str
    settings: Any
    seed: int
    device: str
    out: Path
    tracker: Any  # what ``fit`` logs its curves to: ``log_metrics(metrics, step)`` (korol.tracking)
    curves: Path | None = None
    module: str | None = None  # the variant's ``module:``, recorded so that load finds the method
    keep_resume: bool = False  # keep the resume checkpoint (``<out>.ckpt/latest.pt``) after a finished run
    code: dict[str, str] | None = None  # the method's code hashes (``_code.method_code``): what a resume must share
    snapshots: dict[int, Path] = field(default_factory=dict)  # KOROL: epoch -> where the model after it goes
    stop_after: int | None = None  # tests: end after this many epochs in total, the resume checkpoint written

    def header(self, store: Any, method: str) -> dict[str, Any]:
        """Return what every checkpoint of this run records: method, variant, resolved settings,
        seed, task and the store's provenance (``korol.checkpoint.provenance``)."""
        from korol.checkpoint import provenance

        header = {"method": method, "variant": self.variant, "settings": self.settings.model_dump(),
                  "seed": self.seed, "task": store.task, **provenance(store)}
        if self.module:
            header["module"] = self.module
        return header


class Method:
    """A training recipe: ``fit`` a store into a checkpoint, ``load`` a checkpoint as an agent."""

    name: ClassVar[str]
    Settings: ClassVar[type[Settings]] = Settings
    # evaluate-time settings (a variant entry's ``agent:``), applied by ``Agent.configure``;
    # None: the method has none
    AgentSettings: ClassVar[type[Settings] | None] = None
    reference: ClassVar[bool] = False  # a trivial reference (the report shows it apart)
    kind: ClassVar[str] = "planner"  # planner | policy (the module docstring; reporting only)

    def fit(self, store: Any, run: FitRun) -> dict[str, float]:
        """Train on the store's training episodes, write ``run.out`` (its payload starting with
        ``run.header(store, self.name)``) and the curves, and return the run's metrics."""
        raise NotImplementedError

    def load(self, payload: Mapping[str, Any], spec: Any) -> Agent:
        """Return the agent of a checkpoint payload written by ``fit``."""
        raise NotImplementedError


_REGISTRY: dict[str, type[Method]] = {}
_BUILTINS_LOADED = False


def register(cls: type[Method]) -> type[Method]:
    """Class decorator: make a method known under ``cls.name``."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise KorolError(f"{cls.__qualname__}: a method needs a non-empty name")
    known = _REGISTRY.get(name)
    if known is not None and known.__qualname__ != cls.__qualname__:
        raise KorolError(f"method {name!r} is registered twice ({known.__module__} and {cls.__module__})")
    _REGISTRY[name] = cls
    return cls


def _load_builtins() -> None:
    global _BUILTINS_LOADED
    if not _BUILTINS_LOADED:
        _BUILTINS_LOADED = True
        for info in pkgutil.iter_modules(__path__):
            if not info.name.startswith("_"):
                importlib.import_module(f"{__name__}.{info.name}")


def list_methods() -> list[str]:
    """Return the names of the registered methods."""
    _load_builtins()
    return sorted(_REGISTRY)


def get_method(name: str) -> Method:
    """Return a registered method by name, or raise ``KorolError`` naming the known ones.

    A built-in method whose module is named after it (``mean-plan``: ``mean_plan.py``) is
    imported alone: a stage of KODex then does not import torchvision (1.4 s of start-up)."""
    module = name.replace("-", "_")
    if name not in _REGISTRY and module.isidentifier() and not module.startswith("_") \
            and importlib.util.find_spec(f"{__name__}.{module}") is not None:
        importlib.import_module(f"{__name__}.{module}")
    if name not in _REGISTRY:
        _load_builtins()
    cls = _REGISTRY.get(name)
    if cls is None:
        raise KorolError(f"unknown method {name!r}; known methods: {', '.join(list_methods())}")
    return cls()


# Keys of a ``methods:`` entry that belong to the runner, not to the method's settings.
ENTRY_KEYS = ("method", "module", "closed_loop_replan_every", "controller_state", "agent", "per_task")
CONTROLLER_STATES = ("predicted", "measured")


def _merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``base`` with ``over`` merged in, key by key into nested mappings."""
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out[key], value) if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) \
            else value
    return out


@dataclass(frozen=True)
class Variant:
    """A resolved ``methods:`` entry."""

    name: str
    method: Method
    settings: Any
    closed_loop_replan_every: int | None = None
    controller_state: str | None = None  # None: evaluate.controller_state
    agent: Any = None  # the method's AgentSettings, or None: the agent's defaults

    def evaluate_settings(self) -> dict[str, Any]:
        """Return the evaluate-time settings as JSON (what ``method_code`` writes apart)."""
        return {"closed_loop_replan_every": self.closed_loop_replan_every,
                "controller_state": self.controller_state,
                "agent": self.agent.model_dump(mode="json") if self.agent is not None else None}


def resolve_variant(params: Any, name: str, task: str | None = None, source: str | None = None,
                    known_tasks: Sequence[str] | None = None) -> Variant:
    """Return variant ``name`` of the params' ``methods:`` map, its settings validated by its
    method's ``Settings``; every error is one line naming ``methods.<name>.<key>`` and the params
    file (``source``, default: the one ``params`` was read from).

    An entry's ``per_task`` map holds settings that differ by task (the reference's schedule
    trains door 201 epochs and relocation 501): with ``task`` given, that task's entry is merged
    over the variant's settings. Every task's merged settings are validated either way, and with
    ``known_tasks`` the ``per_task`` names too (the stages pass the registry's; this module does
    not import the task registry, so that a variant's code closure stays free of it)."""
    source = source or getattr(params, "source", "params.yaml")
    entries = params.methods
    if name not in entries:
        raise ConfigError(f"{source}: no variant {name!r} in methods (known: {', '.join(sorted(entries))})")
    entry = dict(entries[name])
    module = entry.get("module")
    if module is not None:
        try:
            importlib.import_module(str(module))
        except ImportError as exc:
            raise ConfigError(f"{source}: methods.{name}.module: cannot import {module!r} ({exc})") from None
    try:
        method = get_method(str(entry["method"]))
    except KorolError as exc:
        raise ConfigError(f"{source}: methods.{name}.method: {exc}") from None
    every = entry.get("closed_loop_replan_every")
    if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every < 1):
        raise ConfigError(f"{source}: methods.{name}.closed_loop_replan_every: expected an integer >= 1 "
                         f"or null (got {every!r})")
    state = entry.get("controller_state")
    if state is not None and state not in CONTROLLER_STATES:
        raise ConfigError(f"{source}: methods.{name}.controller_state: expected one of "
                         f"{', '.join(CONTROLLER_STATES)} or null (got {state!r})")
    agent = entry.get("agent")
    if agent is not None:
        if method.AgentSettings is None:
            raise ConfigError(f"{source}: methods.{name}.agent: the {method.name} method has no "
                             "evaluate-time settings; remove the key")
        if not isinstance(agent, Mapping):
            raise ConfigError(f"{source}: methods.{name}.agent: expected a map of settings (got {agent!r})")
        agent = _validated(method, agent, f"methods.{name}.agent", source, method.AgentSettings)
    raw = {k: v for k, v in entry.items() if k not in ENTRY_KEYS}
    per_task = entry.get("per_task") or {}
    if not isinstance(per_task, Mapping) or not all(isinstance(v, Mapping) for v in per_task.values()):
        raise ConfigError(f"{source}: methods.{name}.per_task: expected a map of task -> settings")
    for other in per_task:
        if known_tasks is not None and other not in known_tasks:
            raise ConfigError(f"{source}: methods.{name}.per_task.{other}: unknown task "
                              f"(known: {', '.join(known_tasks)})")
    settings = _validated(method, raw, f"methods.{name}", source)
    for other, over in per_task.items():
        task_settings = _validated(method, _merged(raw, over), f"methods.{name}.per_task.{other}", source)
        if other == task:
            settings = task_settings
    return Variant(name, method, settings, every, state, agent)


def _validated(method: Method, raw: Mapping[str, Any], where: str, source: str,
               model: type[Settings] | None = None) -> Any:
    """Return ``model`` (default ``method.Settings``) of ``raw``, or raise the first error as
    one line at ``where``."""
    model = model or method.Settings
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        err = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")[0]  # a typo first
        if not err["loc"]:  # a check across settings (a model validator): its message says what to change
            raise ConfigError(f"{source}: {where}: {str(err['msg']).removeprefix('Value error, ')}") from None
        key = ".".join(str(k) for k in err["loc"])
        known = ", ".join(sorted(model.model_fields))
        close = difflib.get_close_matches(str(err["loc"][-1]), list(model.model_fields), n=1)
        hint = f" (did you mean {close[0]}?)" if close and err["type"] == "extra_forbidden" else ""
        what = (f"unknown key{hint}" if err["type"] == "extra_forbidden" else
                "missing key" if err["type"] == "missing" else f"{err['msg']} (got {err.get('input')!r})")
        more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
        kind = "evaluate-time settings" if model is method.AgentSettings else "settings"
        raise ConfigError(f"{source}: {where}.{key}: {what}{more}; the {method.name} method's "
                         f"{kind} are {known}") from None


def read_model(path: str | Path, variant: str, task: str) -> dict[str, Any]:
    """Return a model checkpoint's payload (checksum checked), refusing one of another variant
    or task; the errors say which command makes the right one."""
    from korol.checkpoint import read_checkpoint

    remedy = f"run korol-stage train --task {task} --method {variant}"
    payload = read_checkpoint(path, "model checkpoint", remedy)
    theirs = payload.get("variant")
    if theirs is None:
        raise KorolError(f"{path}: a checkpoint without a variant (written before variants): {remedy}")
    tasks = (payload.get("multi_task") or {}).get("tasks") or [payload.get("task")]  # one, or a multi-task set
    if theirs != variant or task not in tasks:
        raise KorolError(f"{path}: a {theirs!r} model of task {payload.get('task')!r}, "
                         f"not {variant!r} of {task!r}")
    return payload


def load_agent(path: str | Path, variant: str, spec: Any, agent: Mapping[str, Any] | None = None) -> Agent:
    """Return the agent of a variant's checkpoint, loaded by the method it records and
    configured with ``agent`` (the variant's evaluate-time settings as a map, if any)."""
    return agent_from_payload(read_model(path, variant, spec.name), spec, agent)


def agent_from_payload(payload: Mapping[str, Any], spec: Any, agent: Mapping[str, Any] | None = None) -> Agent:
    """Return the agent of a checkpoint payload already read (``read_model``), loaded by the
    method it records (importing its ``module`` first) and configured with ``agent``."""
    module = payload.get("module")
    if module:
        importlib.import_module(str(module))
    remedy = (f"remake it with korol-stage train --task {payload.get('task', spec.name)} "
              f"--method {payload.get('variant', '<variant>')}")
    if "method" not in payload:
        raise KorolError(f"a checkpoint without the key 'method' (which method loads it); {remedy}")
    method = get_method(str(payload["method"]))
    try:
        loaded = method.load(payload, spec)
    except KeyError as exc:  # checksum-valid, yet written without what this method reads
        raise KorolError(f"a {method.name} checkpoint without the key {exc.args[0]!r}, which its method "
                         f"reads; {remedy}") from None
    if agent is not None:
        if method.AgentSettings is None:
            raise KorolError(f"the {method.name} method has no evaluate-time settings (got {dict(agent)})")
        loaded.configure(method.AgentSettings.model_validate(dict(agent)))
    return loaded


class _Untracked:
    """A run's tracker when none is given. Not ``korol.tracking.NullTracker``: importing that would
    put korol/tracking.py into every variant's code hash (``_code.import_closure``), so that an
    edit of how runs are logged would retrain every method."""

    def log_metrics(self, metrics: Any, step: int | None = None) -> None:
        return None


def make_run(params: Any, name: str, out: str | Path, tracker: Any = None,
             curves: str | Path | None = None, task: str | None = None,
             keep_resume: bool = False) -> tuple[Variant, FitRun]:
    """Return variant ``name`` of ``params`` (with ``task``'s ``per_task`` settings) and the
    ``FitRun`` that trains it into ``out`` (seed and device from ``base``; no tracking unless a
    tracker is given; ``keep_resume``: leave the resume checkpoint after a finished run)."""
    from korol.code_hash import method_code

    variant = resolve_variant(params, name, task)
    module = params.methods[name].get("module")
    run = FitRun(variant=name, settings=variant.settings, seed=params.base.seed, device=params.base.device,
                 out=Path(out), tracker=tracker if tracker is not None else _Untracked(),
                 curves=Path(curves) if curves is not None else None,
                 module=module, keep_resume=keep_resume,
                 code=method_code(type(variant.method).__module__, module))
    return variant, run


def fit_variant(params: Any, name: str, store: Any, out: str | Path, tracker: Any = None,
                curves: str | Path | None = None) -> dict[str, float]:
    """Train variant ``name`` of ``params`` on ``store`` (its task's ``per_task`` settings) into
    the checkpoint ``out``; return its metrics (what ``korol-stage train`` does, without the
    metrics file)."""
    variant, run = make_run(params, name, out, tracker, curves, task=store.task)
    return variant.method.fit(store, run)
