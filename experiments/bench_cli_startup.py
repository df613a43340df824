"""Start-up time of ``polnlos --help`` (issue 9 goal: under 0.3 s), beside the bare Python
start-up and ``import numpy`` measured in the same run, so a loaded machine shows as such.

Each command runs ``--repeat`` times in a fresh interpreter; the median wall time is printed
with its ratio to the goal. Also lists any heavy library the parser build imports (there
should be none). Writes results/bench_cli_startup.csv.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from common import parser, write_table

GOAL_SECONDS = 0.3
HEAVY = ("clarabel", "cv2", "matplotlib", "casadi", "nlopt", "dask", "emcee", "numba", "pandas")
COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "python -c 'import numpy'": [sys.executable, "-c", "import numpy"],
    "polnlos --help": [sys.executable, "-m", "polnlos_opt.cli", "--help"],
}


def median_seconds(cmd: list, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args(argv)
    if args.quick:
        args.repeat = 3
    rows = []
    for label, cmd in COMMANDS.items():
        t = median_seconds(cmd, args.repeat)
        rows.append({"command": label, "median_seconds": t, "ratio_to_goal": t / GOAL_SECONDS})
        print(f"{label:28s} {t:.3f} s  ({t / GOAL_SECONDS:.2f} x the {GOAL_SECONDS} s goal)")
    code = ("import sys; from polnlos_opt.cli.main import build_parser; build_parser(); "
            "print(' '.join(sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout.split()
    heavy = sorted({m.split(".")[0] for m in loaded} & set(HEAVY))
    print(f"heavy libraries imported by the parser build: {heavy or 'none'}")
    write_table(rows, Path(args.out) / "bench_cli_startup.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
