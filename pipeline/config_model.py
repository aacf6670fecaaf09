"""The base of every block of the config (config.py and its config_*.py parts): unknown keys refused (a misspelt key
is an error, not a silent default), frozen (validated once at the boundary, trusted after), and no .inf or .nan
in a number (in a YAML file they are a mistake, never a setting: one put inf in every column)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ConfigModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
