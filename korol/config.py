"""Typed parameters: one frozen model per ``params.yaml`` section, unknown keys rejected.

``params.yaml`` is the single source of the values (DVC reads the same file to decide what to
rerun), so the models here carry types and allowed values but no defaults: a key missing from the
file is an error, as is a key the model does not know. Every error is one line naming the file and
the dotted key, e.g. ``params.yaml: train.epoks: unknown key (known: batch_size, epochs, ...)``.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

from korol.errors import KorolError

__all__ = [
    "BaseParams",
    "BuildDatasetParams",
    "ConfigError",
    "EvaluateParams",
    "ExportCamParams",
    "GenerateDemosParams",
    "Params",
    "TrainControllerParams",
    "apply_overrides",
    "find_dotted",
    "load_params",
]


class ConfigError(KorolError, ValueError):
    """A params file or override is wrong; the message is one line saying what to change."""


class _Section(BaseModel):
    # inf and NaN pass ``gt=0`` checks (inf > 0) and YAML reads ``.inf`` and ``.nan``: refused
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        # pydantic's lax mode reads ``epochs: true`` as 1; only a field declared bool takes one
        if isinstance(value, bool) and cls.model_fields[info.field_name].annotation not in (bool, "bool"):
            raise PydanticCustomError("bool_not_allowed", "expected a number or a name, not a boolean")
        return value


PositiveInt = Field(gt=0)
Distribution = Literal["env", "paper", "reference"]  # korol.tasks.base.DISTRIBUTIONS


class BaseParams(_Section):
    """``base``: what every stage shares."""

    seed: int = Field(ge=0)
    tasks: tuple[str, ...] = Field(min_length=1)
    methods: tuple[str, ...] = Field(min_length=1)  # variants dvc.yaml trains and evaluates per task
    closed_loop: tuple[str, ...]  # of those, the variants also evaluated re-planning (evaluate_closed_loop)
    multi_task: tuple[str, ...]  # multi-task variants dvc.yaml trains once (train_multi), evaluates per task
    multi_tasks: tuple[str, ...]  # the tasks they train on and are evaluated on (each variant's own tasks)
    disturbed: tuple[str, ...] = ()  # of base.methods, the planners also evaluated under disturbance
    device: Literal["cpu", "cuda", "auto"]

    @property
    def multi_per_task(self) -> dict[str, list[str]]:
        """``{task: the multi-task variants evaluated on it}``: ``multi_task`` on each of
        ``multi_tasks`` (empty without a multi-task variant)."""
        return {t: list(self.multi_task) for t in self.multi_tasks} if self.multi_task else {}


class GenerateDemosParams(_Section):
    """``generate_demos``: expert rollouts and rendering."""

    num_demos: int = PositiveInt
    first_seed: int = Field(ge=0)
    max_attempts: int = PositiveInt  # seeds tried (first_seed, first_seed + 1, ...) for num_demos
    image_size: int = Field(ge=16)
    horizon: int | None = Field(gt=0)  # null: each task's own horizon
    workers: int = PositiveInt
    expert_dir: str | None  # DAPG policies; null: $KOROL_DAPG_DIR, else fetch from upstream
    distribution: Distribution  # where the demo cases are drawn from (korol/tasks/base.py)


class BuildDatasetParams(_Section):
    """``build_dataset``: the Zarr store."""

    chunk_frames: int = PositiveInt
    depth_clip: float = Field(gt=0)  # metres; depth beyond is clipped before scaling
    val_fraction: float = Field(gt=0, lt=1)


class TrainControllerParams(_Section):
    """``train_controller``: inverse dynamics C(x_t, x_t+1) -> a_t for ADROIT tasks."""

    epochs: int = PositiveInt
    batch_size: int = PositiveInt
    lr: float = Field(gt=0)
    patience: int = PositiveInt


class EvaluateParams(_Section):
    """``evaluate``: unseen cases in simulation."""

    cases: int = PositiveInt
    first_seed: int = Field(ge=0)
    workers: int = PositiveInt
    controller_state: Literal["predicted", "measured"]
    replan_every: int = Field(ge=0)  # 0: open loop, as the reference; k: re-plan every k steps
    closed_loop_replan_every: int = PositiveInt  # what dvc.yaml's evaluate_closed_loop stage uses
    videos: int = Field(ge=0)
    video_frame_every: int = Field(1, gt=0)  # a GIF shows every k-th state (each frame a render)
    distributions: tuple[Distribution, ...] = Field(min_length=1)  # each gets its own results
    probe_ridge: float = Field(gt=0)  # the linear probe's ridge, on standardised features
    probe_frame_every: int = Field(1, gt=0)  # the probe reads every k-th frame of each episode (its first included)
    horizon: int | None = Field(default=None, gt=0)  # steps per case; null: the task's own
    perturb: bool = False  # move each case's object or goal once (korol.tasks.disturbance)
    trigger_quantile: float = Field(0.999, gt=0, lt=1)  # event-triggered re-planning (korol.rollout.trigger)
    trigger_calibration: Literal["executions", "demos"] = "executions"  # of what that quantile is taken


class ExportCamParams(_Section):
    """``export_cam``: class activation maps of the learned object features."""

    episode: int = Field(ge=0)
    frames: int = PositiveInt


class Params(_Section):
    """All of ``params.yaml``."""

    base: BaseParams
    generate_demos: GenerateDemosParams
    build_dataset: BuildDatasetParams
    train_controller: TrainControllerParams
    evaluate: EvaluateParams
    export_cam: ExportCamParams
    # variant name -> {method: <registered method>, [module: <module to import>], settings...};
    # the settings are typed by the method (korol.methods.resolve_variant checks them on use)
    methods: dict[str, dict[str, Any]]
    _source: str = PrivateAttr(default="params.yaml")  # the file (and --set overrides), for errors

    @property
    def source(self) -> str:
        """The params file this was read from, with its overrides (what errors name)."""
        return self._source

    @model_validator(mode="after")
    def _variants_exist(self) -> Params:
        for name, entry in self.methods.items():
            if not isinstance(entry.get("method"), str):
                raise ValueError(f"methods.{name}.method: missing key (the registered method the variant runs)")
        for key in ("methods", "closed_loop", "multi_task", "disturbed"):
            unknown = [v for v in getattr(self.base, key) if v not in self.methods]
            if unknown:
                raise ValueError(f"base.{key}: {unknown[0]!r} is not a variant of methods "
                                 f"(known: {', '.join(sorted(self.methods))})")
        for key in ("closed_loop", "disturbed"):
            extra = [v for v in getattr(self.base, key) if v not in self.base.methods]
            if extra:
                raise ValueError(f"base.{key}: {extra[0]!r} is not in base.methods; add it there too")
        outside = [t for t in self.base.multi_tasks if t not in self.base.tasks]
        if self.base.multi_task and outside:
            raise ValueError(f"base.multi_tasks: {outside[0]!r} is not in base.tasks (its store is built "
                             "there); add it, or set base.multi_task: []")
        return self

    @model_validator(mode="after")
    def _demo_and_test_seeds_disjoint(self) -> Params:
        demos = self.generate_demos
        if demos.max_attempts < demos.num_demos:
            raise ValueError(
                f"generate_demos.max_attempts={demos.max_attempts} is below "
                f"num_demos={demos.num_demos}: set max_attempts >= num_demos"
            )
        end = demos.first_seed + demos.max_attempts
        test = self.evaluate
        if test.first_seed < end and demos.first_seed < test.first_seed + test.cases:
            raise ValueError(
                f"evaluate seeds [{test.first_seed}, {test.first_seed + test.cases}) overlap "
                f"the demo seeds [{demos.first_seed}, {end}): set evaluate.first_seed >= {end}"
            )
        return self


def _known_keys(model: type[BaseModel], loc: Sequence[Any]) -> list[str]:
    """Return the field names of the model that ``loc`` (a key path) points into."""
    for key in loc[:-1]:
        field = model.model_fields.get(str(key))
        if field is None or not (
            isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)
        ):
            return []
        model = field.annotation
    return sorted(model.model_fields)


def _describe(err: dict[str, Any]) -> str:
    loc = [str(k) for k in err["loc"]]
    key = ".".join(loc) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        known = _known_keys(Params, err["loc"])
        close = difflib.get_close_matches(loc[-1], known, n=1)
        hint = f"did you mean {close[0]}? " if close else ""
        return f"{key}: unknown key ({hint}known: {', '.join(known)})"
    if kind == "missing":
        return f"{key}: missing key"
    if kind == "value_error":  # from a model validator: the message already says what to do
        return str(err["ctx"]["error"]) if "ctx" in err else err["msg"]
    return f"{key}: {err['msg']} (got {err.get('input')!r})"


def find_dotted(tree: Any, dotted: str) -> tuple[Any, str | None]:
    """Return ``(value, None)`` for the value of a raw params tree at a dotted key
    (``evaluate.cases``), or ``(None, prefix)`` with the shortest prefix of the key the tree lacks."""
    parts = dotted.split(".")
    for depth, part in enumerate(parts):
        if not isinstance(tree, Mapping) or part not in tree:
            return None, ".".join(parts[:depth + 1])
        tree = tree[part]
    return tree, None


def _set_dotted(tree: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {dotted}: {part} is not a section")
        node = child
    node[parts[-1]] = value


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a copy of ``raw`` with ``section.key=value`` overrides applied (values are YAML)."""
    import copy

    tree = copy.deepcopy(raw)
    for item in overrides:
        dotted, sep, text = item.partition("=")
        if not sep or not dotted.strip():
            raise ConfigError(f"--set {item!r}: expected section.key=value, e.g. train.epochs=5")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: value is not valid YAML ({exc.problem})") from None
        _set_dotted(tree, dotted.strip().removeprefix("+"), value)  # +key: DVC's spelling of a key to add
    return tree


def parse_params(raw: Any, source: str = "params.yaml") -> Params:
    """Return validated ``Params`` from a parsed YAML tree; ``source`` names it in errors."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a mapping of sections, got {type(raw).__name__}")
    try:
        params = Params.model_validate(raw)
        params._source = source
        return params
    except ValidationError as exc:
        # A typo shows as an unknown key and a missing one: name the typo first.
        errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        first = _describe(errors[0])
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise ConfigError(f"{source}: {first}{more}") from None


def load_params(path: str | Path = "params.yaml", overrides: Sequence[str] = ()) -> Params:
    """Return the validated params of a YAML file, with ``--set``-style overrides applied."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: params file not found (pass --params PATH)") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a params file (pass --params PATH)") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {exc.start}); pass a params YAML file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror}); pass a readable params file") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{where}") from None
    if raw is not None and not isinstance(raw, dict):  # before --set, which walks a mapping
        raise ConfigError(f"{path}: expected a mapping of sections (base:, methods:, ...), got a YAML "
                          f"{type(raw).__name__}; pass a params file like params.yaml")
    source = str(path) + (" with --set " + " ".join(overrides) if overrides else "")
    return parse_params(apply_overrides(raw or {}, overrides), source=source)
