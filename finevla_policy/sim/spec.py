"""Generation settings of a sim dataset. The pipeline's ``config.SimSpec`` is this model,
frozen (its fields are defined here once); ``generate_dataset`` accepts either."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class GenerationSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    tasks: list[str] = Field(default_factory=list)  # empty = every registered task
    episodes_per_variant: int = 10
    seed: int = 0
    cameras: list[str] = Field(default_factory=lambda: ["base_camera"])
    image_size: int = 128
    options: dict[str, Any] = Field(default_factory=dict)
