"""A sweep's progress on stderr (:class:`Progress`)."""

from __future__ import annotations

import math
import time


class Progress:
    """Progress of a sweep on stderr: a tqdm bar on a terminal; otherwise (a log file, CI)
    one line per finished run and per certified reference, and a line after
    ``HEARTBEAT`` s without one, so a log never holds a bar of thousands of characters."""

    HEARTBEAT = 60.0  #: s of silence after which a log gets a "still running" line

    def __init__(self, total: int, name: str, *, quiet: bool = False, stream=None):
        import sys

        self.stream = stream if stream is not None else sys.stderr
        self.total, self.name, self.quiet = total, name, quiet
        self.n = self.failures = self.recorded = 0  #: runs ended, not successful, recorded
        self.bar = None
        self.last_line = time.monotonic()
        if not quiet and hasattr(self.stream, "isatty") and self.stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="run", desc=f"bench {name}", smoothing=0.05,
                            file=self.stream)

    def problems(self, ready: int, needed: int) -> None:
        """``ready`` of ``needed`` problems are built."""
        if self.bar is not None:
            self.bar.set_description_str(f"bench {self.name} (problems {ready}/{needed})")

    def _line(self, text: str) -> None:
        if not self.quiet and self.bar is None:
            self.stream.write(f"[{time.strftime('%H:%M:%S')}] bench {self.name} "
                              f"{self.n}/{self.total}: {text}\n")
            self.stream.flush()
            self.last_line = time.monotonic()

    def reference_done(self, scenario: str, status: str, seconds) -> None:
        """A problem's reference is recorded (its runs start now)."""
        t = f", {seconds:.3g} s" if isinstance(seconds, (int, float)) and math.isfinite(seconds) \
            else ""
        self._line(f"reference of {scenario}: {status}{t}")

    def heartbeat(self, running: int) -> None:
        """Called while waiting: a line in a log after HEARTBEAT s of silence."""
        if time.monotonic() - self.last_line >= self.HEARTBEAT:
            self._line(f"still running: {running} task(s) (LTMs, references or runs)")

    def run_done(self, run, status: str, seconds, ok: bool) -> None:
        """One run is recorded (``ok``: successful at its tier)."""
        self.n += 1
        self.recorded += 1
        self.failures += not ok
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(failures=self.failures, refresh=False)
            return
        t = f"{seconds:.3g} s" if isinstance(seconds, (int, float)) and math.isfinite(seconds) \
            else "no time"
        self._line(f"{run.backend.label} on {run.problem.scenario} seed {run.seed}: {status}, "
                   f"{t}, {'success' if ok else 'not successful'}")

    def skipped(self, n_runs: int, why: str) -> None:
        """``n_runs`` runs end without a record (their problem could not be built)."""
        self.n += n_runs
        if self.bar is not None:
            self.bar.update(n_runs)
        else:
            self._line(f"{n_runs} run(s) skipped: {why}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
