"""Declaring config fields with their one-line documentation and accepted range, read by
the CLI generator and checked when a config is made; applying named presets on top of a
config's defaults."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, TypeVar

Config = TypeVar("Config")


def setting(
    default: Any,
    doc: str,
    *,
    minimum: float | None = None,
    above: float | None = None,
    maximum: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field with `default`, the `doc` shown by `--help`, and the values it accepts:
    at least `minimum`, greater than `above`, at most `maximum`, one of `choices`."""
    limits = {"minimum": minimum, "above": above, "maximum": maximum, "choices": choices}
    return dataclasses.field(default=default, metadata={"help": doc} | limits)


def option_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def limits_problem(
    value: Any,
    minimum: float | None = None,
    above: float | None = None,
    maximum: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> str | None:
    """What is wrong with `value` for the limits `setting` takes, or None."""
    if choices is not None and value not in choices:
        return f"must be one of {', '.join(choices)}"
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return None
    if not math.isfinite(value):
        return "must be a finite number"
    if minimum is not None and value < minimum:
        return f"must be at least {minimum:g}"
    if above is not None and value <= above:
        return f"must be greater than {above:g}"
    if maximum is not None and value > maximum:
        return f"must be at most {maximum:g}"
    return None


def _problem(value: Any, field: dataclasses.Field) -> str | None:
    """What is wrong with `value` for `field`'s limits, or None."""
    meta = field.metadata
    return limits_problem(value, meta.get("minimum"), meta.get("above"), meta.get("maximum"), meta.get("choices"))


def check_settings(config: Any) -> None:
    """Refuse the first field of `config` outside its accepted values (NaN and inf included),
    naming its option; None means 'the default' and is always accepted."""
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        problem = None if value is None else _problem(value, field)
        if problem:
            raise ValueError(f"{option_name(field.name)} {problem}; got {value!r}")


def changed_settings(config: Any, names: tuple[str, ...]) -> list[str]:
    """Those of `names` that are fields of `config` holding a value other than their default."""
    defaults = {f.name: f.default for f in dataclasses.fields(config)}
    return [n for n in names if n in defaults and getattr(config, n) != defaults[n]]


def check_order(config: Any, low: str, high: str) -> None:
    """Refuse a config whose field `low` exceeds its field `high`."""
    if getattr(config, low) > getattr(config, high):
        raise ValueError(
            f"{option_name(low)} ({getattr(config, low)!r}) must not exceed {option_name(high)} "
            f"({getattr(config, high)!r})"
        )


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


def plain_setting(value: Any) -> Any:
    """A setting as it survives a checkpoint or a JSON record (tuples come back as lists)."""
    return list(value) if isinstance(value, tuple) else value
