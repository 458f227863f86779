"""The config's field types (per axis: exactly three finite numbers) and its strict base model."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
PerAxis = Annotated[list[Finite], Field(min_length=3, max_length=3)]
PositivePerAxis = Annotated[list[Positive], Field(min_length=3, max_length=3)]
NonNegativePerAxis = Annotated[list[NonNegative], Field(min_length=3, max_length=3)]
Range = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
