"""A spec's option tables as stage settings: every key a field of the stage's config, every
value of that field's type, refused with the table's and the option's name otherwise."""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from typing import Any

from scrpriors.benchmark.spec import SpecError


def _base_type(hint: Any) -> Any:
    """`float | None` -> float."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return next(arg for arg in typing.get_args(hint) if arg is not type(None))
    return hint


def _typed(value: Any, hint: Any) -> Any:
    """`value` (as TOML gives it) as a value of type `hint`; raises TypeError naming what was expected."""
    kind = _base_type(hint)
    if typing.get_origin(kind) is tuple:
        if not isinstance(value, list):
            raise TypeError("a list")
        return tuple(_typed(item, typing.get_args(kind)[0]) for item in value)
    # bool is an int in Python, and TOML's integers are welcome where a float is expected.
    accepted = {bool: (bool,), int: (int,), float: (int, float), str: (str,)}.get(kind)
    if accepted is None:
        raise TypeError("no value: it cannot be set from a spec")
    if not isinstance(value, accepted) or (kind is not bool and isinstance(value, bool)):
        raise TypeError({bool: "true or false", int: "an integer", float: "a number", str: "a string"}[kind])
    return float(value) if kind is float else value


def settings_of(
    config_type: type, table: dict[str, Any], where: str, command: str, set_elsewhere: dict[str, str]
) -> dict[str, Any]:
    """The values of `table` (the spec's `where`, for `command`'s config `config_type`) as
    that config's fields; keys the sweep sets itself (`set_elsewhere`: key -> where) are refused."""
    hints = typing.get_type_hints(config_type)
    fields = [f.name for f in dataclasses.fields(config_type) if f.name not in set_elsewhere]
    values = {}
    for key, value in table.items():
        if key in set_elsewhere:
            raise SpecError(f"{where}: {key!r} is set by {set_elsewhere[key]}, not here")
        if key not in fields:
            close = difflib.get_close_matches(key, fields, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise SpecError(
                f"{where}: {key!r} is not a setting of `{command}`; {hint}its settings: {', '.join(fields)}"
            )
        try:
            values[key] = _typed(value, hints[key])
        except TypeError as expected:
            raise SpecError(f"{where}: {key} = {value!r}: expected {expected}") from None
    return values


def build(where: str, make: typing.Callable[[], Any]) -> Any:
    """`make()`, a config whose own checks name the bad option; those messages get `where`."""
    try:
        return make()
    except ValueError as error:
        raise SpecError(f"{where}: {error}") from None
