"""The benchmark's problems are the harness's problems: built by its own prepare step, cached
in its own format, judged against its own certified reference.

A dataset names a scene label of the default benchmark (``polnlos bench default``:
``thesis-32``, ``glossy-close``, ``glossy-close-tv``) or the built-in ``tiny`` scene, and the
grid values of one problem (model, black level, noise, seed, weight). :func:`harness_benchmark`
turns them into a one-problem :class:`polnlos_opt.bench.Benchmark` with the default
benchmark's settings (honest physics data, the scene's camera noise, exact frames, Tikhonov
on s0, its TV regulariser rule on ``glossy-close-tv``), so the problem key is the one
``polnlos bench`` computes for the same grid point, and :func:`load_problem` builds it with
the harness's prepare task (:func:`polnlos_opt.bench.worker.prepare`: ``ProblemSpec.build``) into
``<cache>/cache/{ltm,problems}/`` and loads it as a worker does (quadratic form, A^T y,
||A||_2 and the Lipschitz constant installed: problem data, never timed).

:func:`certified_reference` is the harness's reference pipeline
(:func:`polnlos_opt.bench.reference.certified_reference`), cached per problem key in
``<cache>/references/``. The cache folder (:func:`cache_root`) is ``$POLNLOS_BENCHOPT_CACHE``,
else benchopt's ``cache`` setting + ``/polnlos``, else ``<benchmark>/__cache__/polnlos``
(benchopt's own cache folder): never the home directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

BENCHMARK_DIR = Path(__file__).resolve().parents[1]
#: environment variable naming the cache folder (problems, LTMs, references)
CACHE_ENV = "POLNLOS_BENCHOPT_CACHE"
#: scene labels of the default benchmark the datasets use, plus the built-in tiny scene
SCENE_LABELS = ("tiny", "tiny-3x3", "thesis-32", "glossy-close", "glossy-close-tv")
#: the real photograph's colour channels: scene labels of ``polnlos bench periscopy``
CAPTURE_LABELS = ("periscopy-r", "periscopy-g", "periscopy-b")


def cache_root() -> Path:
    """The folder of the benchmark's problem and reference caches (module docstring)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    try:
        from benchopt.config import get_setting

        setting = get_setting("cache")
    except Exception:  # benchopt missing or its config unreadable: the default folder
        setting = None
    return Path(setting) / "polnlos" if setting else BENCHMARK_DIR / "__cache__" / "polnlos"


def harness_benchmark(label: str, *, model: str = "linear", black_level: float = 0.0,
                      noise: float = 1e-3, seed: int = 0, lam: float = 1e-5,
                      weight=None, regulariser: str = "tikhonov", backends=("admm",),
                      tier: str = "mid",
                      time_limit: float | None = None):
    """The one-problem benchmark of ``polnlos bench`` for scene ``label`` at these grid
    values, with the default benchmark's settings and ``backends`` (registry names) at
    ``tier``. ``weight`` (a relative number or a rule name) replaces the regulariser's weight
    on a TV scene; ``lam`` is the Tikhonov weight elsewhere. ``time_limit``: the backends'
    time limit, s (default: the default benchmark's; not part of the problem).

    A ``periscopy-<channel>`` label is a colour channel of the real photograph, from the
    ``periscopy`` benchmark (its settings: no added noise, the intensity model, Tikhonov or TV
    by ``regulariser``, each weight by quasi-optimality); BenchmarkError naming the file when
    the capture is absent."""
    from polnlos_opt.backends import resolve_formulation
    from polnlos_opt.bench import BackendSpec, SceneSpec, load_benchmark
    from polnlos_opt.bench.spec import TIERS

    if label not in SCENE_LABELS + CAPTURE_LABELS:
        raise ValueError(f"scene label: {label!r} is not one of "
                         f"{list(SCENE_LABELS + CAPTURE_LABELS)}")
    if tier not in TIERS:
        raise ValueError(f"tier: {tier!r} is not one of {list(TIERS)}")
    capture = label in CAPTURE_LABELS
    default = load_benchmark("periscopy" if capture else "default")
    if label == "tiny":
        scene = SceneSpec(label="tiny", base="tiny")
    else:
        scene = next(s for s in default.scenes if s.label == label)
    if capture:  # the photo's own grid point; the regulariser is the dataset's choice
        model, black_level, noise, seed = "intensity", 0.0, 0.0, 0
        regs = [r for r in default.regularisers if r.name == regulariser]
    else:
        regs = [r for r in default.regularisers
                if r.applies(label, model) and r.name != "tikhonov"]
    if regs and weight is not None:
        regs = [dataclasses.replace(r, weights=(weight,)) for r in regs]
    specs = []
    for name in backends:
        name, _, formulation = str(name).partition(":")
        specs.append(BackendSpec(label=name, name=name,
                                 formulation=resolve_formulation(name, formulation)))
    return dataclasses.replace(
        default, name=f"benchopt-{label}", scenes=[scene], models=[model],
        black_levels=[float(black_level)], noise_levels=[float(noise)], lams=[float(lam)],
        seeds=[int(seed)], regularisers=regs, backends=specs, tiers=[tier],
        time_limit=float(time_limit) if time_limit else default.time_limit)


def problem_spec(label: str, **grid):
    """The harness's :class:`polnlos_opt.bench.GridProblem` of one grid point: its
    :class:`polnlos_opt.problem.spec.ProblemSpec` (``.spec``, the one way a problem is built),
    the key ``polnlos bench`` gives it (``.key``) and its scenario (``.scenario``)."""
    from polnlos_opt.bench import expand

    problems, _ = expand(harness_benchmark(label, **grid))
    if len(problems) != 1:
        raise ValueError(f"{label}: expected one problem, the grid gives {len(problems)}")
    return next(iter(problems.values()))


def load_problem(label: str, **grid):
    """(Problem, GridProblem) of a grid point: built once by the harness's prepare task into
    the cache, then loaded as a worker loads it. ValueError naming the problem if it cannot
    be built."""
    from polnlos_opt.bench.cache import cached_problem_info, load_cached_problem
    from polnlos_opt.bench.sweep import prepare_task
    from polnlos_opt.bench.worker import prepare

    spec = problem_spec(label, **grid)
    root = cache_root()
    path = root / "cache" / "problems" / f"{spec.key}.npz"
    if cached_problem_info(path) is None:
        task = prepare_task([spec], root)
        out = prepare(task, lambda message: None)
        if spec.key in out["errors"]:
            raise ValueError(f"problem {spec.scenario}: not built: {out['errors'][spec.key]}")
    return load_cached_problem(path), spec


def fresh_copy(problem):
    """A new Problem with ``problem``'s data and its precomputed quadratic form, A^T y,
    ||A||_2 and Lipschitz constant, and no other cache (no backend's factorisation): what a
    harness worker starts each run from."""
    copy = dataclasses.replace(problem, meta=dict(problem.meta), a_norm_given=problem.a_norm)
    sc = problem.scaled
    if "gram" in sc.__dict__:
        copy.use_precomputed(gram=sc.gram, Aty=sc.Aty, lipschitz=sc.lipschitz)
    return copy


def certified_reference(problem, key: str) -> dict:
    """The certified reference of ``problem`` (the harness's pipeline, its budget scaled by
    the problem's size), cached as ``<cache>/references/<key>.{npz,json}``: {objective,
    certified_gap, bound, status, source, seconds, x}. Nothing of it is timed."""
    from polnlos_opt.bench.reference import certified_reference as pipeline

    folder = cache_root() / "references"
    npz, meta = folder / f"{key}.npz", folder / f"{key}.json"
    if npz.is_file() and meta.is_file():
        try:
            info = json.loads(meta.read_text())
            with np.load(npz, allow_pickle=False) as z:
                x = np.asarray(z["x"], float)
            if x.shape == (problem.n,) and np.all(np.isfinite(x)):
                return {**info, "x": x}
        except (OSError, ValueError, KeyError):
            pass  # unreadable: computed again below
    t0 = time.perf_counter()
    ref = pipeline(fresh_copy(problem))
    info = {k: ref.get(k) for k in ("objective", "certified_gap", "bound", "status", "source")}
    info["seconds"] = time.perf_counter() - t0
    if ref["x"] is None:
        return {**info, "x": None}
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f"{key}.{os.getpid()}.tmp.npz"
    np.savez(tmp, x=ref["x"])
    os.replace(tmp, npz)
    tmp = folder / f"{key}.{os.getpid()}.tmp.json"
    tmp.write_text(json.dumps(info, default=float))
    os.replace(tmp, meta)
    return {**info, "x": ref["x"]}


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """16 hex digits of the SHA-256 of every source file of ``forward``, ``polnlos_opt`` and
    this ``benchmark_utils``: part of benchopt's run-cache key (the objective's pickled state,
    ``Objective._get_state``), which otherwise covers only the parameters and the files of the
    objective, dataset and solver classes, so a cached curve is never reused across changes
    to the code that made it."""
    import forward
    import polnlos_opt

    h = hashlib.sha256()
    for root in (Path(forward.__file__).parent, Path(polnlos_opt.__file__).parent,
                 Path(__file__).parent):
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]
