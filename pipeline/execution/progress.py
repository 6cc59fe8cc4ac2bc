"""Progress of a long loop: a tqdm bar on a terminal, and a line in the run's log every
:data:`LOG_EVERY_S` seconds when there is no bar (a log file, CI), so a run that writes only
to a log still says what it is doing."""

from __future__ import annotations

import logging
import sys
import time
from types import TracebackType
from typing import Any

from tqdm import tqdm

log = logging.getLogger("pipeline")
LOG_EVERY_S = 10.0  #: seconds between two log lines of one loop without a bar


class Progress:
    """``total`` steps of ``unit`` named ``desc``; ``bar``: draw a tqdm bar (else log)."""

    def __init__(self, total: int, desc: str, bar: bool, unit: str = "step",
                 initial: int = 0) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, initial
        self.logs = not bar
        self.t0 = self.last = time.monotonic()
        self.start = initial
        self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr,
                        disable=not bar)

    def update(self, k: int = 1) -> None:
        self.bar.update(k)
        self.n += k
        now = time.monotonic()
        if self.logs and now - self.last >= LOG_EVERY_S and self.n < self.total:
            self.last = now
            log.info("progress %s: %s", self.desc, self.line(now))

    def line(self, now: float) -> str:
        """"12/40 chunks (30 %), 45 s, about 105 s left"."""
        done, elapsed = self.n - self.start, now - self.t0
        left = (self.total - self.n) * elapsed / done if done else None
        share = 100.0 * self.n / self.total if self.total else 100.0
        return (f"{self.n}/{self.total} {self.unit}s ({share:.0f} %), {elapsed:.0f} s"
                + (f", about {left:.0f} s left" if left is not None else ""))

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Any:
        self.close()
        return None
