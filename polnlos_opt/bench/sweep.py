"""Benchmark harness: scenario sweeps of every backend, isolated, timed, checked, resumable.

A benchmark is a TOML file (built-in ones in ``polnlos_opt/benchmarks/``)::

    name = "quick"                # required
    description = "..."
    backends = ["all"]            # registry names and "all" (top level: before [grid])
    time_limit = 10.0             # s per run, > 0: the backend's own limit; the worker is
                                  # killed (status time_limit) after time_limit + grace
    reference_time_limit = 600.0  # s for the Clarabel reference of each problem
    tier = "low"                  # or a list: low 1e-3, mid 1e-6, high 1e-9 (qpbenchmark)
    threads = 1                   # BLAS threads per worker (pinned, recorded)
    trace = true                  # iterative backends sample their path
    save_x = true                 # every run's x as x/<run_id>.npy (reconstruction grid)
    camera_noise = false          # simulate the camera instead of Gaussian noise
    frames = "exact"              # LTM frame chain (forward.ltm)
    tikhonov = "s0"               # Gamma of eq 3.13

    [grid]                        # every list non-empty; the runs are the product
    scenes = ["tiny", { scene = "thesis", label = "thesis-32", camera = { patches = [32, 32] } }]
    models = ["linear", "intensity"]
    images = ["smiley"]
    black_levels = [0.0, 0.07]
    noise_levels = [0.01]         # Gaussian noise, fraction of max(s0 of y)
    lams = [1e-4]                 # relative Tikhonov weight (problem.assemble.make_problem)
    constraints = ["exact"]
    seeds = [0, 1]                # noise seed (problems with noise 0 ignore it)

or, instead of the ``backends`` list, one table per backend (keys: name, label, tol,
max_iter, time_limit, trace, extra; and ``module`` = "file.py" or "pkg.mod", custom
backend code, accepted only with ``allow_custom_backends`` / ``--allow-custom-backends``)::

    [[backends]]
    name = "admm"
    label = "admm-tight"
    tol = 1e-9

Relative scene files are resolved against the benchmark file's folder. Every key and value
is validated by :func:`load_benchmark` before anything runs (:class:`BenchmarkError` names
the offending key).

Pipeline (:func:`run_benchmark`): the grid expands to problems (keyed by a content hash of
scene content, model, image, noise, seed, lambda, constraints) and runs (keyed by problem,
backend label and options, tier, time limit, seed). Per (scene, model) one *prepare* task
builds the LTM once (cached in ``cache/ltm``) and every problem on it, with its quadratic
form Q = A_hat^T A_hat + lam D^2, A_hat^T y, ||A||_2 and the Lipschitz constant
(``cache/problems/<key>.npz``). These are problem data, as P and q are in qpbenchmark:
computed once and not timed. Per problem one *reference* task runs Clarabel at 1e-10 (its
objective f_ref is the reference of the relative gap; only an ``optimal`` reference counts).
Then every *run* task solves the problem with one backend.

(A default-settings Clarabel run reuses the reference solve when that finished within the
run's time limit: :func:`reuses_reference`.)

Isolation: every task runs in its own worker process, forked from a forkserver that has
numpy, scipy and the problem layer preloaded (or, inside a daemonic process such as a dask
nanny worker, a ``python -m polnlos_opt.bench.sweep --worker`` subprocess). The worker starts its
own session, pins BLAS threads (environment and threadpoolctl) and reports ``started`` just
before the timed region, ``solved`` right after and ``done`` with the metrics. Scripts that
call :func:`run_benchmark` need the usual ``if __name__ == "__main__":`` guard. The parent
kills a worker that is still solving at time_limit + grace (status ``time_limit``); a worker
that dies (os._exit, a signal, a segfault) is ``crashed``, with its exit code and log tail.
Only ``solvers.run`` is timed (``seconds``; the backend's own build/solve split is kept);
metrics (:meth:`Problem.evaluate`, traces) are computed after it.

Success (qpbenchmark): the backend's status is ``optimal`` AND relative_gap <= tol AND
max_violation <= tol at the tier's tol; ``success_low/mid/high`` give all three tiers. Each
backend is asked for tol = tier tol / 10 unless its table sets ``tol`` (SCS's benchmark
checks at 10x the solver tolerance).

Tables in the output folder (CSV, one record per line, appended with one write + fsync by
the parent only, so a kill at any moment loses nothing written; a torn last line is cut on
the next start): ``results.csv`` (one row per run, with versions, machine, threads, git
commit, seed, scene hash), ``traces.csv`` (rows tagged with the run's ``attempt``; the
report keeps only attempts that have a results row), ``references.csv``. Rerunning skips
run ids already in ``results.csv``. ``--jobs N`` runs N workers at once (threads, each
waiting on one worker); ``--dask ADDRESS`` submits the same tasks to a dask.distributed scheduler
(workers must see the output folder: a shared file system).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import hashlib
import importlib
import importlib.metadata
import importlib.util
import io
import json
import math
import os
import platform
import signal
import subprocess
import sys
import threading
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import backends as solvers
from ..problem import GAP_FLOOR, Problem
from ..solvers.clarabel_solver import REFERENCE_TOL

BENCH_DIR = Path(__file__).parent / "benchmarks"
PACKAGE_ROOT = Path(__file__).resolve().parents[1]
TIERS = {"low": 1e-3, "mid": 1e-6, "high": 1e-9}
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS", "NUMBA_NUM_THREADS",
              "RAYON_NUM_THREADS")
VERSION_PACKAGES = ("numpy", "scipy", "casadi", "nlopt", "clarabel", "emcee")
STARTUP_TIMEOUT = 300.0  #: s for a worker to import, load its problem and start solving
METRICS_TIMEOUT = 600.0  #: s for a worker's metrics after the solve
PREPARE_TIME_LIMIT = 3600.0  #: s for building one LTM and its problems

_TOP_KEYS = {"name", "description", "time_limit", "reference_time_limit", "tier", "threads",
             "trace", "save_x", "camera_noise", "frames", "tikhonov", "grid", "backends"}
_GRID_KEYS = ("scenes", "models", "images", "black_levels", "noise_levels", "lams",
              "constraints", "seeds")
_BACKEND_KEYS = {"name", "label", "module", "tol", "max_iter", "time_limit", "trace", "extra"}
_SCENE_KEYS = {"scene", "label", "rho_max", "wall", "monitor", "camera", "ambient", "occluder",
               "noise"}


class BenchmarkError(ValueError):
    """An invalid benchmark description or output folder; the message names the problem."""


# --- benchmark description -----------------------------------------------------------------
@dataclass(frozen=True)
class SceneSpec:
    """A scene of the grid: a built-in name or file plus section overrides."""

    label: str
    base: str  #: built-in scene name or absolute path of a scene TOML
    overrides: dict = field(default_factory=dict)

    def resolve(self, black_level: float):
        """The validated :class:`forward.Scene` with this spec's overrides and ``black_level``."""
        import forward

        data = _drop_none(forward.load_scene(self.base).to_dict())
        for sec, changes in self.overrides.items():
            if isinstance(changes, dict):
                data[sec] = {**data.get(sec, {}), **changes}
            else:
                data[sec] = changes
        data["monitor"] = {**data["monitor"], "black_level": float(black_level)}
        return forward.scene_from_dict(data, name=data.get("name"))


@dataclass(frozen=True)
class BackendSpec:
    label: str  #: unique name in results and charts
    name: str  #: registry name (solvers.BACKENDS) or the label of a custom module
    module: str | None = None  #: custom backend module (file path or dotted name)
    tol: float | None = None  #: None: tier tol / 10
    max_iter: int = 20000
    time_limit: float | None = None  #: None: the benchmark's time_limit
    trace: bool | None = None
    extra: dict = field(default_factory=dict)

    def options(self, tier: str, bench: "Benchmark") -> dict:
        """SolverOptions fields for a run at ``tier``."""
        return {"tol": self.tol if self.tol is not None else TIERS[tier] / 10,
                "max_iter": self.max_iter,
                "time_limit": self.time_limit if self.time_limit is not None else bench.time_limit,
                "trace": self.trace if self.trace is not None else bench.trace,
                "verbose": False, "extra": dict(self.extra)}


@dataclass
class Benchmark:
    name: str
    description: str
    time_limit: float
    reference_time_limit: float
    tiers: list
    threads: int
    trace: bool
    save_x: bool
    camera_noise: bool
    frames: str
    tikhonov: str
    scenes: list
    models: list
    images: list
    black_levels: list
    noise_levels: list
    lams: list
    constraints: list
    seeds: list
    backends: list
    source: str = ""  #: the TOML text it was read from

    def n_runs(self) -> int:
        return len(expand(self)[1])


def builtin_benchmarks() -> list[str]:
    return sorted(p.stem for p in BENCH_DIR.glob("*.toml"))


def benchmark_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix != ".toml" and (BENCH_DIR / f"{p.name}.toml").exists() and not p.exists():
        return BENCH_DIR / f"{p.name}.toml"
    if not p.exists():
        raise BenchmarkError(f"benchmark: no built-in benchmark or file named {str(name_or_path)!r}; "
                             f"built-in: {builtin_benchmarks()}")
    return p


def load_benchmark(name_or_path: str | Path, *, allow_custom_backends: bool = False) -> Benchmark:
    """Read and validate a benchmark (built-in name or TOML file); nothing runs."""
    path = benchmark_path(name_or_path)
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise BenchmarkError(f"benchmark file {path}: not valid TOML ({e})") from None
    return benchmark_from_dict(data, base_dir=path.parent, source=text,
                               allow_custom_backends=allow_custom_backends)


def _number(data, key, default, *, positive=False, nonneg=False, kind=float):
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and not isinstance(v, int)):
        raise BenchmarkError(f"{key}: expected {'an integer' if kind is int else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise BenchmarkError(f"{key}: must be finite, got {v!r}")
    if positive and not v > 0:
        raise BenchmarkError(f"{key}: must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise BenchmarkError(f"{key}: must be >= 0, got {v!r}")
    return kind(v)


def _flag(data, key, default):
    v = data.get(key, default)
    if not isinstance(v, bool):
        raise BenchmarkError(f"{key}: expected true or false, got {v!r}")
    return v


def _list(grid, key):
    v = grid.get(key)
    if v is None:
        raise BenchmarkError(f"grid.{key}: missing (the grid needs every axis: {list(_GRID_KEYS)})")
    if not isinstance(v, list):
        v = [v]
    if not v:
        raise BenchmarkError(f"grid.{key}: empty list, so the grid has no runs")
    return v


def _drop_none(d):
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


def _scene_spec(entry, i: int, base_dir: Path) -> SceneSpec:
    import forward

    where = f"grid.scenes[{i}]"
    if isinstance(entry, str):
        entry = {"scene": entry}
    if not isinstance(entry, dict) or "scene" not in entry:
        raise BenchmarkError(f"{where}: expected a scene name, a file or a table with 'scene', "
                             f"got {entry!r}")
    unknown = sorted(set(entry) - _SCENE_KEYS)
    if unknown:
        raise BenchmarkError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_SCENE_KEYS)}")
    base = str(entry["scene"])
    if base.endswith(".toml"):
        p = Path(base)
        p = p if p.is_absolute() else (base_dir / p if (base_dir / p).exists() else p.resolve())
        base = str(p.resolve())
    overrides = {k: v for k, v in entry.items() if k not in ("scene", "label")}
    label = entry.get("label")
    if label is not None and not isinstance(label, str):
        raise BenchmarkError(f"{where}.label: expected a string, got {label!r}")
    spec = SceneSpec(label=label or "", base=base, overrides=overrides)
    try:
        scene = spec.resolve(forward.load_scene(base).monitor.black_level)
    except (forward.SceneError, TypeError) as e:
        raise BenchmarkError(f"{where}: {e}") from None
    if not label:
        label = scene.name if not overrides else f"{scene.name}-{scene.content_hash()[:6]}"
    return dataclasses.replace(spec, label=label)


def _backend_spec(entry, i: int, allow_custom: bool) -> list[BackendSpec]:
    where = f"backends[{i}]"
    if isinstance(entry, str):
        if entry == "all":
            return [BackendSpec(label=n, name=n) for n in solvers.BACKENDS]
        entry = {"name": entry}
    if not isinstance(entry, dict) or "name" not in entry:
        raise BenchmarkError(f"{where}: expected a backend name or a table with 'name', got {entry!r}")
    unknown = sorted(set(entry) - _BACKEND_KEYS)
    if unknown:
        raise BenchmarkError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(_BACKEND_KEYS)}")
    name = entry["name"]
    if not isinstance(name, str) or not name:
        raise BenchmarkError(f"{where}.name: expected a backend name, got {name!r}")
    module = entry.get("module")
    if module is not None:
        if not allow_custom:
            raise BenchmarkError(f"{where}.module: custom backend code ({module!r}) is allowed only "
                                 f"with allow_custom_backends (--allow-custom-backends)")
        if not isinstance(module, str):
            raise BenchmarkError(f"{where}.module: expected a file path or module name, got {module!r}")
        if module.endswith(".py"):
            if not Path(module).is_file():
                raise BenchmarkError(f"{where}.module: no file {module!r}")
            module = str(Path(module).resolve())
    elif name not in solvers.BACKENDS:
        raise BenchmarkError(f"{where}.name: unknown backend {name!r}; available: "
                             f"{sorted(solvers.BACKENDS)} or 'all'")
    label = entry.get("label", name)
    if not isinstance(label, str) or not label:
        raise BenchmarkError(f"{where}.label: expected a non-empty string, got {label!r}")
    sub = {k: entry[k] for k in ("tol", "max_iter", "time_limit") if k in entry}
    tol = _number(sub, "tol", 1.0, positive=True) if "tol" in sub else None
    max_iter = _number(sub, "max_iter", 20000, positive=True, kind=int)
    tl = _number(sub, "time_limit", 1.0, positive=True) if "time_limit" in sub else None
    trace = _flag(entry, "trace", True) if "trace" in entry else None
    extra = entry.get("extra", {})
    if not isinstance(extra, dict):
        raise BenchmarkError(f"{where}.extra: expected a table, got {extra!r}")
    return [BackendSpec(label=label, name=name, module=module, tol=tol, max_iter=max_iter,
                        time_limit=tl, trace=trace, extra=extra)]


def benchmark_from_dict(data: dict, *, base_dir: Path = Path("."), source: str = "",
                        allow_custom_backends: bool = False) -> Benchmark:
    """Validate a parsed benchmark mapping (see the module docstring for the schema)."""
    import forward
    from forward.images import IMAGE_NAMES

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise BenchmarkError(f"benchmark: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
    name = data.get("name")
    if not isinstance(name, str) or not name or "/" in name:
        raise BenchmarkError(f"name: expected a non-empty string without '/', got {name!r}")
    time_limit = _number(data, "time_limit", 60.0, positive=True)
    ref_limit = _number(data, "reference_time_limit", 600.0, positive=True)
    threads = _number(data, "threads", 1, positive=True, kind=int)
    tiers = data.get("tier", "low")
    tiers = tiers if isinstance(tiers, list) else [tiers]
    if not tiers or any(t not in TIERS for t in tiers):
        raise BenchmarkError(f"tier: each must be one of {list(TIERS)}, got {data.get('tier')!r}")
    frames = data.get("frames", "exact")
    if frames not in ("exact", "thesis"):
        raise BenchmarkError(f"frames: must be 'exact' or 'thesis', got {frames!r}")
    tikhonov = data.get("tikhonov", "s0")
    if tikhonov not in ("s0", "identity"):
        raise BenchmarkError(f"tikhonov: must be 's0' or 'identity', got {tikhonov!r}")
    grid = data.get("grid")
    if not isinstance(grid, dict):
        raise BenchmarkError("grid: missing [grid] table")
    unknown = sorted(set(grid) - set(_GRID_KEYS))
    if "backends" in unknown:
        raise BenchmarkError("grid.backends: 'backends' is a top-level key; write it before the "
                             "[grid] table (in TOML every key after [grid] belongs to it)")
    if unknown:
        raise BenchmarkError(f"grid: unknown key(s) {unknown}; allowed: {list(_GRID_KEYS)}")
    scenes = [_scene_spec(e, i, Path(base_dir)) for i, e in enumerate(_list(grid, "scenes"))]
    labels = [s.label for s in scenes]
    if len(set(labels)) != len(labels):
        raise BenchmarkError(f"grid.scenes: labels must be unique, got {labels}")
    models = _list(grid, "models")
    for m in models:
        if m not in forward.MODELS:
            raise BenchmarkError(f"grid.models: unknown model {m!r}; valid: {list(forward.MODELS)}")
    images = _list(grid, "images")
    for im in images:
        if im not in IMAGE_NAMES:
            raise BenchmarkError(f"grid.images: unknown image {im!r}; valid: {list(IMAGE_NAMES)}")
    bls = [_number({"grid.black_levels": b}, "grid.black_levels", 0, nonneg=True)
           for b in _list(grid, "black_levels")]
    if any(b >= 1 for b in bls):
        raise BenchmarkError(f"grid.black_levels: each must be in [0, 1), got {bls}")
    noise = [_number({"grid.noise_levels": v}, "grid.noise_levels", 0, nonneg=True)
             for v in _list(grid, "noise_levels")]
    lams = [_number({"grid.lams": v}, "grid.lams", 0, nonneg=True) for v in _list(grid, "lams")]
    cons = _list(grid, "constraints")
    for c in cons:
        if c not in ("exact", "thesis"):
            raise BenchmarkError(f"grid.constraints: must be 'exact' or 'thesis', got {c!r}")
    seeds = [_number({"grid.seeds": s}, "grid.seeds", 0, nonneg=True, kind=int)
             for s in _list(grid, "seeds")]
    raw = data.get("backends")
    if raw is None:
        raise BenchmarkError("backends: missing (a list of backend names, 'all', or tables)")
    raw = raw if isinstance(raw, list) else [raw]
    if not raw:
        raise BenchmarkError("backends: empty list, so the grid has no runs")
    backends = [b for i, e in enumerate(raw) for b in _backend_spec(e, i, allow_custom_backends)]
    blabels = [b.label for b in backends]
    dup = sorted({x for x in blabels if blabels.count(x) > 1})
    if dup:
        raise BenchmarkError(f"backends: labels must be unique, repeated: {dup} (set 'label')")
    for ax, vals in (("models", models), ("images", images), ("black_levels", bls),
                     ("noise_levels", noise), ("lams", lams), ("constraints", cons), ("seeds", seeds)):
        if len(set(vals)) != len(vals):
            raise BenchmarkError(f"grid.{ax}: repeated values {vals}")
    return Benchmark(name=name, description=str(data.get("description", "")), time_limit=time_limit,
                     reference_time_limit=ref_limit, tiers=tiers, threads=threads,
                     trace=_flag(data, "trace", True), save_x=_flag(data, "save_x", True),
                     camera_noise=_flag(data, "camera_noise", False), frames=frames,
                     tikhonov=tikhonov, scenes=scenes, models=models, images=images,
                     black_levels=bls, noise_levels=noise, lams=lams, constraints=cons,
                     seeds=seeds, backends=backends, source=source)


# --- grid expansion ------------------------------------------------------------------------
def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ProblemSpec:
    key: str
    ltm_key: str
    scene: SceneSpec
    scene_hash: str
    model: str
    image: str
    black_level: float
    noise: float
    seed: int  #: noise seed (0 when the problem has no random noise)
    lam: float
    constraints: str
    camera_noise: bool
    frames: str
    tikhonov: str

    @property
    def scenario(self) -> str:
        """Everything but the seed: runs of one scenario differ only by their noise draw."""
        return (f"{self.scene.label}|{self.model}|bl={self.black_level:g}|noise={self.noise:g}"
                f"|lam={self.lam:g}|{self.constraints}|{self.image}")

    def task_fields(self) -> dict:
        return {"key": self.key, "model": self.model, "image": self.image, "noise": self.noise,
                "seed": self.seed, "lam": self.lam, "constraints": self.constraints,
                "camera_noise": self.camera_noise, "frames": self.frames, "tikhonov": self.tikhonov,
                "black_level": self.black_level}


@dataclass(frozen=True)
class RunSpec:
    run_id: str
    problem: ProblemSpec
    backend: BackendSpec
    tier: str
    seed: int
    options: dict


def expand(bench: Benchmark) -> tuple[dict, list]:
    """(problems by key, runs) of the grid, in a deterministic order."""
    problems, runs = {}, []
    scene_hash = {}
    for sc in bench.scenes:
        for bl in bench.black_levels:
            scene_hash[sc.label, bl] = sc.resolve(bl).content_hash()
    for sc in bench.scenes:
        for model in bench.models:
            for bl in bench.black_levels:
                h = scene_hash[sc.label, bl]
                ltm_key = _hash({"scene": h, "model": model, "frames": bench.frames})
                for image in bench.images:
                    for noise in bench.noise_levels:
                        for lam in bench.lams:
                            for cons in bench.constraints:
                                for seed in bench.seeds:
                                    random = noise > 0 or bench.camera_noise
                                    pseed = seed if random else 0
                                    fields = {"scene": h, "model": model, "image": image,
                                              "noise": noise, "seed": pseed, "lam": lam,
                                              "constraints": cons, "camera_noise": bench.camera_noise,
                                              "frames": bench.frames, "tikhonov": bench.tikhonov}
                                    key = _hash(fields)
                                    ps = problems.setdefault(key, ProblemSpec(
                                        key=key, ltm_key=ltm_key, scene=sc, scene_hash=h,
                                        model=model, image=image, black_level=bl, noise=noise,
                                        seed=pseed, lam=lam, constraints=cons,
                                        camera_noise=bench.camera_noise, frames=bench.frames,
                                        tikhonov=bench.tikhonov))
                                    for tier in bench.tiers:
                                        for b in bench.backends:
                                            opts = b.options(tier, bench)
                                            rid = _hash({"problem": key, "backend": b.label,
                                                         "name": b.name, "module": b.module,
                                                         "options": opts, "tier": tier,
                                                         "seed": seed})
                                            runs.append(RunSpec(run_id=rid, problem=ps, backend=b,
                                                                tier=tier, seed=seed, options=opts))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise BenchmarkError("grid: two runs are identical (repeated grid values?)")
    return problems, runs


# --- results tables --------------------------------------------------------------------------
RESULT_COLUMNS = [
    "run_id", "attempt", "benchmark", "scenario", "problem_key", "scene", "scene_hash", "model",
    "image", "black_level", "noise", "lam", "constraints", "seed", "n", "m", "n_components",
    "image_rows", "image_cols", "backend", "backend_name", "options", "tier", "tier_tol",
    "time_limit", "status", "message", "killed", "exit_code", "reused_reference", "iterations",
    "seconds",
    "build_seconds", "solve_seconds", "objective", "f_ref", "reference_status", "relative_gap",
    "max_violation", "optimality", "relative_error", "psnr", "success", "success_low",
    "success_mid", "success_high", "trace_points", "x_path", "blas_threads", "blas", "threads",
    "worker_pid", "started_at", "host", "machine", "cpu", "cpu_count", "python", "numpy",
    "scipy", "casadi", "nlopt", "clarabel", "emcee", "git_commit"]
TRACE_COLUMNS = ["run_id", "attempt", "backend", "problem_key", "k", "seconds", "objective",
                 "max_violation", "relative_gap", "relative_error"]
REFERENCE_COLUMNS = ["problem_key", "scenario", "status", "objective", "seconds", "max_violation",
                     "optimality", "iterations", "message", "x_path", "finished_at"]


class Table:
    """An append-only CSV table: one record per line, each append one write + fsync."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = Path(path)
        self.columns = columns

    def repair(self) -> None:
        """Create with a header, or cut a torn last line (a write cut short by a kill)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.path.exists() or self.path.stat().st_size == 0:
            self._write(self._format([self.columns]))
            return
        data = self.path.read_bytes()
        header = data.split(b"\n", 1)[0].decode()
        if next(csv.reader([header])) != self.columns:
            raise BenchmarkError(f"{self.path}: written with other columns (another version of the "
                                 f"harness); use a new output folder")
        if not data.endswith(b"\n"):
            with open(self.path, "r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)

    def _format(self, rows) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        return buf.getvalue().encode()

    def _write(self, data: bytes) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)

    def append(self, records: list[dict]) -> None:
        if records:
            self._write(self._format([[_cell(r.get(c)) for c in self.columns] for r in records]))

    def read(self) -> list[dict]:
        """Every complete record (a torn last line is skipped)."""
        if not self.path.exists():
            return []
        text = self.path.read_text()
        if not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
        rows = list(csv.DictReader(io.StringIO(text)))
        return [r for r in rows if None not in r and len(r) == len(self.columns)]


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (dict, list)):
        return json.dumps(v, sort_keys=True, default=str)
    return " | ".join(str(v).splitlines())


def tables(out: Path) -> dict:
    out = Path(out)
    return {"results": Table(out / "results.csv", RESULT_COLUMNS),
            "traces": Table(out / "traces.csv", TRACE_COLUMNS),
            "references": Table(out / "references.csv", REFERENCE_COLUMNS)}


# --- environment metadata -----------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(PACKAGE_ROOT), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def run_metadata() -> dict:
    """Versions of the solver libraries, machine and git commit (same for every run)."""
    meta = {"host": platform.node(), "machine": platform.machine(), "cpu": _cpu_model(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "git_commit": _git_commit()}
    for pkg in VERSION_PACKAGES:
        try:
            meta[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            meta[pkg] = ""
    return meta


# --- problem cache -------------------------------------------------------------------------
def save_cached_problem(p: Problem, path: Path) -> dict:
    """Write p with its precomputed quadratic form (see module docstring) atomically."""
    from ..problem.io import problem_arrays

    sc = p.scaled
    arrays = problem_arrays(p)
    arrays.update(gram=sc.gram, Aty=sc.Aty, a_norm=np.float64(p.a_norm),
                  lipschitz=np.float64(sc.lipschitz))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)
    return problem_info(path)


def load_cached_problem(path: Path) -> Problem:
    """The problem of ``path`` with Q, A^T y, ||A||_2 and L already in its caches."""
    from ..problem.io import load_problem

    p = load_problem(path)
    with np.load(path, allow_pickle=False) as z:
        p.__dict__["a_norm"] = float(z["a_norm"])
        sc = p.scaled
        sc.__dict__["gram"] = z["gram"]
        sc.__dict__["Aty"] = z["Aty"]
        sc.__dict__["lipschitz"] = float(z["lipschitz"])
    return p


def problem_info(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        shape = z["image_shape"].tolist() if "image_shape" in z.files else []
        A_shape = z["A"].shape if "A" in z.files else tuple(z["A_shape"].tolist())
        return {"n": int(A_shape[1]), "m": int(A_shape[0]), "n_components": int(z["n_components"]),
                "image_rows": int(shape[0]) if shape else 0,
                "image_cols": int(shape[1]) if len(shape) > 1 else 0}


def gap_from_objective(f: float, f_ref, yty: float) -> float:
    """Problem.relative_gap given f(x) instead of x (the same formula, for trace samples)."""
    if f_ref is None or not math.isfinite(f_ref) or not math.isfinite(f):
        return float("nan")
    return (f - f_ref) / max(abs(f_ref), GAP_FLOOR * yty, np.finfo(float).tiny)


def success_flags(status: str, gap, violation) -> dict:
    """qpbenchmark's rule at every tier: claimed optimal AND gap and violation within tol."""
    ok = status == "optimal" and gap is not None and violation is not None and \
        math.isfinite(gap) and math.isfinite(violation)
    return {t: bool(ok and gap <= tol and violation <= tol) for t, tol in TIERS.items()}


# --- worker side ---------------------------------------------------------------------------
def _pin_threads(n: int) -> tuple[int, str]:
    """Limit BLAS/OpenMP pools to n threads; (max threads seen, "lib:threads ...")."""
    from threadpoolctl import threadpool_info, threadpool_limits

    threadpool_limits(n)
    info = threadpool_info()
    desc = " ".join(f"{i.get('internal_api')}:{i.get('num_threads')}" for i in info)
    return max([int(i.get("num_threads", 0)) for i in info] or [0]), desc


def _register_custom(label: str, module: str) -> None:
    if module.endswith(".py"):
        modname = f"polnlos_bench_custom_{hashlib.sha1(module.encode()).hexdigest()[:10]}"
        if modname not in sys.modules:
            spec = importlib.util.spec_from_file_location(modname, module)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[modname] = mod
            spec.loader.exec_module(mod)
        module = modname
    solvers.register(label, module)


def _worker_prepare(task: dict, send) -> dict:
    """Build (or load) the LTM once and every listed problem on it."""
    import forward
    from ..problem.assemble import make_problem

    send({"event": "started"})
    spec = SceneSpec(**task["scene"])
    ltm_path = Path(task["ltm_path"])
    out = {"problems": {}, "errors": {}}
    ltm = None
    for pt in task["problems"]:
        try:
            scene = spec.resolve(pt["black_level"])
            if scene.content_hash() != pt["scene_hash"]:
                raise BenchmarkError(f"scene {spec.label}: content changed since the sweep started")
            if ltm is None:
                ltm = _load_or_build_ltm(scene, pt["model"], pt["frames"], ltm_path)
            p = make_problem(scene, pt["model"], image=pt["image"], noise=pt["noise"],
                             camera_noise=pt["camera_noise"], seed=pt["seed"], lam=pt["lam"],
                             constraints=pt["constraints"], tikhonov=pt["tikhonov"],
                             frames=pt["frames"], ltm=ltm)
            out["problems"][pt["key"]] = save_cached_problem(p, Path(pt["path"]))
        except (forward.SceneError, ValueError, MemoryError) as e:
            out["errors"][pt["key"]] = f"{type(e).__name__}: {e}"
    return out


def _load_or_build_ltm(scene, model: str, frames: str, path: Path):
    import forward

    n_in, n_out = forward.model_shape(scene, model)
    if path.exists():
        with np.load(path, allow_pickle=False) as z:
            if str(z["scene_hash"]) == scene.content_hash():
                return forward.LTM(matrix=z["matrix"], model=model, n_in=n_in, n_out=n_out,
                                   n_patches=scene.camera.n_patches, n_pixels=scene.monitor.n_pixels,
                                   frames=frames, offset=z["offset"], build_seconds=0.0,
                                   scene_hash=scene.content_hash())
    ltm = forward.build_ltm(scene, model, frames=frames)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, matrix=ltm.dense(), offset=ltm.offset, scene_hash=np.str_(ltm.scene_hash))
    os.replace(tmp, path)
    return ltm


def _worker_solve(task: dict, send) -> dict:
    """One timed solve (a run, or the reference), then its metrics outside the timed region."""
    problem = load_cached_problem(Path(task["problem_path"]))
    try:
        if task.get("module"):
            _register_custom(task["backend_name"], task["module"])
        solvers.backend_module(task["backend_name"])
    except Exception as e:  # an unfinished or broken backend is a recorded status
        send({"event": "started"})
        return {"status": "failed", "message": f"backend import failed: {type(e).__name__}: {e}",
                "seconds": 0.0}
    options = solvers.SolverOptions(**task["options"])
    send({"event": "started"})
    t0 = time.perf_counter()
    res = solvers.run(problem, task["backend_name"], options)
    seconds = time.perf_counter() - t0
    send({"event": "solved", "seconds": seconds})
    f_ref = task.get("f_ref")
    out = {"status": res.status, "message": res.message, "iterations": int(res.iterations),
           "seconds": seconds, "build_seconds": float(res.build_seconds),
           "solve_seconds": float(res.solve_seconds)}
    if np.all(np.isfinite(res.x)):
        ev = problem.evaluate(res.x, f_ref)
        out.update(objective=ev["objective"], max_violation=ev["max_violation"],
                   optimality=ev["optimality"], relative_error=ev["relative_error"],
                   psnr=ev["psnr"],
                   relative_gap=ev["relative_gap"] if ev["relative_gap"] is not None else float("nan"))
        if task.get("x_path"):
            xp = Path(task["x_path"])
            xp.parent.mkdir(parents=True, exist_ok=True)
            tmp = xp.with_name(xp.name + f".{os.getpid()}.tmp.npy")
            np.save(tmp, res.x)
            os.replace(tmp, xp)
            out["x_path"] = str(xp)
    yty = float(problem.y @ problem.y)
    out["yty"] = yty
    out["trace"] = [{"k": k, "seconds": float(s[0]), "objective": float(s[1]),
                     "max_violation": float(s[2]),
                     "relative_gap": gap_from_objective(float(s[1]), f_ref, yty),
                     "relative_error": float(s[3]) if len(s) > 3 else float("nan")}
                    for k, s in enumerate(res.trace or [])]
    return out


def _parent_watchdog(parent: int) -> None:
    """Exit when the parent dies (a SIGKILLed runner leaves no orphan solver running long)."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(70)


def _worker_body(task: dict, conn) -> None:
    """Everything a worker does: own session, log, pinned threads, the task, ``done``."""
    try:
        os.setsid()
    except OSError:
        pass  # already a session leader (subprocess isolation)
    log = os.open(task["log_path"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    for k in THREAD_ENV:
        os.environ[k] = str(task.get("threads", 1))

    def send(msg):
        conn.send_bytes(json.dumps(msg, default=float).encode())

    threading.Thread(target=_parent_watchdog, args=(os.getppid(),), daemon=True).start()
    threads, blas = _pin_threads(int(task.get("threads", 1)))
    try:
        out = _worker_prepare(task, send) if task["kind"] == "prepare" else _worker_solve(task, send)
    except Exception as e:  # harness trouble inside the worker: reported, never a hang
        out = {"status": "failed", "message": f"worker error: {type(e).__name__}: {e}"}
    out.update(blas_threads=threads, blas=blas, worker_pid=os.getpid())
    send({"event": "done", "result": out})
    conn.close()
    sys.stdout.flush()
    sys.stderr.flush()


def worker_main(fd: int) -> int:
    """Entry of ``python -m polnlos_opt.bench.sweep --worker FD``: task JSON on stdin, events on FD."""
    from multiprocessing.connection import Connection

    task = json.loads(sys.stdin.read())
    _worker_body(task, Connection(fd, readable=False))
    return 0


# --- parent side: one isolated task ----------------------------------------------------------
_LIVE: set = set()
_LIVE_LOCK = threading.Lock()
_FORKSERVER_PRELOAD = ["numpy", "scipy.sparse", "scipy.linalg", "threadpoolctl",
                       "polnlos_opt.problem.io", "polnlos_opt.solvers", "polnlos_opt.bench.sweep"]
_CONTEXT = {}


def _forkserver_context():
    """A forkserver with numpy/scipy and the problem layer preloaded: a run starts in ms."""
    import multiprocessing as mp

    if "ctx" not in _CONTEXT:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_FORKSERVER_PRELOAD)
        _CONTEXT["ctx"] = ctx
    return _CONTEXT["ctx"]


def default_isolation() -> str:
    """``forkserver``, or ``subprocess`` inside a daemonic process (e.g. a dask nanny worker),
    which multiprocessing forbids to have children."""
    import multiprocessing as mp

    return "subprocess" if mp.current_process().daemon else "forkserver"


class _Worker:
    """A started worker process (either isolation) and the reading end of its events."""

    def __init__(self, task: dict, isolation: str):
        Path(task["log_path"]).parent.mkdir(parents=True, exist_ok=True)
        open(task["log_path"], "wb").close()
        if isolation == "forkserver":
            ctx = _forkserver_context()
            self.conn, w = ctx.Pipe(duplex=False)
            self.proc = ctx.Process(target=_worker_body, args=(task, w), daemon=False)
            self.proc.start()
            w.close()
        elif isolation == "subprocess":
            from multiprocessing.connection import Connection

            r, w = os.pipe()
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_ROOT)] + (
                [env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
            for k in THREAD_ENV:
                env[k] = str(task.get("threads", 1))
            with open(task["log_path"], "ab") as log:
                self.proc = subprocess.Popen(
                    [sys.executable, "-m", "polnlos_opt.bench.sweep", "--worker", str(w)],
                    stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, pass_fds=(w,),
                    env=env, start_new_session=True, cwd=str(PACKAGE_ROOT))
            os.close(w)
            self.conn = Connection(r, writable=False)
            try:
                self.proc.stdin.write(json.dumps(task).encode())
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        else:
            raise ValueError(f"isolation: must be 'forkserver' or 'subprocess', got {isolation!r}")
        self.pid = self.proc.pid

    def kill(self) -> None:
        for kill in (lambda: os.killpg(self.pid, signal.SIGKILL),
                     lambda: os.kill(self.pid, signal.SIGKILL)):
            try:
                kill()
            except (ProcessLookupError, PermissionError):
                pass
        self.wait(None)

    def wait(self, timeout) -> int | None:
        if isinstance(self.proc, subprocess.Popen):
            try:
                return self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                return None
        self.proc.join(timeout)
        return self.proc.exitcode


def kill_live_workers() -> None:
    with _LIVE_LOCK:
        workers = list(_LIVE)
    for w in workers:
        w.kill()


def _log_tail(path: Path, n: int = 5) -> str:
    try:
        lines = Path(path).read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(lines[-n:])[-600:]


def _exit_description(code) -> str:
    if code is None:
        return "no exit code"
    if code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def execute_task(task: dict, isolation: str | None = None) -> dict:
    """Run ``task`` in a fresh worker process with hard deadlines; never raises for it.

    Returns the worker's result dict, or a record with status ``time_limit`` (killed while
    solving past ``task["hard_limit"]`` s), ``crashed`` (died) or ``failed`` (no progress
    during startup or metrics).
    """
    worker = _Worker(task, isolation or default_isolation())
    with _LIVE_LOCK:
        _LIVE.add(worker)
    t_solve = time.monotonic()
    phase, deadline, killed = "starting", t_solve + STARTUP_TIMEOUT, False
    solved_seconds, result = None, None
    try:
        while result is None:
            timeout = deadline - time.monotonic()
            if timeout <= 0:
                killed = True
                worker.kill()
                break
            try:
                if not worker.conn.poll(timeout):
                    continue
                msg = json.loads(worker.conn.recv_bytes())
            except (EOFError, OSError):
                break
            if msg["event"] == "started":
                phase, deadline = "solving", time.monotonic() + task["hard_limit"]
                t_solve = time.monotonic()
            elif msg["event"] == "solved":
                phase, deadline = "metrics", time.monotonic() + METRICS_TIMEOUT
                solved_seconds = msg["seconds"]
            elif msg["event"] == "done":
                result = msg["result"]
        code = worker.wait(30)
        if code is None:
            worker.kill()
            code = worker.wait(None)
    finally:
        worker.conn.close()
        with _LIVE_LOCK:
            _LIVE.discard(worker)
    tail = _log_tail(task["log_path"])
    if not tail:
        Path(task["log_path"]).unlink(missing_ok=True)
    if result is not None:
        result.update(killed=False, exit_code=code)
        return result
    if killed and phase == "solving":
        return {"status": "time_limit", "killed": True, "exit_code": code,
                "seconds": time.monotonic() - t_solve,
                "message": f"killed by the harness after {task['hard_limit']:.3g} s "
                           f"(time limit {task.get('time_limit', 0):g} s + grace)"}
    if killed:
        return {"status": "failed", "killed": True, "exit_code": code,
                "seconds": solved_seconds if solved_seconds is not None else float("nan"),
                "message": f"worker killed: no progress during {phase} | {tail}"}
    return {"status": "crashed", "killed": False, "exit_code": code,
            "seconds": (solved_seconds if solved_seconds is not None else
                        time.monotonic() - t_solve if phase == "solving" else float("nan")),
            "message": f"worker died during {phase} ({_exit_description(code)}) | {tail}"}


def hard_limit(time_limit: float) -> float:
    """Seconds after ``started`` at which a solving worker is killed: the limit plus grace."""
    return time_limit + max(2.0, 0.25 * time_limit)


# --- executors -------------------------------------------------------------------------------
class LocalExecutor:
    """``jobs`` threads, each waiting on one worker subprocess at a time."""

    def __init__(self, jobs: int):
        self.pool = cf.ThreadPoolExecutor(max_workers=jobs)
        self.jobs = jobs

    def submit(self, task):
        return self.pool.submit(execute_task, task)

    def wait(self, futures):
        done, pending = cf.wait(futures, timeout=1.0, return_when=cf.FIRST_COMPLETED)
        return done, pending

    def close(self, cancel=False):
        self.pool.shutdown(wait=not cancel, cancel_futures=cancel)


class DaskExecutor:
    """The same tasks on a dask.distributed scheduler (each task's worker spawns the subprocess)."""

    def __init__(self, address: str):
        from distributed import Client

        try:
            self.client = Client(address, timeout=30)
        except (OSError, TimeoutError) as e:
            raise BenchmarkError(f"--dask: cannot connect to scheduler {address!r} ({e})") from None
        self.jobs = max(1, sum(self.client.nthreads().values()))

    def submit(self, task):
        return self.client.submit(execute_task, task, pure=False,
                                  key=f"{task['kind']}-{task['id']}-{uuid.uuid4().hex[:8]}")

    def wait(self, futures):
        from distributed import wait

        try:
            res = wait(list(futures), timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return set(), set(futures)
        return set(res.done), set(res.not_done)

    def close(self, cancel=False):
        self.client.close()


# --- the sweep -------------------------------------------------------------------------------
@dataclass
class SweepSummary:
    out: Path
    total: int
    skipped: int  #: already in results.csv
    done: int  #: written by this call
    failures: int  #: of those, not successful at their tier
    problem_errors: dict  #: problem key -> why it could not be built
    seconds: float

    def line(self) -> str:
        return (f"{self.done} runs written ({self.failures} not successful), {self.skipped} already "
                f"done, {len(self.problem_errors)} problem(s) not built, {self.seconds:.1f} s -> "
                f"{self.out}")


def _check_out_dir(out: Path, bench: Benchmark) -> None:
    out.mkdir(parents=True, exist_ok=True)
    meta = out / "benchmark.json"
    if meta.exists():
        prev = json.loads(meta.read_text())
        if prev.get("name") != bench.name:
            raise BenchmarkError(f"--out {out}: holds results of benchmark {prev.get('name')!r}, "
                                 f"not {bench.name!r}; use another folder")
    tmp = out / "benchmark.json.tmp"
    problems, _ = expand(bench)
    tmp.write_text(json.dumps({"name": bench.name, "description": bench.description,
                               "time_limit": bench.time_limit, "tiers": bench.tiers,
                               "threads": bench.threads,
                               "backends": [b.label for b in bench.backends],
                               "scenarios": list(dict.fromkeys(p.scenario for p in problems.values()))},
                              indent=1))
    os.replace(tmp, meta)
    (out / "benchmark.toml").write_text(bench.source)


def _lock_out_dir(out: Path) -> int:
    """An exclusive lock on ``out`` for one sweep (released by the kernel if killed)."""
    import fcntl

    fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise BenchmarkError(f"--out {out}: another sweep is writing to this folder") from None
    return fd


def run_benchmark(bench: Benchmark, out: str | Path, *, jobs: int | None = None,
                  dask: str | None = None, timing_mode: bool = False,
                  quiet: bool = False) -> SweepSummary:
    """Run (or resume) the sweep into ``out``; see the module docstring."""
    from tqdm import tqdm

    import multiprocessing as mp

    if mp.parent_process() is not None:
        raise BenchmarkError("run_benchmark: called while a worker process starts (the caller's "
                             "script re-ran on import); guard it with if __name__ == '__main__':")
    t_begin = time.monotonic()
    out = Path(out).resolve()
    problems, runs = expand(bench)
    _check_out_dir(out, bench)
    lock = _lock_out_dir(out)
    tbl = tables(out)
    for t in tbl.values():
        t.repair()
    finished = {r["run_id"] for r in tbl["results"].read()}
    refs = {r["problem_key"]: r for r in tbl["references"].read()}
    todo = [r for r in runs if r.run_id not in finished]
    meta = run_metadata()
    if timing_mode:
        jobs, threads = 1, 1
    else:
        threads = bench.threads
    if jobs is not None and jobs < 1:
        raise BenchmarkError(f"--jobs: must be >= 1, got {jobs}")
    executor = DaskExecutor(dask) if dask else LocalExecutor(jobs or os.cpu_count() or 1)

    ppath = {k: out / "cache" / "problems" / f"{k}.npz" for k in problems}
    needed = {r.problem.key for r in todo}
    info = {k: problem_info(ppath[k]) for k in needed if ppath[k].exists()}
    runs_of = {}
    for r in todo:
        runs_of.setdefault(r.problem.key, []).append(r)
    errors, pending, ready = {}, {}, set()
    n_done = n_fail = 0
    bar = tqdm(total=len(todo), unit="run", disable=quiet, desc=f"bench {bench.name}",
               smoothing=0.05)

    def submit(task, run=None):
        task.setdefault("threads", threads)
        pending[executor.submit(task)] = (task, run)

    def submit_reference(key):
        ps = problems[key]
        submit({"kind": "reference", "id": key, "problem_path": str(ppath[key]),
                "backend_name": "clarabel", "module": None,
                "options": REFERENCE_OPTIONS | {"time_limit": bench.reference_time_limit},
                "time_limit": bench.reference_time_limit,
                "hard_limit": hard_limit(bench.reference_time_limit),
                "x_path": str(out / "cache" / "references" / f"{key}.npy"),
                "log_path": str(out / "logs" / f"ref-{key}.log"), "scenario": ps.scenario})

    def submit_runs(key):
        nonlocal n_done, n_fail
        ref = refs[key]
        f_ref = float(ref["objective"]) if ref["status"] == "optimal" and ref["objective"] else None
        ref_json = out / "cache" / "references" / f"{key}.json"
        full_ref = json.loads(ref_json.read_text()) if ref_json.exists() else None
        for r in runs_of.get(key, []):
            if reuses_reference(r, full_ref):
                ok = _record_run(tbl, r, _reused(full_ref, f_ref, out), ref, info[key], bench,
                                 meta, threads)
                n_done += 1
                n_fail += not ok
                bar.update(1)
                continue
            submit({"kind": "run", "id": r.run_id, "problem_path": str(ppath[key]),
                    "backend_name": r.backend.label if r.backend.module else r.backend.name,
                    "module": r.backend.module, "options": r.options, "f_ref": f_ref,
                    "time_limit": r.options["time_limit"],
                    "hard_limit": hard_limit(r.options["time_limit"]),
                    "x_path": str(out / "x" / f"{r.run_id}.npy") if bench.save_x else None,
                    "log_path": str(out / "logs" / f"{r.run_id}.log")}, r)

    def problem_ready(key):
        ready.add(key)
        bar.set_description_str(f"bench {bench.name} (problems {len(ready)}/{len(needed)})")
        if key in refs:
            submit_runs(key)
        else:
            submit_reference(key)

    groups = {}
    for key in sorted(needed):
        if key in info:
            problem_ready(key)
        else:
            groups.setdefault(problems[key].ltm_key, []).append(problems[key])
    for ltm_key, group in groups.items():
        sc = group[0].scene
        submit({"kind": "prepare", "id": ltm_key,
                "scene": {"label": sc.label, "base": sc.base, "overrides": sc.overrides},
                "ltm_path": str(out / "cache" / "ltm" / f"{ltm_key}.npz"),
                "problems": [{**ps.task_fields(), "scene_hash": ps.scene_hash,
                              "path": str(ppath[ps.key])} for ps in group],
                "hard_limit": PREPARE_TIME_LIMIT, "time_limit": PREPARE_TIME_LIMIT,
                "log_path": str(out / "logs" / f"prepare-{ltm_key}.log"),
                "threads": max(1, (os.cpu_count() or 1) // executor.jobs)})

    def fail_problem(key, why):
        errors[key] = why
        bar.update(len(runs_of.get(key, [])))

    try:
        while pending:
            done, _ = executor.wait(set(pending))
            for fut in done:
                task, run = pending.pop(fut)
                try:
                    res = fut.result()
                except Exception as e:  # a harness bug or a lost dask worker: recorded, go on
                    res = {"status": "failed", "killed": False,
                           "message": f"harness: {type(e).__name__}: {e}"}
                if task["kind"] == "prepare":
                    for ps in task["problems"]:
                        k = ps["key"]
                        if k in res.get("problems", {}):
                            info[k] = res["problems"][k]
                            problem_ready(k)
                        else:
                            fail_problem(k, res.get("errors", {}).get(k) or res.get("message", "?"))
                elif task["kind"] == "reference":
                    rec = {"problem_key": task["id"], "scenario": task["scenario"],
                           "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                           **{c: res.get(c) for c in REFERENCE_COLUMNS
                              if c not in ("problem_key", "scenario", "finished_at")}}
                    _atomic_write(out / "cache" / "references" / f"{task['id']}.json",
                                  json.dumps(res, default=float))
                    tbl["references"].append([rec])
                    refs[task["id"]] = {c: _cell(rec.get(c)) for c in REFERENCE_COLUMNS}
                    submit_runs(task["id"])
                else:
                    ok = _record_run(tbl, run, res, refs[run.problem.key], info[run.problem.key],
                                     bench, meta, threads)
                    n_done += 1
                    n_fail += not ok
                    bar.update(1)
                    bar.set_postfix(failures=n_fail, refresh=False)
    except KeyboardInterrupt:
        executor.close(cancel=True)
        kill_live_workers()
        raise
    finally:
        bar.close()
    executor.close()
    os.close(lock)
    return SweepSummary(out=out, total=len(runs), skipped=len(runs) - len(todo), done=n_done,
                        failures=n_fail, problem_errors=errors, seconds=time.monotonic() - t_begin)


REFERENCE_OPTIONS = {"tol": REFERENCE_TOL, "max_iter": 20000, "trace": True, "verbose": False,
                     "extra": {}}  #: the reference solve's SolverOptions (time limit apart)


def reuses_reference(r: RunSpec, ref: dict | None) -> bool:
    """A default-settings Clarabel run is the reference solve itself when that finished within
    the run's time limit: the solver sees the same settings (Clarabel's tolerance is
    min(REFERENCE_TOL, tol) and its iteration cap is below both max_iter), so it is not
    solved twice."""
    o = r.options
    return (ref is not None and r.backend.name == "clarabel" and r.backend.module is None
            and not o["extra"] and o["trace"] == REFERENCE_OPTIONS["trace"]
            and o["max_iter"] >= REFERENCE_OPTIONS["max_iter"] and o["tol"] >= REFERENCE_TOL
            and not ref.get("killed") and ref.get("status") in ("optimal", "failed", "max_iter")
            and math.isfinite(_float(ref.get("seconds"))) and ref["seconds"] <= o["time_limit"])


def _reused(ref: dict, f_ref, out: Path) -> dict:
    """The reference's result as a run's result (gaps against the reference itself)."""
    res = dict(ref)
    yty = _float(ref.get("yty"))
    res["relative_gap"] = gap_from_objective(_float(ref.get("objective")), f_ref, yty)
    res["trace"] = [{**t, "relative_gap": gap_from_objective(t["objective"], f_ref, yty)}
                    for t in ref.get("trace", [])]
    res["reused_reference"] = True
    res["message"] = f"{ref.get('message', '')} (the reference solve, reused)"
    return res


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _record_run(tbl, r: RunSpec, res, ref, info, bench, meta, threads) -> bool:
    """Append the run's trace rows, then its results row; True if successful at its tier."""
    ps = r.problem
    attempt = uuid.uuid4().hex[:12]
    gap, viol = _float(res.get("relative_gap")), _float(res.get("max_violation"))
    flags = success_flags(res.get("status", "failed"), gap, viol)
    trace = res.get("trace", [])
    tbl["traces"].append([{"run_id": r.run_id, "attempt": attempt, "backend": r.backend.label,
                           "problem_key": ps.key, **t} for t in trace])
    row = {"run_id": r.run_id, "attempt": attempt, "benchmark": bench.name,
           "scenario": ps.scenario, "problem_key": ps.key, "scene": ps.scene.label,
           "scene_hash": ps.scene_hash, "model": ps.model, "image": ps.image,
           "black_level": ps.black_level, "noise": ps.noise, "lam": ps.lam,
           "constraints": ps.constraints, "seed": r.seed, **info, "backend": r.backend.label,
           "backend_name": r.backend.name, "options": r.options, "tier": r.tier,
           "tier_tol": TIERS[r.tier], "time_limit": r.options["time_limit"],
           "status": res.get("status", "failed"), "message": res.get("message", ""),
           "killed": bool(res.get("killed", False)), "exit_code": res.get("exit_code"),
           "reused_reference": bool(res.get("reused_reference", False)),
           "iterations": res.get("iterations"), "seconds": res.get("seconds"),
           "build_seconds": res.get("build_seconds"), "solve_seconds": res.get("solve_seconds"),
           "objective": res.get("objective"), "f_ref": _float(ref.get("objective"))
           if ref.get("status") == "optimal" else None, "reference_status": ref.get("status"),
           "relative_gap": res.get("relative_gap"), "max_violation": res.get("max_violation"),
           "optimality": res.get("optimality"), "relative_error": res.get("relative_error"),
           "psnr": res.get("psnr"), "success": flags[r.tier], "success_low": flags["low"],
           "success_mid": flags["mid"], "success_high": flags["high"], "trace_points": len(trace),
           "x_path": os.path.relpath(res["x_path"], tbl["results"].path.parent)
           if res.get("x_path") else "", "blas_threads": res.get("blas_threads"),
           "blas": res.get("blas"), "threads": threads, "worker_pid": res.get("worker_pid"),
           "started_at": time.strftime("%Y-%m-%dT%H:%M:%S"), **meta}
    tbl["results"].append([row])
    return flags[r.tier]


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        sys.exit(worker_main(int(sys.argv[2])))
    print("usage: python -m polnlos_opt.bench.sweep --worker FD (internal; use `polnlos bench`)",
          file=sys.stderr)
    sys.exit(2)
