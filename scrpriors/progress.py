"""Progress of long loops: a bar on a terminal, and elsewhere (a log file, a batch job) a log
line every LOG_EVERY_SECONDS, so that a long run written to a file shows it is moving."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

from tqdm import tqdm

logger = logging.getLogger("scrpriors.progress")

LOG_EVERY_SECONDS = 60.0
Item = TypeVar("Item")


class LoggedProgress:
    """tqdm's update / set_postfix / close, written as log lines: one every `every_seconds`
    while the loop runs and one at its end."""

    def __init__(self, total: int | None, desc: str, unit: str, initial: int = 0,
                 every_seconds: float | None = None) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.every_seconds = LOG_EVERY_SECONDS if every_seconds is None else every_seconds
        self.n = self.start_n = initial
        self.postfix = ""
        self.start = self.last = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.n += n
        if time.perf_counter() - self.last >= self.every_seconds:
            self._log()

    def set_postfix(self, **values: Any) -> None:
        self.postfix = ", ".join(f"{k} {v}" for k, v in values.items())

    def close(self) -> None:
        if self.n > self.start_n:
            self._log()

    def _log(self) -> None:
        self.last = time.perf_counter()
        rate = (self.n - self.start_n) / max(self.last - self.start, 1e-9)
        of = f"/{self.total}" if self.total is not None else ""
        extra = f", {self.postfix}" if self.postfix else ""
        logger.info("%s: %d%s %s (%.2f %s/s%s)", self.desc, self.n, of, self.unit, rate, self.unit, extra)


def progress(total: int | None, desc: str, unit: str, initial: int = 0, leave: bool = False,
             shown: bool = True) -> tqdm | LoggedProgress:
    """A bar where stderr is a terminal, else a LoggedProgress; nothing where not `shown`
    (the other processes of a distributed run)."""
    if not shown:
        return tqdm(total=total, initial=initial, disable=True)
    if sys.stderr.isatty():
        return tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=leave)
    return LoggedProgress(total, desc, unit, initial)


def track(items: Iterable[Item], desc: str, unit: str, total: int | None = None) -> Iterator[Item]:
    """`items`, reporting progress as `progress` does."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    bar = progress(total, desc, unit)
    try:
        for item in items:
            yield item
            bar.update()
    finally:
        bar.close()
