"""Base classes shared by every model: strict validation, schema versioning and poses."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator

SCHEMA_VERSION = 1
"""Version of every stage artifact's JSON layout. Bump it when a field changes meaning."""


class StrictModel(BaseModel):
    """A pydantic model that rejects unknown fields, so typos in JSON files are errors, not silence."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, use_enum_values=False)


class Artifact(StrictModel):
    """A top-level, cacheable stage artifact. Carries the schema version it was written with."""

    schema_version: int = Field(default=SCHEMA_VERSION, description="Layout version of this artifact.")

    @field_validator("schema_version")
    @classmethod
    def _known_version(cls, value: int) -> int:
        if value != SCHEMA_VERSION:
            raise ValueError(f"unsupported schema_version {value}; this pegboard reads version {SCHEMA_VERSION}")
        return value


class Pose(StrictModel):
    """A planar-yaw pose: position in metres in the table frame, yaw about +Z in degrees.

    Finite numbers only: a NaN or infinite coordinate is a validation error naming the field (NaN compares false
    with everything, so a NaN pose would otherwise pass every geometric check and read as "executable").
    """

    model_config = ConfigDict(allow_inf_nan=False)

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    yaw_deg: float = 0.0
