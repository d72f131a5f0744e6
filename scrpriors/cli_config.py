"""Generating command-line options from config dataclasses, so defaults live in one place."""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing

from scrpriors.settings import option_name


def _base_type(annotation: object) -> type:
    """`float | None` -> float; `int` -> int."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        return next(arg for arg in typing.get_args(annotation) if arg is not type(None))
    return annotation


def _shown(default: object) -> str:
    """A default as `--help` prints it: floats to 4 digits, tuples as the values one would type."""
    if isinstance(default, float):
        return f"{default:.4g}"
    if isinstance(default, tuple):
        return " ".join(_shown(item) for item in default) or "none"
    return str(default)


def add_config_options(
    parser: argparse.ArgumentParser,
    config_type: type,
    skip: tuple[str, ...] = (),
    defaults_note: dict[str, str] | None = None,
) -> None:
    """One option per field of `config_type` (not nested dataclasses), defaulting to None
    so that only what the user gives overrides the dataclass's defaults."""
    hints = typing.get_type_hints(config_type)
    instance = config_type()
    for field in dataclasses.fields(config_type):
        kind = _base_type(hints[field.name])
        if field.name in skip or dataclasses.is_dataclass(kind):
            continue
        default = getattr(instance, field.name)
        shown = _shown(default)
        note = (defaults_note or {}).get(field.name, None if default is None else f"default: {shown}")
        doc = field.metadata.get("help", "")
        help_text = f"{doc} ({note})" if note else doc
        if kind is bool:
            parser.add_argument(
                option_name(field.name), action=argparse.BooleanOptionalAction, default=None, help=help_text
            )
        elif typing.get_origin(kind) is tuple:
            item = typing.get_args(kind)[0]
            parser.add_argument(
                option_name(field.name), type=item, nargs="+", default=None, metavar=field.name.upper(), help=help_text
            )
        else:
            parser.add_argument(
                option_name(field.name), type=kind, default=None, metavar=field.name.upper(), help=help_text
            )


def config_overrides(args: argparse.Namespace, config_type: type) -> dict:
    """The options of `config_type` the user gave."""
    names = {field.name for field in dataclasses.fields(config_type)}
    given = {k: v for k, v in vars(args).items() if k in names and v is not None}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}
