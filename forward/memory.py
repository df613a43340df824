"""Memory checks before large allocations: refuse with the estimate, never a MemoryError.

:func:`available_bytes` is the machine's available memory (psutil if installed, else
``MemAvailable`` of ``/proc/meminfo``, else free pages from ``os.sysconf``).
:func:`require_memory` raises :class:`InsufficientMemoryError` (a ValueError, so the CLI
prints it as one ``error:`` line) when an estimate exceeds the available memory times
:data:`HEADROOM`.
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
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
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
