"""Memory checks before large allocations: refuse with the estimate, never a MemoryError.

:func:`available_bytes` is the machine's available memory (psutil if installed, else
``MemAvailable`` of ``/proc/meminfo``, else free pages from ``os.sysconf``).
:func:`require_memory` raises :class:`InsufficientMemoryError` (a ValueError, so the CLI
prints it as one ``error:`` line) when an estimate exceeds the available memory times
:data:`HEADROOM`.

Measuring what a step really takes (Linux): :func:`rss_bytes` is the process's resident set
now, :func:`peak_rss_bytes` its high-water mark since the last :func:`reset_peak_rss`; the
difference of a step's peak and the resident set before it is the step's peak increment,
the quantity the estimates of :mod:`polnlos_opt.problem.memory` predict.
"""

from __future__ import annotations

import os

#: an allocation is refused when it exceeds this fraction of the available memory
HEADROOM = 0.9


class InsufficientMemoryError(ValueError):
    """An allocation that would not fit in memory; the message states both numbers."""


def available_bytes() -> int | None:
    """Bytes of memory available to a new allocation, or None if the machine cannot say."""
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:
        pass
    avail = _proc_field("/proc/meminfo", "MemAvailable")
    if avail is not None:
        return avail
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    """``n`` bytes as a short human-readable string (GB = 1e9 bytes)."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} B"


def require_memory(nbytes: float, what: str, field: str, *, hint: str = "use a smaller grid",
                   error: type = InsufficientMemoryError) -> None:
    """Raise ``error`` (an :class:`InsufficientMemoryError`) naming ``field`` if ``nbytes``
    (the estimate for ``what``) exceeds :data:`HEADROOM` x the available memory."""
    avail = available_bytes()
    if avail is not None and nbytes > HEADROOM * avail:
        raise error(f"{field}: {what} would need about {format_bytes(nbytes)}, more than this "
                    f"machine's available memory ({format_bytes(avail)}); {hint}")


def _proc_field(path: str, field: str) -> int | None:
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def rss_bytes() -> int | None:
    """Resident set size of this process now, bytes (None where /proc is missing)."""
    return _proc_field("/proc/self/status", "VmRSS")


def peak_rss_bytes() -> int | None:
    """Peak resident set size of this process since start or :func:`reset_peak_rss`, bytes."""
    return _proc_field("/proc/self/status", "VmHWM")


def reset_peak_rss() -> bool:
    """Reset the peak-RSS high-water mark to the current RSS (Linux >= 4.0,
    ``/proc/self/clear_refs``); False when the system cannot."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False
