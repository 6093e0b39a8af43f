"""The base of every typed settings block of params.yaml (a method's, the encoder's): pydantic
models that refuse unknown keys, inf/NaN and booleans for numbers, and are frozen."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, field_validator
from pydantic_core import PydanticCustomError

__all__ = ["Settings"]


class Settings(BaseModel):
    """Base of every method's typed settings: unknown keys, inf/NaN and booleans for numbers
    refused, frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, value: Any, info: Any) -> Any:
        # pydantic's lax mode reads ``epochs: true`` as 1
        if isinstance(value, bool) and cls.model_fields[info.field_name].annotation is not bool:
            raise PydanticCustomError("bool_not_allowed", "expected a number or a name, not a boolean")
        return value
