"""JSON output shared by the command-line modules: strict JSON on a clean stdout.

* :func:`~polnlos_opt.problem.jsonsafe.json_safe` turns numpy scalars and arrays into Python
  values and NaN / infinities into ``null`` (the record's ``status`` says why a number is
  missing), so :func:`print_json` always prints standard JSON (``allow_nan=False``).
* :func:`library_output_to_stderr` points file descriptor 1 at stderr while a command works,
  so whatever a library prints (LAPACK's ``xerbla`` messages, IPOPT's banner, numba) never
  reaches stdout; :func:`print_json` writes to the saved stdout. Restored afterwards.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import sys

from ..problem.jsonsafe import json_safe

#: the real stdout while :func:`library_output_to_stderr` is active (a file object), else None
_json_stream = None


def dumps(obj, **kw) -> str:
    """Strict JSON text of ``obj`` (:func:`json_safe`: no numpy value is left, so anything
    else JSON has no type for, a path say, is its str; never NaN or Infinity)."""
    return json.dumps(json_safe(obj), default=str, allow_nan=False, **kw)


def print_json(obj) -> None:
    """Print ``obj`` as one line of strict JSON on the real stdout (also while
    :func:`library_output_to_stderr` diverts file descriptor 1)."""
    stream = _json_stream if _json_stream is not None else sys.stdout
    stream.write(dumps(obj) + "\n")
    stream.flush()


def _flush_c_stdio() -> None:
    """Flush C stdio buffers (a library's printf) into the file descriptors they point at."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def library_output_to_stderr():
    """Divert file descriptor 1 (and ``sys.stdout``) to stderr inside the block; only
    :func:`print_json` writes to the real stdout. Restored on exit, also after an error."""
    global _json_stream
    sys.stdout.flush()
    _flush_c_stdio()
    py_stdout = sys.stdout
    saved = os.dup(1)
    try:
        on_fd1 = py_stdout.fileno() == 1
    except (AttributeError, OSError, ValueError):  # a captured or replaced sys.stdout
        on_fd1 = False
    real = os.fdopen(os.dup(saved), "w", encoding="utf-8") if on_fd1 else py_stdout
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    _json_stream = real
    try:
        yield real
    finally:
        _flush_c_stdio()
        sys.stdout = py_stdout
        _json_stream = None
        real.flush()
        os.dup2(saved, 1)
        os.close(saved)
        if real is not py_stdout:
            real.close()
