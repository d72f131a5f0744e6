"""Declaring config fields with their one-line documentation, read by the CLI generator."""

from __future__ import annotations

import dataclasses
from typing import Any


def setting(default: Any, doc: str) -> Any:
    """A dataclass field with `default` and the `doc` shown by `--help`."""
    return dataclasses.field(default=default, metadata={"help": doc})
