"""Progress reporting for sampling runs: a tqdm bar on a terminal, sparse lines otherwise.

Nothing is shown for a run that ends within ``delay`` seconds. On a terminal (stderr is a
TTY) a tqdm bar appears after ``delay``; elsewhere (a log file, CI) one plain line is
written every ``every`` seconds. Everything goes to stderr, so ``--json`` output on stdout
stays parseable. ``enabled=False`` silences it (tests, library use).
"""

from __future__ import annotations

import sys
import time

DELAY = 3.0  #: seconds before anything is shown
EVERY = 5.0  #: seconds between plain lines when stderr is not a terminal


class Progress:
    """Counts ``total`` units (draws per chain, summed over chains) of a run called ``desc``."""

    def __init__(self, total: int, desc: str, *, unit: str = "draw", enabled: bool = True,
                 delay: float = DELAY, every: float = EVERY, stream=None):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.delay, self.every = delay, every
        self.done = 0
        self.t0 = time.perf_counter()
        self.last_line = self.t0
        self.bar = None
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if enabled and self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=desc, unit=unit, delay=delay,
                            file=self.stream, dynamic_ncols=True, leave=False)

    def update(self, n: int, status: str = "") -> None:
        """``n`` more units are done; ``status`` a short note (e.g. bounces per draw)."""
        self.done += n
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(n)
            if status:
                self.bar.set_postfix_str(status, refresh=False)
            return
        now = time.perf_counter()
        if now - self.t0 >= self.delay and now - self.last_line >= self.every:
            self.last_line = now
            self.line(f"{self.done}/{self.total} {self.unit}s, {now - self.t0:.0f} s"
                      + (f", {status}" if status else ""))

    def line(self, text: str) -> None:
        """One plain line on the stream (above the bar on a terminal)."""
        if not self.enabled:
            return
        msg = f"{self.desc}: {text}"
        if self.bar is not None:
            self.bar.write(msg, file=self.stream)
        else:
            print(msg, file=self.stream, flush=True)

    def close(self, budget_note: str | None = None) -> None:
        """End the bar; ``budget_note`` (the budget ran out) is always printed when enabled."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        if budget_note:
            self.line(budget_note)
