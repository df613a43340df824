"""Where a run ran: machine, CPU, Python and solver library versions, git commit.

Recorded on every results row (the last columns of :class:`.record.RunRecord`), so runs of
different machines or commits in one table stay apart.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

#: the repository root (holds polnlos_opt/ and forward/)
REPO_ROOT = Path(__file__).resolve().parents[2]
#: libraries whose version is a column of results.csv
VERSION_PACKAGES = ("numpy", "scipy", "casadi", "nlopt", "clarabel", "emcee")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str:
    """HEAD of the repository holding the code, "" outside a git checkout."""
    try:
        out = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def run_metadata() -> dict:
    """Versions of the solver libraries, machine and git commit (same for every run)."""
    meta = {"host": platform.node(), "machine": platform.machine(), "cpu": _cpu_model(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "git_commit": git_commit()}
    for pkg in VERSION_PACKAGES:
        try:
            meta[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            meta[pkg] = ""
    return meta
