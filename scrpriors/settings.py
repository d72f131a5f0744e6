"""Declaring config fields with their one-line documentation, read by the CLI generator,
and applying named presets on top of a config's defaults."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

Config = TypeVar("Config")


def setting(default: Any, doc: str) -> Any:
    """A dataclass field with `default` and the `doc` shown by `--help`."""
    return dataclasses.field(default=default, metadata={"help": doc})


def config_with_preset(config_type: type[Config], presets: dict[str, dict], preset: str, /, **overrides) -> Config:
    """`config_type`'s defaults, the preset's overrides on top, then `overrides` (None values
    are ignored, as are repeats of the preset's name); the result records `preset`."""
    if preset not in presets:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(presets)}")
    known = {f.name for f in dataclasses.fields(config_type)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"unknown settings: {', '.join(sorted(unknown))}")
    given = {k: v for k, v in overrides.items() if v is not None and k != "preset"}
    return dataclasses.replace(config_type(), **{**presets[preset], **given, "preset": preset})
