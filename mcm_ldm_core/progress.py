"""Progress bars that suit where stderr goes: tqdm's live bar on a terminal; on anything else (a log file, CI, a
pipe) no carriage-return fragments, at most one line when the stage ends; nothing when disabled."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any


class LineProgress:
    """The non-terminal stand-in for a tqdm bar (the calls the package makes: iteration, ``update``,
    ``set_postfix``, ``write``, ``close``, ``with``): counts, and prints ``<desc>: <n> <unit>s in <s> s[, postfix]``
    once when closed (``summary``), or nothing."""

    def __init__(self, iterable: Iterable | None, total: int | None, desc: str, unit: str, initial: int,
                 summary: bool) -> None:  # fmt: skip
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.n, self.summary, self._postfix, self._closed = initial, summary, "", False
        self._start = time.perf_counter()

    def __iter__(self) -> Iterator:
        assert self.iterable is not None
        try:
            for item in self.iterable:
                yield item
                self.n += 1
        finally:
            self.close()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, refresh: bool = True, **values: Any) -> None:
        self._postfix = ", ".join(f"{key}={value}" for key, value in values.items())

    def write(self, text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.summary and self.n:
            seconds = time.perf_counter() - self._start
            tail = f", {self._postfix}" if self._postfix else ""
            print(f"{self.desc}: {self.n} {self.unit}s in {seconds:.1f} s{tail}", file=sys.stderr, flush=True)


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str, unit: str,
                 disable: bool = False, initial: int = 0, summary: bool = True, **tqdm_options: Any):  # fmt: skip
    """tqdm on a terminal (``tqdm_options`` passed on), else a `LineProgress` (``summary``: its closing line);
    disabled: a `LineProgress` that prints nothing."""
    if not disable and sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, file=sys.stderr, **tqdm_options)
    return LineProgress(iterable, total, desc, unit, initial, summary and not disable)
